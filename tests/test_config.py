"""Configuration and CLI: every user mistake is one line on stderr and exit code 2."""

import subprocess
import sys
import textwrap

import pytest

from granwarp.cli import main
from granwarp.config import load_config

GOOD = """
[simulation]
duration = 1.0e-6
[grains]
diameter = 0.02
mesh_size = 0.008
centers = [[0.0, 0.0, 0.011]]
[[walls]]
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
[output]
frames = 1
"""


def _write(tmp_path, text):
    path = tmp_path / "case.toml"
    path.write_text(textwrap.dedent(text))
    return path


def _run(tmp_path, capsys, text, *extra):
    path = _write(tmp_path, text)
    code = main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    return code, err


BAD = [
    ("wrong type", GOOD.replace("duration = 1.0e-6", 'duration = "long"'), (), "simulation.duration"),
    ("missing key", GOOD.replace("duration = 1.0e-6", ""), (), "simulation.duration"),
    ("negative density", GOOD + "[material]\ndensity = -2400.0\n", (), "material.density"),
    ("unknown key", GOOD.replace("mesh_size", "mesh_sise"), (), "did you mean 'mesh_size'"),
    ("unknown section", GOOD + "[materail]\nyoung = 1e9\n", (), "did you mean 'material'"),
    ("mesh too coarse", GOOD.replace("mesh_size = 0.008", "mesh_size = 0.05"), (), "grains.mesh_size"),
    ("missing mesh file", GOOD.replace('diameter = 0.02', 'shape = "file"\nmesh_file = "nope.msh"'), (), "nope.msh"),
    ("unstable dt", GOOD.replace("duration = 1.0e-6", "duration = 1.0e-6\ndt = 1.0e-3"), (), "stable time step"),
    ("bad override", GOOD, ("--set", "material.poisson=0.7"), "material.poisson"),
    ("bad vector", GOOD.replace("normal = [0.0, 0.0, 1.0]", "normal = [0.0, 1.0]"), (), "walls[0].normal"),
    ("zero normal", GOOD.replace("normal = [0.0, 0.0, 1.0]", "normal = [0.0, 0.0, 0.0]"), (), "walls[0].normal"),
    ("bad device", GOOD, ("--device", "tpu"), "simulation.device"),
    ("unknown contact law", GOOD + '[material]\ncontact_law = "overlap"\n', (), "did you mean 'overlap_volume'"),
    ("bad toml", GOOD + "[simulation\n", (), "invalid TOML"),
]


@pytest.mark.parametrize("name,text,extra,needle", BAD, ids=[b[0] for b in BAD])
def test_bad_config_exits_2_with_one_line(tmp_path, capsys, name, text, extra, needle):
    """Check that a user mistake gives exit code 2 and one line naming the field, no traceback."""
    code, err = _run(tmp_path, capsys, text, *extra)
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("granwarp: error:")
    assert needle in lines[0]
    assert "Traceback" not in err


def test_cli_subprocess_exit_code(tmp_path):
    """Check that the installed console entry point exits with 2 on a bad config (real process)."""
    path = _write(tmp_path, GOOD.replace("duration = 1.0e-6", "duration = -1.0"))
    proc = subprocess.run(
        [sys.executable, "-m", "granwarp.cli", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("granwarp: error: simulation.duration")


def test_overrides_and_defaults(tmp_path):
    """Check that --set overrides any key and that defaults are filled in (concrete material)."""
    path = _write(tmp_path, GOOD)
    cfg = load_config(path, ["material.young=2.0e10", "simulation.seed=7", 'simulation.device="cpu"'])
    assert cfg.material.young == 2.0e10
    assert cfg.simulation.seed == 7
    assert cfg.material.density == 2400.0
    assert cfg.walls[0].friction == 0.5


def test_run_writes_outputs(tmp_path, capsys):
    """Check that a tiny run writes config.toml, history.csv, summary.json and a ParaView series."""
    import json

    from granwarp.output import read_history

    code, err = _run(tmp_path, capsys, GOOD)
    assert code == 0, err
    out = tmp_path / "out"
    summary = json.loads((out / "summary.json").read_text())
    for key in ("version", "device", "block_count", "beam_count", "total_volume", "dt", "steps",
                "wall_seconds", "tet_steps_per_second", "broken_beams", "broken_fraction_by_height"):
        assert key in summary
    history = read_history(out / "history.csv")
    for key in ("time", "step", "kinetic_energy", "broken_beams", "center_z", "velocity_z", "angular_velocity_x"):
        assert key in history
    assert (out / "frames.pvd").exists() and list((out / "frames").glob("*.vtu"))
    # the resolved config runs again as it is
    cfg = load_config(out / "config.toml")
    assert cfg.grains.mesh_size == 0.008
