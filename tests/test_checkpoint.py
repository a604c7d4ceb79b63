"""Checkpoints: an exact continuation, and clear refusals of files or configs that do not fit.

The scene: two coarse 4 cm spheres (256 tets each) hitting head-on at 20 m/s with block contact on;
in 800 steps of 2.5e-8 s, with softening bonds (G_f 1 J/m^2), 283 of the 870 beams break, the contact
list is rebuilt 5 times and 866 pairs touch at the end, so a continuation that lost any contact state would part from
the uninterrupted run within a few steps.
"""

import json
import shutil
import textwrap

import numpy as np
import pytest
from helpers import DEVICES

from granwarp import checkpoint as ck
from granwarp import simulation as simulation_mod
from granwarp.cli import main
from granwarp.config import load_config
from granwarp.errors import ConfigError, GranwarpError
from granwarp.output import read_history
from granwarp.simulation import Simulation, resume_simulation

SCENE = """
[simulation]
device = "cpu"
duration = 2.0e-5
dt = 2.5e-8
output_interval = 5.0e-6
gravity = [0.0, 0.0, 0.0]
seed = 2
[material]
fracture_energy = 1.0  # J/m^2: bonds that soften and break within the run
[grains]
diameter = 0.04
mesh_size = 0.01
centers = [[-0.0192, 0.0, 0.0], [0.0192, 0.0, 0.003]]
velocity = [[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]]
[output]
frames = 4
"""
STEPS = 800  # 2e-5 s / 2.5e-8 s
EVERY = 200  # steps between history rows: several contact chunks each


def _config(tmp_path, text=SCENE):
    path = tmp_path / "scene.toml"
    path.write_text(textwrap.dedent(text))
    return path


def _arrays(run_dir):
    with np.load(run_dir / ck.CHECKPOINT_NAME) as data:
        return {k: data[k] for k in data.files if k not in ("config", "extra")}, json.loads(str(data["extra"]))


def _assert_same_run(a, b):
    """Every checkpointed array (state, control, contacts, broad phase) and every history value equal."""
    arrays_a, extra_a = _arrays(a)
    arrays_b, extra_b = _arrays(b)
    assert sorted(arrays_a) == sorted(arrays_b)
    for key in arrays_a:
        np.testing.assert_array_equal(arrays_b[key], arrays_a[key], err_msg=key)
    for key in ("step", "rebuilds", "freezes", "chunk_limit"):
        assert extra_b[key] == extra_a[key], key
    ha, hb = read_history(a / "history.csv"), read_history(b / "history.csv")
    assert list(ha) == list(hb)
    for key in ha:
        np.testing.assert_array_equal(hb[key], ha[key], err_msg=key)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """Run A: the whole 400 steps in one go."""
    root = tmp_path_factory.mktemp("uninterrupted")
    cfg = load_config(_config(root))
    result = Simulation(cfg, out_dir=root / "A").run()
    s = result.summary
    # the scene exercises what a checkpoint must carry: breakage, contacts, list rebuilds
    assert s["broken_beams"] > 50 and s["block_contacts"] > 100 and s["contact_rebuilds"] > 2, s
    return root / "A"


def test_resume_after_duration_is_bit_identical(uninterrupted, tmp_path, capsys):
    """Run B for T/2, resume it to T through the CLI and check every state array and history row equals run A's."""
    path = _config(tmp_path)
    assert main(["run", str(path), "--out", str(tmp_path / "B"), "--quiet", "--set", "simulation.duration=1e-5"]) == 0
    run_b = tmp_path / "B"
    half = read_history(run_b / "history.csv")
    assert half["step"][-1] == STEPS // 2
    # as if killed after the checkpoint: a row past it, a half-written line and a stale temporary
    with open(run_b / "history.csv", "a") as f:
        f.write("1.05e-05,210,1.0,0\n2e-05,4")
    (run_b / ".checkpoint.npz.abc123.tmp").write_bytes(b"partial")
    capsys.readouterr()
    assert main(["run", "--resume", str(run_b), "--quiet", "--set", "simulation.duration=2e-5"]) == 0, capsys.readouterr().err
    _assert_same_run(uninterrupted, run_b)
    steps = read_history(run_b / "history.csv")["step"]
    assert np.all(np.diff(steps) > 0), "no duplicate or out-of-order history rows"
    assert (run_b / "history.csv").read_text().count("time,step") == 1, "one header"
    assert not (run_b / ".checkpoint.npz.abc123.tmp").exists()
    # the frame series goes on: earlier entries kept, numbering continued, times increasing
    from granwarp.output import pvd_entries

    entries = pvd_entries(run_b)
    names = [name for _, name in entries]
    assert names == [f"frames/frame_{k:05d}.vtu" for k in range(len(names))]
    times = [t for t, _ in entries]
    assert np.all(np.diff(times) > 0) and times[-1] == pytest.approx(2e-5, rel=1e-12)
    assert any(t == pytest.approx(1e-5, rel=1e-12) for t in times)
    for name in names:
        assert (run_b / name).is_file()


def test_stop_between_chunks_then_resume_is_bit_identical(uninterrupted, tmp_path):
    """Stop a run at a contact-chunk end off the history grid (as Ctrl-C does), resume it and check it equals run A."""
    cfg = load_config(_config(tmp_path))
    sim = Simulation(cfg, out_dir=tmp_path / "C")
    steps, position = sim._steps, [0]

    def chunk(n):  # every contact chunk runs through Simulation._steps
        steps(n)
        position[0] += n
        if position[0] % EVERY:
            sim.stop_requested = True  # what the SIGINT handler does

    sim._steps = chunk
    result = sim.run()
    assert result.interrupted
    stopped = result.summary["steps"]
    assert 0 < stopped < STEPS
    assert sim.freezes == 0 and stopped == position[0]
    assert stopped % EVERY != 0, "the stop falls between history rows, where only a chunk ends"
    assert read_history(tmp_path / "C" / "history.csv")["step"][-1] < stopped
    resumed = resume_simulation(tmp_path / "C")
    assert resumed.step_count == stopped
    assert not resumed.run().interrupted
    _assert_same_run(uninterrupted, tmp_path / "C")


@pytest.mark.parametrize("device", DEVICES)
def test_checkpoint_restores_every_array(device, tmp_path):
    """Save a mid-run checkpoint, load it into a freshly built simulation and check every array and counter came back."""
    cfg = load_config(_config(tmp_path), [f'simulation.device="{device}"'])
    sim = Simulation(cfg)
    sim.advance(150)
    assert sim.contacts.broad.total > 0
    ck.save_checkpoint(tmp_path / "c.npz", sim)
    again = Simulation(load_config(_config(tmp_path), [f'simulation.device="{device}"']))
    ck.load_checkpoint(tmp_path / "c.npz", again)
    before, after = ck.checkpoint_arrays(sim), ck.checkpoint_arrays(again)
    assert sorted(before) == sorted(after)
    for key in before:
        if key == "extra":
            assert json.loads(str(after[key])) == json.loads(str(before[key]))
        else:
            np.testing.assert_array_equal(after[key], before[key], err_msg=key)
    for name in sim.state.array_names:
        assert f"state/{name}" in before
    assert again.step_count == 150 and again.time == sim.time


def test_checkpoints_at_the_interval(tmp_path, monkeypatch):
    """Check that output.checkpoint_interval writes checkpoints on history rows at that spacing and one at the end."""
    written = []
    save = ck.save_checkpoint

    def spy(path, sim):
        written.append(sim.step_count)
        return save(path, sim)

    monkeypatch.setattr(simulation_mod, "save_checkpoint", spy)
    text = SCENE.replace("duration = 2.0e-5", "duration = 4.0e-6").replace("output_interval = 5.0e-6", "output_interval = 1.0e-6")
    text = text.replace("frames = 4", "frames = 0\ncheckpoint_interval = 1.4e-6")
    Simulation(load_config(_config(tmp_path, text)), out_dir=tmp_path / "run").run()
    # 1.4e-6 s is 56 steps, rounded up to whole history intervals of 40 steps: every 80 steps; 160 at the end
    assert written == [80, 160]
    assert (tmp_path / "run" / ck.CHECKPOINT_NAME).is_file()


def test_wall_clock_checkpoints_fall_on_history_rows_and_keep_the_run_exact(uninterrupted, tmp_path, monkeypatch):
    """Run with output.checkpoint_wall_interval = 1 ns: check that a checkpoint holding the row's step is
    on disk at every history row before the end (as a run killed there would leave it), and that the
    run still equals run A bit for bit (the checkpoints add no chunk end)."""
    written = []
    save = ck.save_checkpoint

    def spy(path, sim):
        out = save(path, sim)
        written.append(ck.read_checkpoint(path)["extra"]["step"])
        return out

    monkeypatch.setattr(simulation_mod, "save_checkpoint", spy)
    cfg = load_config(_config(tmp_path), ["output.checkpoint_wall_interval=1e-9"])
    Simulation(cfg, out_dir=tmp_path / "D").run()
    assert written == [EVERY, 2 * EVERY, 3 * EVERY, STEPS]
    _assert_same_run(uninterrupted, tmp_path / "D")


def test_wall_clock_checkpoints_default_and_off(tmp_path, monkeypatch):
    """Check that output.checkpoint_wall_interval defaults to 600 s, that 0 turns it off (the run then
    checkpoints only at its end) and that a negative interval is refused naming the key."""
    assert load_config(_config(tmp_path)).output.checkpoint_wall_interval == 600.0
    written = []
    save = ck.save_checkpoint

    def spy(path, sim):
        written.append(sim.step_count)
        return save(path, sim)

    monkeypatch.setattr(simulation_mod, "save_checkpoint", spy)
    text = SCENE.replace("duration = 2.0e-5", "duration = 4.0e-6").replace("output_interval = 5.0e-6", "output_interval = 1.0e-6")
    cfg = load_config(_config(tmp_path, text.replace("frames = 4", "frames = 0")), ["output.checkpoint_wall_interval=0"])
    Simulation(cfg, out_dir=tmp_path / "run").run()
    assert written == [160]
    with pytest.raises(ConfigError, match="output.checkpoint_wall_interval must be >= 0"):
        load_config(_config(tmp_path), ["output.checkpoint_wall_interval=-1"])


def test_checkpoint_interval_must_be_positive(tmp_path):
    """Check that a non-positive output.checkpoint_interval is refused naming the key."""
    with pytest.raises(ConfigError, match="output.checkpoint_interval must be positive"):
        load_config(_config(tmp_path, SCENE + "checkpoint_interval = -1.0\n"))


# ----------------------------------------------------------------------------- refusals
TINY = """
[simulation]
duration = 2.0e-7
dt = 1.25e-8
[grains]
diameter = 0.02
mesh_size = 0.008
centers = [[0.0, 0.0, 0.011]]
[output]
frames = 1
"""


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    path = root / "tiny.toml"
    path.write_text(textwrap.dedent(TINY))
    assert main(["run", str(path), "--out", str(root / "run"), "--quiet"]) == 0
    return root / "run"


def _rewrite(path, **changes):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update({k: np.array(v) for k, v in changes.items()})
    np.savez(path, **arrays)


def _truncate(p):
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _corrupt(p):
    data = bytearray(p.read_bytes())
    middle = slice(len(data) // 3, len(data) // 3 + 64)
    data[middle] = bytes(x ^ 0xFF for x in data[middle])
    p.write_bytes(bytes(data))


BAD_CHECKPOINTS = [
    ("missing", lambda p: p.unlink(), "no checkpoint at"),
    ("truncated", _truncate, "truncated or corrupted"),
    ("garbage", lambda p: p.write_bytes(b"not a zip file at all"), "truncated or corrupted"),
    ("corrupted", _corrupt, "truncated or corrupted"),
    ("other format version", lambda p: _rewrite(p, format_version=ck.FORMAT_VERSION + 1), "format version"),
    ("other granwarp version", lambda p: _rewrite(p, granwarp_version="0.0.1"), "written by granwarp 0.0.1"),
    ("not a checkpoint", lambda p: _rewrite(p, format="something-else"), "not a granwarp checkpoint"),
]


@pytest.mark.parametrize("name,damage,message", BAD_CHECKPOINTS, ids=[c[0] for c in BAD_CHECKPOINTS])
def test_bad_checkpoint_is_refused(tiny_run, tmp_path, capsys, name, damage, message):
    """Check that a missing, damaged or foreign checkpoint gives one error line and exit code 2."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    damage(run / ck.CHECKPOINT_NAME)
    capsys.readouterr()
    code = main(["run", "--resume", str(run), "--quiet", "--set", "simulation.duration=4e-7"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("granwarp: error: ") and message in err, err
    with pytest.raises(GranwarpError):
        ck.read_checkpoint(run / ck.CHECKPOINT_NAME)


BAD_RESUMES = [
    ("physics changed", ["--set", "material.young=2e10", "--set", "simulation.duration=4e-7"], "material.young"),
    ("mesh changed", ["--set", "grains.mesh_size=0.007", "--set", "simulation.duration=4e-7"], "grains.mesh_size"),
    ("already finished", [], "simulation.duration"),
    ("config given too", ["extra.toml"], "takes no CONFIG"),
]


@pytest.mark.parametrize("name,extra,message", BAD_RESUMES, ids=[c[0] for c in BAD_RESUMES])
def test_bad_resume_is_refused(tiny_run, tmp_path, capsys, name, extra, message):
    """Check that a resume with a changed model or nothing left to run gives one error line naming the key, exit 2."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    capsys.readouterr()
    code = main(["run", "--resume", str(run), "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("granwarp: error: ") and message in err, err


def test_history_of_other_columns_is_refused(tiny_run, tmp_path, capsys):
    """Check that a history.csv whose header differs from the columns written now is refused (rows would not line up)."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    text = (run / "history.csv").read_text()
    (run / "history.csv").write_text(text.replace("time,step,", "time,step,extra,", 1))
    capsys.readouterr()
    assert main(["run", "--resume", str(run), "--quiet", "--set", "simulation.duration=4e-7"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "has the columns" in err, err
    assert "duration = 2e-07" in (run / "config.toml").read_text(), "nothing rewritten before the refusal"


def test_model_that_differs_from_the_checkpoint_is_refused(tiny_run, tmp_path):
    """Load a checkpoint into a model of other size and check the one-line ConfigError names the block counts."""
    path = tmp_path / "other.toml"
    path.write_text(textwrap.dedent(TINY).replace("mesh_size = 0.008", "mesh_size = 0.006"))
    sim = Simulation(load_config(path))
    with pytest.raises(ConfigError, match="blocks but the rebuilt model has") as info:
        ck.load_checkpoint(tiny_run / ck.CHECKPOINT_NAME, sim)
    assert "\n" not in str(info.value)


def test_model_that_lies_elsewhere_is_refused(tiny_run, tmp_path):
    """Move the rebuilt blocks (as another mesh or packing of the same size would) and check the resume is refused."""
    sim = Simulation(load_config(tiny_run / "config.toml"))
    sim.model.host["block_rest_position"] = sim.model.host["block_rest_position"] + 1e-4
    with pytest.raises(ConfigError, match="lie elsewhere"):
        ck.load_checkpoint(tiny_run / ck.CHECKPOINT_NAME, sim)
