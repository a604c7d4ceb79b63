"""Ensembles: realisations of a scene as the worlds of one model, each world the single run of its seed."""

import json

import numpy as np
import pytest
from helpers import CRUSH, DEVICES, FAST_CRUSH

import granwarp as gw
from granwarp.cli import main
from granwarp.ensemble import interval, t975
from granwarp.model import State

#: summary keys that are not results of the physics: timing, and the ensemble's shared contact
#: bookkeeping (its skin and rebuilds follow all worlds) and critical step (the smallest of them)
NOT_COMPARED = {"wall_seconds", "tet_steps_per_second", "contact_rebuilds", "contact_freezes", "contact_skin", "dt_critical", "seed"}


def _config(tmp_path, overrides):
    path = tmp_path / "crush.toml"
    path.write_text(CRUSH)
    return gw.load_config(path, overrides=FAST_CRUSH + list(overrides))


@pytest.mark.parametrize("device", DEVICES)
def test_worlds_match_single_runs_bit_for_bit(tmp_path, device):
    """Check that each world of a 3-world crush ensemble equals the single run of its seed to the bit: history, summary, fragments and the final state."""
    ensemble = gw.Ensemble(_config(tmp_path, ["ensemble.count=3", "simulation.seed=4"]), out_dir=tmp_path / "ens", device=device)
    result = ensemble.run()
    stops = []
    for k in range(3):
        sim = gw.Simulation(_config(tmp_path, [f"simulation.seed={4 + k}"]), out_dir=tmp_path / f"single_{k}", device=device)
        single = sim.run().summary
        world = tmp_path / "ens" / f"world_{k:03d}"
        a, b = gw.read_history(world / "history.csv"), gw.read_history(tmp_path / f"single_{k}" / "history.csv")
        assert list(a) == list(b)
        for column in b:
            assert np.array_equal(a[column], b[column], equal_nan=True), f"world {k}: {column}"
        mine = json.loads((world / "summary.json").read_text())
        assert mine["seed"] == 4 + k
        for key, value in single.items():
            if key not in NOT_COMPARED:
                assert mine[key] == value, f"world {k}: {key}"
        assert (world / "fragments.csv").read_bytes() == (tmp_path / f"single_{k}" / "fragments.csv").read_bytes()
        view = gw.world_state(ensemble.sim.model, ensemble.sim.state, k)
        for name in State.array_names:
            if name == "step_counter":
                continue
            x, y = getattr(view, name).numpy(), getattr(sim.state, name).numpy()
            assert x.tobytes() == y.tobytes(), f"world {k}: {name}"
        stops.append(single["steps"])
        assert single["stop_reason"] == "stop_force" and single["broken_beams"] > 0
    # the worlds stopped at different steps: the stopped ones stood still while the others went on
    assert len(set(stops)) == 3
    assert result.summary["world_count"] == 3 and result.summary["seeds"] == [4, 5, 6]
    assert result.summary["figures"]["steps"]["values"] == stops


@pytest.mark.parametrize("device", DEVICES)
def test_worlds_never_touch(device):
    """Check that two worlds holding the same grain at the same place have no candidate pair between them, and that a step leaves them equal."""
    from granwarp.mesh import mesh_sphere

    mesh = mesh_sphere(0.02, 0.008)
    builder = gw.ModelBuilder(gw.Material(unbreakable=True))
    for w in range(2):
        if w:
            builder.begin_world()
        # every tet a grain of its own: loose neighbours, candidate pairs within each world
        builder.add_grains(mesh.points, mesh.tets, np.arange(len(mesh.tets)))
        builder.add_wall((0.0, 0.0, -0.0101), (0.0, 0.0, 1.0))
    model = builder.finalize(device)
    assert model.world_count == 2 and model.wall_count == 2 and model.world_wall_count == 1
    contacts = gw.Contacts(model)
    state = model.state()
    contacts.build(state)
    owner = contacts.broad.candidate_owner.numpy()[: contacts.broad.total]
    partner = contacts.broad.candidate_block.numpy()[: contacts.broad.total]
    world = model.host["block_world"]
    assert contacts.broad.total > 0 and np.all(world[owner] == world[partner])
    solver, control = gw.Solver(model), model.control()
    for _ in range(20):
        solver.step(state, state, control, contacts, 0.5 * model.dt_critical)
    # the two worlds fall onto their floors the same way (nothing pushes one against the other)
    u = state.block_displacement.numpy()
    n = model.block_count // 2
    assert np.abs(u[:n]).max() > 0.0
    np.testing.assert_allclose(u[:n], u[n:], rtol=0.0, atol=1e-6 * np.abs(u).max())


def test_world_views_take_every_state_array():
    """Check that a world's State view holds every array a State has (a new State array must get a
    view, or the world's outputs would read the ensemble's)."""
    from granwarp.worlds import STATE_VIEWED

    assert set(STATE_VIEWED) | {"step_counter"} == set(State.array_names)
    assert len(STATE_VIEWED) == len(set(STATE_VIEWED))


def test_builder_refuses_worlds_with_different_walls():
    """Check that worlds with different walls are refused with one line naming the cause."""
    from granwarp.mesh import mesh_sphere

    mesh = mesh_sphere(0.02, 0.008)
    builder = gw.ModelBuilder(gw.Material(unbreakable=True))
    builder.add_grains(mesh.points, mesh.tets, np.zeros(len(mesh.tets), dtype=np.int64))
    builder.add_wall((0.0, 0.0, -0.0101), (0.0, 0.0, 1.0))
    builder.begin_world()
    builder.add_grains(mesh.points, mesh.tets, np.zeros(len(mesh.tets), dtype=np.int64))
    with pytest.raises(gw.ConfigError, match="same walls"):
        builder.finalize("cpu")


def test_interval_of_the_mean():
    """Check the ensemble's mean, standard deviation and Student-t 95% interval against hand values."""
    out = interval([1.0, 2.0, 3.0, float("nan")])
    assert out["count"] == 3 and out["mean"] == 2.0 and out["std"] == 1.0
    half = 4.303 / np.sqrt(3.0)
    np.testing.assert_allclose(out["ci95"], [2.0 - half, 2.0 + half])
    assert t975(1) == 12.706 and abs(t975(1000) - 1.96) < 0.005


def test_ensemble_outputs(tmp_path):
    """Check that the CLI runs an [ensemble] into world folders with ensemble.csv and ensemble_summary.json, and refuses to run into them again."""
    path = tmp_path / "crush.toml"
    path.write_text(CRUSH)
    args = ["run", str(path), "--out", str(tmp_path / "ens"), "--quiet"] + [a for o in FAST_CRUSH + ["ensemble.seeds=[0, 2]"] for a in ("--set", o)]
    assert main(args) == 0
    out = tmp_path / "ens"
    assert sorted(p.name for p in out.glob("world_*")) == ["world_000", "world_001"]
    summary = json.loads((out / "ensemble_summary.json").read_text())
    peak = summary["figures"]["peak_plate_force"]
    assert summary["world_count"] == 2 and summary["seeds"] == [0, 2]
    np.testing.assert_allclose(peak["mean"], np.mean(peak["values"]))
    lines = (out / "ensemble.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:2] == ["plate_displacement", "world_count"] and "plate_force_ci95_high" in header
    assert int(lines[1].split(",")[1]) == 2
    sieve = (out / "ensemble_sieve.csv").read_text().splitlines()
    assert sieve[0].startswith("aperture_mm,world_count,percent_passing_mean")
    assert main(args) == 2  # the folder holds a run now


def test_ensemble_config_errors(tmp_path, capsys):
    """Check that an [ensemble] with both or neither of count and seeds, or a repeated seed, is one line and exit code 2."""
    path = tmp_path / "crush.toml"
    path.write_text(CRUSH)
    for bad, word in (("ensemble.seeds=[1, 1]", "twice"), ("ensemble.count=0", "ensemble.count")):
        assert main(["run", str(path), "--out", str(tmp_path / "o"), "--set", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0]
    path.write_text(CRUSH + "\n[ensemble]\ncount = 2\nseeds = [3, 4]\n")
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "one of ensemble.count" in capsys.readouterr().err


def test_simulation_run_refuses_an_ensemble(tmp_path):
    """Check that Simulation.run on an ensemble's model points to granwarp.Ensemble."""
    sim = gw.Simulation(_config(tmp_path, ["ensemble.count=2"]))
    with pytest.raises(gw.GranwarpError, match="Ensemble"):
        sim.run()


@pytest.mark.parametrize("device", DEVICES)
def test_two_runs_give_the_same_history_and_checkpoint(tmp_path, device):
    """Check that one ensemble config run twice writes the same histories to the byte and a checkpoint
    with every array the same to the bit (on CUDA too: the step's sums are fixed point, so the order in
    which the threads add does not show)."""
    over = ["ensemble.count=2", "simulation.seed=4"]
    for name in ("a", "b"):
        gw.Ensemble(_config(tmp_path, over), out_dir=tmp_path / name, device=device).run()
    for k in range(2):
        world = f"world_{k:03d}"
        assert (tmp_path / "a" / world / "history.csv").read_bytes() == (tmp_path / "b" / world / "history.csv").read_bytes(), world
    with np.load(tmp_path / "a" / "checkpoint.npz") as a, np.load(tmp_path / "b" / "checkpoint.npz") as b:
        assert a.files == b.files
        for key in a.files:
            if key != "extra":  # its wall-clock figures
                assert a[key].tobytes() == b[key].tobytes(), key


@pytest.mark.parametrize("device", DEVICES)
def test_resumed_ensemble_matches_the_uninterrupted_one(tmp_path, device):
    """Check that an ensemble run to 0.2 ms and resumed to its end gives every world the history and
    final state of the uninterrupted run, bit for bit (two worlds stop before the break (steps 688 and 847), one after (1148))."""
    over = ["ensemble.count=3", "simulation.seed=4"]
    whole = gw.Ensemble(_config(tmp_path, over), out_dir=tmp_path / "whole", device=device)
    whole.run()
    path = tmp_path / "crush.toml"
    args = ["run", str(path), "--out", str(tmp_path / "split"), "--quiet", "--device", device]
    args += [a for o in FAST_CRUSH + over for a in ("--set", o)]
    assert main(args + ["--set", "simulation.duration=2.0e-4"]) == 0
    assert main(["run", "--resume", str(tmp_path / "split"), "--quiet", "--device", device, "--set", "simulation.duration=0.006"]) == 0
    for k in range(3):
        a = gw.read_history(tmp_path / "whole" / f"world_{k:03d}" / "history.csv")
        b = gw.read_history(tmp_path / "split" / f"world_{k:03d}" / "history.csv")
        for column in a:
            assert np.array_equal(a[column], b[column], equal_nan=True), f"world {k}: {column}"
    resumed = gw.resume_ensemble(tmp_path / "split", overrides=[f'simulation.device="{device}"'])
    for name in State.array_names:
        x, y = getattr(whole.sim.state, name).numpy(), getattr(resumed.sim.state, name).numpy()
        if name != "step_counter":
            assert x.tobytes() == y.tobytes(), name


def test_wall_limit_is_per_world():
    """Check that the 255-wall limit (a pair slot holds the wall's index in 8 bits) counts the walls of
    one world: 128 worlds of two walls build, one world of 256 walls is refused with one line."""
    from granwarp.builder import MAX_WALLS
    from granwarp.mesh import mesh_sphere

    mesh = mesh_sphere(0.02, 0.012)
    worlds = (MAX_WALLS + 1) // 2
    builder = gw.ModelBuilder(gw.Material(unbreakable=True))
    for w in range(worlds):
        if w:
            builder.begin_world()
        builder.add_grains(mesh.points, mesh.tets, np.zeros(len(mesh.tets), dtype=np.int64))
        builder.add_wall((0.0, 0.0, -0.0101), (0.0, 0.0, 1.0))
        builder.add_wall((0.0, 0.0, 0.0101), (0.0, 0.0, -1.0))
    model = builder.finalize("cpu")
    assert model.wall_count == MAX_WALLS + 1 and model.world_wall_count == 2
    builder = gw.ModelBuilder(gw.Material(unbreakable=True))
    builder.add_grains(mesh.points, mesh.tets, np.zeros(len(mesh.tets), dtype=np.int64))
    for k in range(MAX_WALLS + 1):
        builder.add_wall((0.0, 0.0, -0.0101 - k * 1e-3), (0.0, 0.0, 1.0))
    with pytest.raises(gw.ConfigError, match=f"at most {MAX_WALLS}"):
        builder.finalize("cpu")


def test_varied_plate_speed_gives_each_world_its_single_run(tmp_path):
    """Check that ensemble.vary = plate.velocity [0.5, 0.4] crossed with two seeds gives four worlds,
    each bit-identical to the single run of its seed and speed (to 0.3 ms), and per-speed ensemble files."""
    vary = 'ensemble.vary={"plate.velocity" = [0.5, 0.4]}'
    short = ["simulation.duration=3.0e-4"]
    result = gw.Ensemble(_config(tmp_path, ["ensemble.seeds=[4, 5]", vary] + short), out_dir=tmp_path / "ens").run()
    assert [g["vary"] for g in result.summary["groups"]] == [{"plate.velocity": 0.5}, {"plate.velocity": 0.4}]
    assert [g["worlds"] for g in result.summary["groups"]] == [[0, 1], [2, 3]]
    assert result.summary["world_count"] == 4 and [g["world_count"] for g in result.summary["groups"]] == [2, 2]
    for k, (seed, speed) in enumerate([(4, 0.5), (5, 0.5), (4, 0.4), (5, 0.4)]):
        single = gw.Simulation(_config(tmp_path, [f"simulation.seed={seed}", f"plate.velocity={speed}"] + short), out_dir=tmp_path / f"s{k}")
        single.run()
        a = gw.read_history(tmp_path / "ens" / f"world_{k:03d}" / "history.csv")
        b = gw.read_history(tmp_path / f"s{k}" / "history.csv")
        for column in b:
            assert np.array_equal(a[column], b[column], equal_nan=True), f"world {k}: {column}"
    for name in ("ensemble_00.csv", "ensemble_01.csv", "ensemble_sieve_01.csv"):
        assert (tmp_path / "ens" / name).is_file(), name
    assert not (tmp_path / "ens" / "ensemble.csv").exists()


def test_varied_bond_strength_gives_each_world_its_single_run(tmp_path):
    """Check that ensemble.vary = material.tensile_strength [3e4, 6e4] gives each world the single run of
    its strength bit for bit (history and summary material), the weaker bonds breaking more."""
    vary = 'ensemble.vary={"material.tensile_strength" = [3.0e4, 6.0e4]}'
    short = ["simulation.duration=3.0e-4"]
    result = gw.Ensemble(_config(tmp_path, ["ensemble.seeds=[4]", vary] + short), out_dir=tmp_path / "ens").run()
    broken = []
    for k, strength in enumerate((3.0e4, 6.0e4)):
        single = gw.Simulation(_config(tmp_path, ["simulation.seed=4", f"material.tensile_strength={strength}"] + short), out_dir=tmp_path / f"s{k}")
        s = single.run().summary
        a = gw.read_history(tmp_path / "ens" / f"world_{k:03d}" / "history.csv")
        b = gw.read_history(tmp_path / f"s{k}" / "history.csv")
        for column in b:
            assert np.array_equal(a[column], b[column], equal_nan=True), f"world {k}: {column}"
        assert result.world_summaries[k]["material"] == s["material"]
        broken.append(s["broken_beams"])
    assert broken[0] > broken[1]


def test_varied_fracture_energy_gives_each_world_its_single_run(tmp_path):
    """Check that ensemble.vary = material.fracture_energy [1, 100] J/m^2 gives each world the single run
    of its fracture energy bit for bit, and that the two differ (the bonds soften to other ends)."""
    vary = 'ensemble.vary={"material.fracture_energy" = [1.0, 100.0]}'
    short = ["simulation.duration=3.0e-4"]
    gw.Ensemble(_config(tmp_path, ["ensemble.seeds=[4]", vary] + short), out_dir=tmp_path / "ens").run()
    broken = []
    for k, g_f in enumerate((1.0, 100.0)):
        s = gw.Simulation(_config(tmp_path, ["simulation.seed=4", f"material.fracture_energy={g_f}"] + short), out_dir=tmp_path / f"s{k}").run().summary
        a = gw.read_history(tmp_path / "ens" / f"world_{k:03d}" / "history.csv")
        b = gw.read_history(tmp_path / f"s{k}" / "history.csv")
        for column in b:
            assert np.array_equal(a[column], b[column], equal_nan=True), f"world {k}: {column}"
        broken.append((s["energy_broken"], s["kinetic_energy"]))
    assert broken[0] != broken[1]


def test_varied_strength_refuses_calibrated_beams(tmp_path, capsys):
    """Check that varying a material strength with calibrated beams is one line and exit code 2."""
    path = tmp_path / "crush.toml"
    path.write_text(CRUSH)
    bad = ['ensemble.vary={"material.tensile_strength" = [1e6, 2e6]}', "ensemble.count=2", "material.beam_tensile_strength=1e7"]
    assert main(["run", str(path), "--out", str(tmp_path / "o")] + [a for o in bad for a in ("--set", o)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ensemble.vary" in err[0]
