"""The crush rig: container walls, deposit packing, settling, the pressure plate and its stop rules."""

import textwrap

import numpy as np
import pytest
from helpers import CRUSH

import granwarp as gw
from granwarp.cli import main
from granwarp.contact import common_plane
from granwarp.packing import assign_diameters, box_walls, deposit_spheres
from granwarp.scene import build_grains


def _config(tmp_path, text, overrides=()):
    path = tmp_path / "crush.toml"
    path.write_text(textwrap.dedent(text))
    return gw.load_config(path, overrides=list(overrides))


def test_box_walls_point_into_the_box():
    """Check that the five box planes have unit normals pointing inward and contain the box faces."""
    lo, hi = np.array([0.0, -0.1, 0.2]), np.array([0.3, 0.1, 0.5])
    inside = 0.5 * (lo + hi)
    walls = box_walls(lo, hi)
    assert [w[0] for w in walls][0] == "base"
    for name, point, normal in walls:
        np.testing.assert_allclose(np.linalg.norm(normal), 1.0)
        assert np.dot(inside - point, normal) > 0.0, name
    corner = np.array([lo[0], hi[1], lo[2]])  # lies on the base, x min and y max planes
    on = [abs(np.dot(corner - p, n)) < 1e-12 for _, p, n in walls]
    assert on == [True, True, False, False, True]


def test_deposit_settles_inside_without_overlap():
    """Check that deposited spheres rest inside the box, barely overlapping, reproducibly from the seed."""
    rng = np.random.default_rng(0)
    d = assign_diameters([0.02, 0.03], 24, rng)
    assert sorted(np.unique(d)) == [0.02, 0.03] and np.sum(d == 0.02) == 12
    lo, hi = [0.0, 0.0, 0.0], [0.1, 0.08, 0.4]
    centers, info = deposit_spheres(d, lo, hi, density=2400.0, seed=5)
    r = 0.5 * d
    # inside every wall, within the deposit's own tolerance (overlap <= 1e-3 d, see the docstring)
    assert np.all(centers[:, 2] - r > -2e-3 * d)
    assert np.all(centers[:, :2] - r[:, None] > -2e-3 * d[:, None])
    assert np.all(hi[0] - centers[:, 0] - r > -2e-3 * d) and np.all(hi[1] - centers[:, 1] - r > -2e-3 * d)
    dist = np.linalg.norm(centers[:, None] - centers[None], axis=2)
    gap = dist - (r[:, None] + r[None])
    np.fill_diagonal(gap, np.inf)
    assert gap.min() > -2e-3 * d.min()
    # at rest: no grain hovers (each touches the base or another grain within 1e-3 d)
    touching = (centers[:, 2] - r < 1e-3 * d) | (gap.min(axis=1) < 1e-3 * d)
    assert touching.all()
    assert info["kinetic_ratio"] < 1e-4
    # the reported deepest wall penetration is the one of these centers (base and four sides)
    pressed = max((r - (centers[:, 2] - lo[2])).max(), (r[:, None] - centers[:, :2]).max(),
                  (r - (hi[0] - centers[:, 0])).max(), (r - (hi[1] - centers[:, 1])).max(), 0.0)
    np.testing.assert_allclose(info["max_wall_overlap"], pressed, rtol=1e-12)
    again, _ = deposit_spheres(d, lo, hi, density=2400.0, seed=5)
    np.testing.assert_array_equal(again, centers)
    other, _ = deposit_spheres(d, lo, hi, density=2400.0, seed=6)
    assert not np.allclose(other, centers)


def test_sequential_deposit_drops_the_grains_one_by_one_and_rests():
    """Check that packing.order = "sequential" releases the grains one at a time (the deposit lasts
    at least count - 1 release intervals), that they rest inside the box on the base or on each
    other, barely overlapping, and that the seed reproduces it."""
    d = np.full(10, 0.03)
    lo, hi = [0.0, 0.0, 0.0], [0.08, 0.08, 0.4]
    centers, info = deposit_spheres(d, lo, hi, density=2400.0, seed=3, order="sequential")
    r = 0.5 * d
    assert info["release_interval"] == pytest.approx(1.5 * np.sqrt(2.0 * 0.03 / 9.81))
    assert info["time"] >= (len(d) - 1) * info["release_interval"]
    assert info["kinetic_ratio"] < 1e-4
    # inside every wall: the spring is sized to squeeze a grain 1e-3 d under the column's mean weight,
    # force chains press the most loaded 2-3 times deeper (the deposit's docstring; 2.2e-3 d here)
    tol = 3.0e-3 * d
    assert np.all(centers[:, 2] - r > -tol) and np.all(centers[:, :2] - r[:, None] > -tol[:, None])
    assert np.all(hi[0] - centers[:, 0] - r > -tol) and np.all(hi[1] - centers[:, 1] - r > -tol)
    dist = np.linalg.norm(centers[:, None] - centers[None], axis=2)
    gap = dist - (r[:, None] + r[None])
    np.fill_diagonal(gap, np.inf)
    assert gap.min() > -tol.min()
    assert np.all((centers[:, 2] - r < 1e-3 * d) | (gap.min(axis=1) < 1e-3 * d))  # none hovers
    assert len(np.unique(np.round(centers[:, 2] / 0.005))) > 2  # they piled up, not one layer
    again, _ = deposit_spheres(d, lo, hi, density=2400.0, seed=3, order="sequential")
    np.testing.assert_array_equal(again, centers)
    with pytest.raises(gw.ConfigError, match="packing.order"):
        deposit_spheres(d, lo, hi, density=2400.0, order="rain")


def test_a_held_sphere_neither_moves_nor_touches():
    """Check the deposit kernel's hold: of two spheres at one point, the one not yet released keeps
    its place and feels nothing, and the released one falls as if alone (gravity only)."""
    import warp as wp

    from granwarp.kernels.deposit import launch_deposit_step

    x = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5]], np.float32)
    spheres = {
        "release_step": wp.array(np.array([0, 10], np.int32), dtype=wp.int32),
        "x": wp.array(x, dtype=wp.vec3), "v": wp.zeros(2, dtype=wp.vec3), "w": wp.zeros(2, dtype=wp.vec3),
        "force": wp.zeros(2, dtype=wp.vec3), "torque": wp.zeros(2, dtype=wp.vec3),
        "radius": wp.array(np.full(2, 0.01, np.float32), dtype=float), "mass": wp.array(np.full(2, 0.01, np.float32), dtype=float),
    }
    walls = {"point": wp.array(np.zeros((1, 3), np.float32), dtype=wp.vec3), "normal": wp.array(np.array([[0, 0, 1]], np.float32), dtype=wp.vec3)}
    params = {"max_radius": 0.01, "kn": 1.0e4, "damping_ratio": 0.1, "friction": 0.3, "local_damping": 0.0, "gravity": wp.vec3(0.0, 0.0, -9.81)}
    grid = wp.HashGrid(8, 8, 8)
    for step in range(5):
        grid.build(spheres["x"], 0.02)
        launch_deposit_step(grid, spheres, walls, params, 1.0e-3, step)
    xs, vs = spheres["x"].numpy(), spheres["v"].numpy()
    np.testing.assert_array_equal(xs[1], x[1])
    np.testing.assert_array_equal(vs[1], 0.0)
    np.testing.assert_allclose(vs[0], [0.0, 0.0, -5 * 9.81e-3], rtol=1e-5)  # no push from the held one


def test_settle_closes_the_gap_between_meshed_grains(tmp_path):
    """Check that grains.settle leaves two stacked faceted grains touching (common plane depth ~ 0)."""

    def deepest(cfg):
        points, tets, grain, _, _ = build_grains(cfg)
        verts = points[tets]
        a, b = verts[grain == 0], verts[grain == 1]
        low_b = b[np.argsort(b[:, :, 2].min(axis=1))[:40]]  # the top grain's lowest tets
        high_a = a[np.argsort(-a[:, :, 2].max(axis=1))[:40]]
        pa = np.repeat(high_a, len(low_b), axis=0)
        pb = np.tile(low_b, (len(high_a), 1, 1))
        depth = common_plane(pa, pb)[1]
        return float(depth.max()), float(points[tets[grain == 0]][..., 2].min())

    loose, _ = deepest(_config(tmp_path, CRUSH.replace("settle = true", "settle = false").replace("0.06, 0.02, 0.0201", "0.02, 0.02, 0.0602")))
    cfg = _config(tmp_path, CRUSH.replace("0.06, 0.02, 0.0201", "0.02, 0.02, 0.0602"))
    touching, floor = deepest(cfg)
    assert loose < -2e-4  # the inscribed polyhedra of a coarse mesh leave a visible gap
    assert abs(touching) < 1e-7  # settled: the closest tets touch (depth = -gap)
    assert abs(floor) < 1e-12  # the bottom grain rests on the base


def test_reduced_crush_stops_at_stop_force_in_balance(tmp_path):
    """Check a 2-grain crush: the plate load rises, the run stops at the first step whose load reaches
    stop_force, base force plus side friction balance plate force plus weight within 10%, and the
    kinetic-to-work column uses the mass-scaled kinetic energy."""
    cfg = _config(tmp_path, CRUSH)
    sim = gw.Simulation(cfg, out_dir=tmp_path / "out")
    result = sim.run()
    s = result.summary
    assert s["stop_reason"] == "stop_force"
    # the device recorded the first crossing at exactly the last step taken
    assert int(sim.state.stop_step.numpy()[0]) == s["steps"] == int(sim.state.step_counter.numpy()[0])
    assert s["final_plate_force"] >= 1000.0
    np.testing.assert_allclose(s["peak_plate_force"], s["final_plate_force"])
    history = gw.read_history(tmp_path / "out" / "history.csv")
    force = history["plate_force"]
    n = len(force)
    assert force[: n // 3].max() < 0.5 * force[-1]  # it rises
    assert np.all(np.diff(history["plate_displacement"]) > 0)
    # vertical balance of the bed at the end (the measured forces of the last step)
    support = s["final_base_force"] + s["final_side_force"]
    np.testing.assert_allclose(support, s["final_plate_force"] + s["bed_weight"], rtol=0.10)
    assert history["force_left"][-1] > 0.0
    assert (tmp_path / "out" / "load_displacement.png").stat().st_size > 10_000
    # the kinetic energy against the plate work is that of the mass-scaled dynamics (S = 100 here)
    worked = history["work_plate"] > 0.0
    np.testing.assert_allclose(history["kinetic_to_work"][worked],
                               history["kinetic_energy_inertial"][worked] / history["work_plate"][worked], rtol=1e-5)


def test_plate_stops_at_stop_displacement(tmp_path):
    """Check that the plate travels stop_displacement (to within one step) and the run stops there."""
    cfg = _config(
        tmp_path,
        CRUSH,
        ["plate.stop_displacement=2.0e-4", "plate.velocity=0.5", "simulation.block_contact=false", "plate.stop_force=1e7"],
    )
    sim = gw.Simulation(cfg)
    s = sim.run().summary
    assert s["stop_reason"] == "stop_displacement"
    step_travel = 0.5 * s["dt"]
    assert 2.0e-4 - 1e-9 <= s["final_plate_displacement"] < 2.0e-4 + step_travel * 1.01


@pytest.mark.parametrize("watched", [True, False])
def test_plate_ramp_follows_the_linear_speed_rise(tmp_path, watched):
    """Check that with plate.ramp_time T the plate travels v t^2 / (2 T) during the ramp and
    v (t - T / 2) after it (history, to a hundredth of the ramp's travel), and that the run stops at
    stop_displacement counted with the ramp; with a stop force (chunked steps) and without one (the
    plain loop)."""
    v, T = 0.5, 4.0e-4
    text = CRUSH if watched else CRUSH.replace("stop_force = 1000.0\n", "")
    over = [f"plate.velocity={v}", f"plate.ramp_time={T}", "plate.stop_displacement=4.0e-4", "simulation.block_contact=false",
            "simulation.output_interval=2.0e-5"]
    cfg = _config(tmp_path, text, over + (["plate.stop_force=1.0e7"] if watched else []))
    assert (cfg.plate.stop_force is not None) == watched
    sim = gw.Simulation(cfg, out_dir=tmp_path / "ramp")
    s = sim.run().summary
    assert s["stop_reason"] == "stop_displacement"
    h = gw.read_history(tmp_path / "ramp" / "history.csv")
    t, d = h["time"], h["plate_displacement"]
    expected = np.where(t < T, 0.5 * v * t**2 / T, v * (t - 0.5 * T))
    assert (t < T).sum() >= 10 and (t > T).sum() >= 5
    np.testing.assert_allclose(d, expected, atol=0.01 * 0.5 * v * T)
    # 4e-4 m at 0.5 m/s after a 4e-4 s ramp: 1e-4 m during the ramp, 3e-4 m at full speed
    assert 4.0e-4 - 1e-9 <= s["final_plate_displacement"] < 4.0e-4 + 0.5 * s["dt"] * 1.01


def test_bad_plate_ramp_time_is_refused(tmp_path):
    """Check that a negative plate.ramp_time is refused with a message that names the field."""
    with pytest.raises(gw.ConfigError, match="plate.ramp_time"):
        _config(tmp_path, CRUSH, ["plate.ramp_time=-1e-3"])


def test_polydisperse_packing_builds_two_templates(tmp_path):
    """Check that a [packing] deposit with two diameters meshes both sizes and keeps their volumes."""
    text = CRUSH.replace("centers = [[0.02, 0.02, 0.0201], [0.06, 0.02, 0.0201]]", "").replace("settle = true", "")
    text += "[packing]\ncount = 4\ndiameters = [0.03, 0.04]\n"
    text = text.replace("upper = [0.0802, 0.0402, 0.2]", "upper = [0.09, 0.09, 0.3]")
    cfg = _config(tmp_path, text)
    points, tets, grain, representatives, layout = build_grains(cfg)
    assert len(representatives) == 2
    d = layout["diameters"]
    verts = points[tets]
    vol = np.abs(np.einsum("ni,ni->n", verts[:, 1] - verts[:, 0], np.cross(verts[:, 2] - verts[:, 0], verts[:, 3] - verts[:, 0]))) / 6
    per_grain = np.bincount(grain, weights=vol)
    # each grain is an instance of the mesh of its own diameter (same volume to round-off)
    from granwarp.mesh import mesh_sphere

    expected = np.array([mesh_sphere(float(x), 0.012).volume for x in d])
    np.testing.assert_allclose(per_grain, expected, rtol=1e-9)
    assert per_grain[d == 0.04].min() > 1.5 * per_grain[d == 0.03].max()
    assert layout["deposit"]["kinetic_ratio"] < 1e-4


BAD = [
    ("centers and packing", "[packing]\ncount = 3\n", "not both"),
    ("packing without container", "[packing]\ncount = 3\n", "needs a [container]"),
    ("unknown measuring wall", '[[measuring_points]]\nname = "m"\ncenter = [0, 0, 0]\nradius = 0.01\nwall = "roof"\n', "measuring_points[1].wall"),
    ("inverted box", "", "container.upper[2]"),
    ("sideways plate in a box", "", "plate.axis"),
    ("wall named like a box wall", '[[walls]]\nname = "base"\npoint = [0, 0, 0]\nnormal = [0, 0, 1]\n', "walls[0].name"),
    ("grain outside the box", "", "outside the container"),
    ("negative plate speed", "", "plate.velocity"),
]


@pytest.mark.parametrize("name,extra,needle", BAD, ids=[b[0] for b in BAD])
def test_bad_rig_config_exits_2(tmp_path, capsys, name, extra, needle):
    """Check that rig mistakes (packing without box, unknown wall, inverted box, bad plate) exit 2 in one line."""
    text = CRUSH + extra
    if name == "packing without container":
        text = text.replace("[container]\nlower = [0.0, 0.0, 0.0]\nupper = [0.0802, 0.0402, 0.2]\nfriction = 0.3\n", "")
        text = text.replace("centers = [[0.02, 0.02, 0.0201], [0.06, 0.02, 0.0201]]", "").replace("settle = true", "")
        text = text.replace('[[measuring_points]]\nname = "left"\ncenter = [0.02, 0.02, 0.0]\nradius = 0.012\n', "")
    if name == "sideways plate in a box":
        text = text.replace("velocity = 0.05", 'velocity = 0.05\naxis = "x"')
    if name == "grain outside the box":
        text = text.replace("[0.06, 0.02, 0.0201]", "[0.07, 0.02, 0.0201]")
    if name == "inverted box":
        text = text.replace("upper = [0.0802, 0.0402, 0.2]", "upper = [0.0802, 0.0402, -0.2]")
    if name == "negative plate speed":
        text = text.replace("velocity = 0.05", "velocity = -0.05")
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(text))
    code = main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("granwarp: error:") and needle in err[0], err


@pytest.mark.parametrize("ramp", [0.0, 8.0e-4])
def test_plate_run_resumes_bit_identically(tmp_path, ramp):
    """Check that a crush stopped half-way and resumed from its checkpoint equals the uninterrupted run
    (plate position, load peak, plate work, stop trigger and every other state array), also when
    the checkpoint falls inside the plate's speed ramp."""
    from granwarp.simulation import resume_simulation

    over = ["simulation.dt=3.0e-7", "simulation.output_interval=1.2e-4", "plate.velocity=0.5", "plate.stop_force=1.0e5",
            f"plate.ramp_time={ramp}"]
    cfg_a = _config(tmp_path, CRUSH, over + ["simulation.duration=1.2e-3"])
    a = gw.Simulation(cfg_a, out_dir=tmp_path / "A")
    sa = a.run().summary
    assert sa["peak_plate_force"] > 10.0  # the plate is loading the grains
    cfg_b = _config(tmp_path, CRUSH, over + ["simulation.duration=6.0e-4"])
    gw.Simulation(cfg_b, out_dir=tmp_path / "B").run()
    b = resume_simulation(tmp_path / "B", overrides=["simulation.duration=1.2e-3"])
    sb = b.run().summary
    assert sb["steps"] == sa["steps"] == 4000
    for name in a.state.array_names:
        np.testing.assert_array_equal(getattr(b.state, name).numpy(), getattr(a.state, name).numpy(), err_msg=name)
    ha, hb = gw.read_history(tmp_path / "A" / "history.csv"), gw.read_history(tmp_path / "B" / "history.csv")
    for key in ("plate_displacement", "plate_force", "base_force", "kinetic_energy"):
        np.testing.assert_array_equal(hb[key], ha[key], err_msg=key)


def _per_wall_pairs(data, walls):
    """The block-wall pairs of a current checkpoint's ``data`` in the layout of format version 6: a
    slot per block and wall, and the contact mask (bit k: the pair with wall k is in contact)."""
    slots = np.asarray(data.pop("state/block_wall_slots")).astype(np.int64)
    n = len(slots)
    k_slots = len(data["state/wall_contact_work"]) // n
    held = ((slots[:, None] >> (8 * np.arange(k_slots))[None, :]) & 255) - 1
    rows, cols = np.nonzero(held >= 0)
    data["state/block_wall_mask"] = np.bitwise_or.reduce(np.where(held >= 0, 1 << np.maximum(held, 0), 0), axis=1).astype(np.int32)
    for key in ("state/wall_tangential", "state/wall_normal_spring", "state/wall_contact_work"):
        a = np.asarray(data[key]).reshape((n, k_slots) + np.asarray(data[key]).shape[1:])
        out = np.zeros((n, walls) + a.shape[2:], dtype=a.dtype)
        out[rows, held[rows, cols]] = a[rows, cols]
        data[key] = out.reshape((n * walls,) + a.shape[2:])
    del data["state/wall_slot_overflow"]
    return data


@pytest.mark.parametrize("version", [4, 6])
def test_older_checkpoints_resume_with_their_wall_pairs_converted(tmp_path, version):
    """Check that a checkpoint of format version 6 (a slot per block and wall, a contact mask) or 4
    (no mask either: it is derived from the pairs' overlaps, which version 4 zeroed whenever a pair
    opened) resumes to the same run as the current format (the pairs in contact move into the
    blocks' slots)."""
    import shutil

    from granwarp import checkpoint as ck
    from granwarp.simulation import resume_simulation

    over = ["simulation.dt=3.0e-7", "simulation.output_interval=1.2e-4", "plate.velocity=0.5", "plate.stop_force=1.0e5"]
    a = gw.Simulation(_config(tmp_path, CRUSH, over + ["simulation.duration=1.2e-3"]), out_dir=tmp_path / "A")
    a.run()
    gw.Simulation(_config(tmp_path, CRUSH, over + ["simulation.duration=6.0e-4"]), out_dir=tmp_path / "B").run()
    shutil.copytree(tmp_path / "B", tmp_path / "B_old")
    with np.load(tmp_path / "B" / ck.CHECKPOINT_NAME) as npz:
        data = {k: npz[k] for k in npz.files}
    assert np.any(data["state/block_wall_slots"] != 0)  # some blocks touch walls at the checkpoint
    data = _per_wall_pairs(data, a.model.world_wall_count)
    if version == 4:
        del data["state/block_wall_mask"]
    data["format_version"] = np.array(version, dtype=np.int64)
    np.savez(tmp_path / "B_old" / ck.CHECKPOINT_NAME, **data)
    b = resume_simulation(tmp_path / "B_old", overrides=["simulation.duration=1.2e-3"])
    b.run()
    for name in a.state.array_names:
        np.testing.assert_array_equal(getattr(b.state, name).numpy(), getattr(a.state, name).numpy(), err_msg=name)


def test_settle_rests_a_small_grain_on_a_larger_ones_shoulder():
    """Check that settling lowers a small grain onto the shoulder of a larger one, not through it."""
    from granwarp.mesh import instance_grains, mesh_sphere
    from granwarp.packing import settle_grains

    ident = np.array([[0.0, 0.0, 0.0, 1.0]])
    p1, t1, g1 = instance_grains(mesh_sphere(0.06, 0.012), np.array([[0.0, 0.0, 0.0301]]), np.ones(1), ident)
    p2, t2, g2 = instance_grains(mesh_sphere(0.02, 0.008), np.array([[0.038, 0.0, 0.047]]), np.ones(1), ident)
    points = settle_grains(np.concatenate([p1, p2]), np.concatenate([t1, t2 + len(p1)]), np.concatenate([g1, g2 + 1]), 0.0)
    big, small = points[: len(p1)][t1], points[len(p1):][t2]
    assert small[..., 2].min() > 0.01  # it did not fall to the floor
    pa = np.repeat(big, len(small), axis=0)
    pb = np.tile(small, (len(big), 1, 1))
    depth = common_plane(pa, pb)[1]
    assert abs(depth.max()) < 1e-7  # touching, not overlapping
