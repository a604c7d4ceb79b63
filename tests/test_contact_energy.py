"""Energy of the overlap-volume normal contact law (``material.contact_law = "overlap_volume"``).

The normal spring is the potential ``W = kn V d / 2``, ``d = smax(d_v, V / A_ref)``, of the overlap
volume and the vertex depth (see ``granwarp.kernels.contact_force``), applied as its exact
force and torque: an elastic impact gives
back the kinetic energy it took, and the books hold ``W`` itself. The common plane's ``kn A d`` is
not a potential: the same elastic spheres gain kinetic energy on the floor (printed with ``-s``).
Coarse meshes (4 cm spheres of 1.5 cm tets, 78 blocks), no gravity unless said.
"""

import textwrap

import meshio
import numpy as np
import pytest
import warp as wp
from helpers import DEVICES
from tet_pairs import edge_edge_pairs, random_pairs, vertex_vertex_pairs

import granwarp as gw
from granwarp.builder import Material, ModelBuilder
from granwarp.contacts import Contacts
from granwarp.diagnostics import diagnostics, energy_budget
from granwarp.geometry import quat_to_matrix
from granwarp.kernels.contact_force import overlap_spring
from granwarp.kernels.overlap import tet_overlap
from granwarp.mesh import instance_grains, matrix_to_quat, mesh_box, mesh_sphere, random_quaternions
from granwarp.solver import Solver

DIAMETER, MESH = 0.04, 0.015
ELASTIC = {"restitution": 1.0, "friction": 0.0, "unbreakable": True}


def grain_kinetic(model, state):
    """Kinetic energy (J) of each grain: translation plus rotation of its blocks (from the state)."""
    v = state.block_velocity.numpy().astype(np.float64)
    w = state.block_angular_velocity.numpy().astype(np.float64)
    L = state.block_angular_momentum.numpy().astype(np.float64)
    e = 0.5 * model.host["block_mass"] * np.einsum("ni,ni->n", v, v) + 0.5 * np.einsum("ni,ni->n", w, L)
    return np.bincount(model.host["block_grain"], weights=e, minlength=model.grain_count)


def floor_impacts(law, count, device, seed=0, dt_safety=0.9):
    """``count`` elastic spheres in random orientations (from ``seed``) side by side, each arriving
    at the floor at 1 m/s, no block contact. Returns each grain's kinetic energy after / before."""
    template = mesh_sphere(DIAMETER, MESH)
    quats = random_quaternions(count, np.random.default_rng(seed))
    centers = np.c_[1.5 * DIAMETER * np.arange(count), np.zeros((count, 2))]
    points, tets, grain = instance_grains(template, centers, np.ones(count), quats)
    lowest = np.full(count, np.inf)
    np.minimum.at(lowest, grain, points[tets][:, :, 2].min(axis=1))
    points[:, 2] -= lowest[_point_grain(tets, grain, len(points))] - 1.0e-6  # 1 um above the floor
    b = ModelBuilder(Material(contact_law=law, **ELASTIC), gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, tets, grain, velocity=(0.0, 0.0, -1.0))
    b.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), friction=0.0, name="floor")
    model = b.finalize(device)
    state, control, solver = model.state(), model.control(), Solver(model)
    dt = dt_safety * model.dt_critical
    before = grain_kinetic(model, state)
    touched = np.zeros(count, bool)
    for _ in range(2000):
        for _ in range(50):
            solver.step(state, state, control, None, dt)
        touching = np.bincount(model.host["block_grain"], weights=state.block_wall_slots.numpy() != 0, minlength=count) > 0
        touched |= touching
        if touched.all() and not touching.any():
            break
    else:
        raise AssertionError("the impacts did not end")
    return grain_kinetic(model, state) / before


def _point_grain(tets, grain, n):
    """The grain of each point (n,) from its tets."""
    out = np.zeros(n, int)
    out[tets.ravel()] = np.repeat(grain, 4)
    return out


@pytest.mark.parametrize("device", DEVICES)
def test_elastic_floor_impacts_keep_their_kinetic_energy(device):
    """Check that elastic meshed spheres in 20 random orientations leave the floor with at most
    1.002 of their kinetic energy under the overlap-volume law (the common plane gains more in
    some orientations: its twin on the first three orientations is the check that this can fail)."""
    ratio = floor_impacts("overlap_volume", 20, device)
    print(f"\noverlap volume: kinetic energy after / before {ratio.min():.6f} - {ratio.max():.6f}")
    assert np.all(ratio <= 1.002)
    assert np.all(ratio > 0.99)  # the impacts happened and little went into vibration
    plane = floor_impacts("common_plane", 3, device)
    print(f"common plane (first 3): {np.array2string(plane, precision=5)}")
    assert plane.max() > 1.002


def pair_model(A, B, law, device, spacing=0.03):
    """Blocks A[k], B[k] (n, 4, 3) m, each its own grain, the pairs on a grid ``spacing`` apart, B
    built at rest turned and shifted away and placed back onto B by the state's displacement and
    orientation. Returns model and state."""
    n = A.shape[0]
    rng = np.random.default_rng(1)
    side = int(np.ceil(np.cbrt(n)))
    offset = spacing * np.stack(np.unravel_index(np.arange(n), (side, side, side)), axis=1)
    R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    R *= np.sign(np.linalg.det(R))[:, None, None]
    cb = B.mean(axis=1)
    shift = np.array([0.0, 0.5 * spacing, 0.0])
    B_rest = cb[:, None, :] + np.einsum("nji,nkj->nki", R, B - cb[:, None, :]) + shift  # R^T (B - c_B)
    points = np.concatenate([(A + offset[:, None, :]).reshape(-1, 3), (B_rest + offset[:, None, :]).reshape(-1, 3)])
    tets = np.arange(8 * n).reshape(2 * n, 4)
    b = ModelBuilder(Material(contact_law=law, **ELASTIC), gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, tets, np.arange(2 * n))
    model = b.finalize(device)
    state = model.state()
    u = np.zeros((2 * n, 3))
    u[n:] = -shift
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2 * n, 1))
    q[n:] = matrix_to_quat(R)
    state.block_displacement.assign(u.astype(np.float32))
    state.block_orientation.assign(q.astype(np.float32))
    return model, state


@pytest.mark.parametrize("device", DEVICES)
def test_every_overlapping_pair_gets_its_force_and_torque(device):
    """Check that through the block-contact stage every overlapping pair (random, deep, vertex-vertex
    and edge-edge overlaps of 5 mm tets; nested and identical pairs have no gradient and are left out)
    gets the gradient of W = kn V d / 2 (the overlap's wrench times dW/dV plus the vertices'
    pushes dW/dd_v), equal and opposite."""
    rng = np.random.default_rng(3)
    parts = [random_pairs(rng, 40, 0.9), random_pairs(rng, 20, 0.2)]
    parts += [vertex_vertex_pairs(rng, 20, rng.uniform(0.01, 0.3, 20)), edge_edge_pairs(rng, 20, rng.uniform(0.01, 0.3, 20))]
    A = 5.0e-3 * np.concatenate([p[0] for p in parts])
    B = 5.0e-3 * np.concatenate([p[1] for p in parts])
    n = A.shape[0]
    model, state = pair_model(A, B, "overlap_volume", device)
    contacts = Contacts(model)
    contacts.build(state)
    contacts.offset.fill_(0.0)  # pairs that overlap on their first evaluation count as new contacts
    Solver(model).step(state, state, model.control(), contacts, 1.0e-12)
    force = state.block_force.numpy().astype(np.float64)
    torque = state.block_torque.numpy().astype(np.float64)
    # the pairs as the kernel sees them: vertices from the state's pose
    x = model.host["block_rest_position"] + state.block_displacement.numpy()
    verts = x[:, None, :] + np.einsum("nij,nkj->nki", quat_to_matrix(state.block_orientation.numpy().astype(np.float64)), model.host["block_rest_vertices"])
    ref = tet_overlap(verts[:n], verts[n:], device=device)
    overlapping = ref["volume"] > 0
    assert overlapping.sum() > 0.8 * n
    a_ref = np.minimum(model.host["block_face_area"][:n], model.host["block_face_area"][n:])
    kn, vol, d_v = model.contact_normal_stiffness, ref["volume"], ref["depth"]
    vertex = d_v > 0
    _, k, g = smooth_potential(vol, d_v, a_ref)
    k, g = kn * k, kn * g  # dW/dV (Pa) and dW/dd_v (N)
    push = g[:, None] * ref["depth_gradient"]
    c_a, c_b = verts[:n].mean(axis=1), verts[n:].mean(axis=1)
    couple = g[:, None] * ref["depth_moment"]
    want_f = k[:, None] * ref["force_b"] + push
    want_tb = k[:, None] * ref["torque_b"] + couple + np.cross(ref["centroid"] - c_b, push)
    want_ta = k[:, None] * ref["torque_a"] - couple - np.cross(ref["centroid"] - c_a, push)
    scale = np.linalg.norm(want_f, axis=1)  # N
    size = np.linalg.norm(A[:, 0] - A[:, 1], axis=1)  # m
    assert np.all(np.linalg.norm(force[n:][overlapping], axis=1) > 0.0)
    assert np.all(force[n:][~overlapping] == 0.0)
    # the kernel's vertices and the reference's differ by the float32 rounding of the pose
    o = overlapping
    scale, size = scale[o], size[o]
    err_f = np.linalg.norm(force[n:][o] - want_f[o], axis=1) / scale
    err_tb = np.linalg.norm(torque[n:][o] - want_tb[o], axis=1) / (scale * size)
    err_ta = np.linalg.norm(torque[:n][o] - want_ta[o], axis=1) / (scale * size)
    print(f"\n{o.sum()} of {n} pairs overlap, {np.count_nonzero(vertex[o])} by a vertex; errors: force {err_f.max():.1e}, torques {err_tb.max():.1e} {err_ta.max():.1e} of |F| times the edge")
    # beyond 1e-3, the float32 rounding of the pose (4 eps32 of the world coordinates) against the
    # depth: a pair overlapping by 1e-7 m at 0.03 m from the origin feels it at the percent level
    depth = np.maximum(d_v, vol / a_ref)[o]
    bound = 1e-3 + 4 * np.finfo(np.float32).eps * np.abs(verts).max() / depth
    np.testing.assert_array_equal(force[:n], -force[n:])
    assert np.all(err_f < bound) and np.all(err_tb < bound) and np.all(err_ta < bound)
    assert np.count_nonzero(bound < 2e-3) > 0.6 * o.sum()  # most pairs at the tight bound (68 of 93)


def smooth_potential(volume, vertex_depth, a_ref, blend=0.1):
    """float64 ``W / kn = V d / 2``, ``d = smax(d_v, V / A_ref)`` (the smooth maximum
    ``(a + b + sqrt((a - b)^2 + e^2 (a + b)^2)) / 2``), and its partials ``dW/dV``, ``dW/dd_v`` per kn."""
    a, b = vertex_depth, volume / a_ref
    root = np.sqrt((a - b) ** 2 + blend**2 * (a + b) ** 2)
    safe = np.where(root > 0, root, 1.0)
    d = 0.5 * (a + b + root)
    d_a = np.where(root > 0, 0.5 * (1 + ((a - b) + blend**2 * (a + b)) / safe), 0.0)
    d_b = np.where(root > 0, 0.5 * (1 + (blend**2 * (a + b) - (a - b)) / safe), 0.0)
    on = volume > 0
    return np.where(on, 0.5 * volume * d, 0.0), np.where(on, 0.5 * d + 0.5 * volume * d_b / a_ref, 0.0), np.where(on, 0.5 * volume * d_a, 0.0)


def pair_potential(model, state, contacts):
    """Sum of W = kn V smax(d_v, V / A_ref) / 2 (J) over the candidate pairs of ``contacts``, from the
    host overlap of their current pose (independent of the books)."""
    total = contacts.broad.candidate_start.numpy()[-1]
    i = contacts.broad.candidate_owner.numpy()[:total]
    j = contacts.broad.candidate_block.numpy()[:total]
    x = model.host["block_rest_position"] + state.block_displacement.numpy()
    R = quat_to_matrix(state.block_orientation.numpy().astype(np.float64))
    verts = x[:, None, :] + np.einsum("nij,nkj->nki", R, model.host["block_rest_vertices"])
    ov = tet_overlap(verts[i], verts[j], device=model.device)
    a_ref = np.minimum(model.host["block_face_area"][i], model.host["block_face_area"][j])
    w, _, _ = smooth_potential(ov["volume"], ov["depth"], a_ref)
    return float(np.sum(model.contact_normal_stiffness * w))


#: kn (Pa/m) of the two-sphere collision: about 0.1 E/h for these tets, a tenth of the law's default
#: (conservation holds at any kn; the floor impacts above run at the default), for a 3 times larger step
COLLISION_KN = 5.0e11


def two_spheres(device, law="overlap_volume", **material):
    """Two coarse spheres meeting at 1 m/s, 3 mm off-centre (no gravity, no walls), ``kn`` =
    :data:`COLLISION_KN` unless given: a Simulation."""
    material.setdefault("contact_stiffness", COLLISION_KN)
    raw = {
        "simulation": {"device": device, "duration": 1.0, "gravity": [0.0, 0.0, 0.0], "seed": 4, "dt_safety": 0.9},
        "material": dict(ELASTIC, contact_law=law, **material),
        "grains": {"diameter": DIAMETER, "mesh_size": MESH, "centers": [[-0.0201, 0.0, 0.0], [0.0201, 0.0, 0.003]], "velocity": [[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]]},
        "output": {"frames": 0},
    }
    return gw.Simulation(gw.config.validate(raw), device=device)


@pytest.mark.parametrize("device", DEVICES)
def test_elastic_sphere_collision_conserves_energy(device):
    """Check that two elastic spheres colliding under the overlap-volume law hold in their contacts
    the potential of their overlaps, close their energy budget to 2e-3 during the contact and 1e-4
    after it, and part with at most 1.002 of their kinetic energy."""
    sim = two_spheres(device)
    model = sim.model
    before = grain_kinetic(model, sim.state).sum()
    touched = held = 0
    worst = 0.0
    for _ in range(1000):
        sim.advance(200)
        active = sim.contacts.read_stats()[0]
        d = diagnostics(model, sim.state, sim.contacts)
        balance = energy_budget(model, sim.state, sim.dt, sim.energy_reference, d)["energy_balance_error"]
        worst = max(worst, abs(balance))
        if active:
            touched += 1
            # the books against the overlaps of this pose (a vanishing step brings them to it)
            sim.solver.step(sim.state, sim.state, sim.control, sim.contacts, 1.0e-15)
            d = diagnostics(model, sim.state, sim.contacts)
            # frictionless contacts have no tangential spring: the books hold W and nothing else
            now = d["energy_contact_elastic"]
            if now > 0.1 * before:
                # deep in the contact; the kernel's vertices carry the float32 rounding of their world
                # position (0.02 m: 1.2e-9 m) against overlaps of ~1e-5 m: ~1e-4 of W (1.1e-4 measured)
                np.testing.assert_allclose(now, pair_potential(model, sim.state, sim.contacts), rtol=3e-4)
            held = max(held, now)
        elif touched:
            break
    else:
        raise AssertionError("the collision did not end")
    after = grain_kinetic(model, sim.state).sum()
    print(f"\ncontact held {held / before:.3f} of the kinetic energy; after / before {after / before:.6f}; worst balance {worst:.1e}; "
          f"friction {d['energy_friction'] / before:.1e}, non-conservative {d['energy_contact_nonconservative'] / before:.1e} of it")
    assert held > 0.2 * before  # the peak of the contact was sampled
    # symplectic Euler's velocities lag the positions by half a step: the books are off by O(dt)
    # while the contact works (6.8e-4 measured), and close again when it has opened
    assert worst < 2e-3
    end = energy_budget(model, sim.state, sim.dt, sim.energy_reference, d)["energy_balance_error"]
    assert abs(end) < 1e-4
    assert 0.99 < after / before <= 1.002
    # frictionless: nothing booked as friction, nothing left in contacts that opened
    assert d["energy_friction"] == 0.0 and d["energy_contact_nonconservative"] == 0.0


@pytest.mark.parametrize("device", DEVICES)
def test_overlap_law_drop_closes_its_energy_budget(device, tmp_path):
    """Check that a sphere dropped on the floor under the overlap-volume law (restitution 0.5,
    friction 0.5, gravity) closes its history's energy budget within 1% at every row."""
    config = tmp_path / "drop.toml"
    config.write_text(textwrap.dedent(f"""
        [simulation]
        device = "{device}"
        duration = 1.2e-3
        output_interval = 1.0e-4
        dt_safety = 0.9
        block_contact = false

        [material]
        contact_law = "overlap_volume"
        restitution = 0.5
        friction = 0.5
        unbreakable = true

        [grains]
        diameter = {DIAMETER}
        mesh_size = {MESH}
        centers = [[0.0, 0.0, 0.0201]]
        velocity = [0.0, 0.0, -1.0]

        [[walls]]
        point = [0.0, 0.0, 0.0]
        normal = [0.0, 0.0, 1.0]
        friction = 0.5

        [output]
        frames = 0
    """))
    result = gw.Simulation(gw.load_config(config), out_dir=tmp_path / "out").run()
    h = gw.read_history(tmp_path / "out" / "history.csv")
    s = result.summary
    print(f"\nbalance error: worst {np.abs(h['energy_balance_error']).max():.1e}; dashpot {s['energy_dashpot']:.2e} J, "
          f"friction {s['energy_friction']:.2e} J, non-conservative {s['energy_contact_nonconservative']:.1e} J, rebound {h['velocity_z'][-1]:.3f} m/s")
    assert h["velocity_z"][-1] > 0.3  # it bounced
    assert s["energy_dashpot"] > 0.1 * h["kinetic_energy"][0]
    assert np.all(np.abs(h["energy_balance_error"]) < 0.01)


@wp.kernel
def _spring_kernel(volume: wp.array(dtype=float), depth: wp.array(dtype=float), area: wp.array(dtype=float), out: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    out[i] = overlap_spring(volume[i], depth[i], area[i])


@pytest.mark.parametrize("device", DEVICES)
def test_overlap_spring_is_the_smooth_potential_down_to_first_touch(device):
    """Check the law's potential and partials against float64 over vertex and volume depths from
    equal to 1e4 apart and overlaps from 1e-24 m^3 (a first touch) to 1e-7 m^3: finite, within 1e-5."""
    rng = np.random.default_rng(11)
    n = 400
    a_ref = rng.uniform(2e-5, 2e-4, n)
    vol = 10.0 ** rng.uniform(-24, -7, n)
    d_v = (vol / a_ref) * 10.0 ** rng.uniform(-4, 4, n)
    d_v[::7] = 0.0  # edge-edge overlaps and pairs that started overlapping
    args = [wp.array(x.astype(np.float32), dtype=float, device=device) for x in (vol, d_v, a_ref)]
    out = wp.zeros(n, dtype=wp.vec4, device=device)
    wp.launch(_spring_kernel, dim=n, inputs=args, outputs=[out], device=device)
    got = out.numpy().astype(np.float64)
    vol32, d32, a32 = (x.astype(np.float32).astype(np.float64) for x in (vol, d_v, a_ref))
    w, k, g = smooth_potential(vol32, d32, a32)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got[:, 2], w, rtol=1e-5, atol=2e-38)  # W / kn below float32's normal range at a first touch
    np.testing.assert_allclose(got[:, 0], k, rtol=1e-5)
    # g = V d_a / 2 with d_a in [0, 1]: float32 cancellation in d_a where the vertex depth is the smaller
    assert np.all(np.abs(got[:, 1] - g) <= 1e-5 * (np.abs(g) + 0.5 * vol32))
    # the smooth maximum: within 10% above the larger depth, 1.1% once one is twice the other
    d = got[:, 3]
    big = np.maximum(d32, vol32 / a32)
    assert np.all(d >= big * (1 - 1e-6)) and np.all(d <= 1.1 * big * (1 + 1e-6))
    apart = np.maximum(d32, vol32 / a32) > 2 * np.minimum(d32, vol32 / a32)
    assert np.all(d[apart] <= 1.0111 * big[apart] * (1 + 1e-6))


def compressed_cubes(device, tmp_path, count, law="overlap_volume"):
    """``count`` 2 cm cubes of 7.5 mm tets stacked face to face on the floor, elastic and without any
    dissipation (unbreakable, restitution 1, no beam dashpot, frictionless), squeezed by floor and plate
    closing at 0.25 m/s: a Simulation (the cubes' faces lie flat on the walls and on each other)."""
    side = 0.02
    mesh = mesh_box(side, 0.0075)
    path = tmp_path / "cube.vtu"
    meshio.write(path, meshio.Mesh(mesh.points, [("tetra", mesh.tets)]))
    raw = {
        "simulation": {"device": device, "duration": 1.0, "gravity": [0.0, 0.0, 0.0], "dt_safety": 0.5},
        "material": dict(ELASTIC, contact_law=law, beam_damping=0.0),
        "grains": {"shape": "file", "mesh_file": str(path), "orientation": "identity", "centers": [[0.0, 0.0, (k + 0.5) * side] for k in range(count)]},
        "walls": [
            {"name": "floor", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "friction": 0.0},
            {"name": "plate", "point": [0.0, 0.0, count * side], "normal": [0.0, 0.0, -1.0], "friction": 0.0},
        ],
        "output": {"frames": 0},
    }
    sim = gw.Simulation(gw.config.validate(raw), device=device)
    sim.control.set_wall_velocity(0, (0.0, 0.0, 0.125))
    sim.control.set_wall_velocity(1, (0.0, 0.0, -0.125))
    return sim


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("count", [1, 2])
def test_cubes_squeezed_flat_close_their_energy_budget(device, tmp_path, count):
    """Check that elastic cubes pressed flat against the walls (and, stacked, against each other) by
    8 um of closing walls close their energy budget within 5e-3 once the walls have done a fifth of
    their work, and take in no kinetic energy: faces lying flat have three vertices equally deep, where
    a deepest-vertex depth has its kinks (with it the books missed 2.4% (one cube) and 1.3% (two))."""
    sim = compressed_cubes(device, tmp_path, count)
    model = sim.model
    rows = []
    while 0.25 * sim.time < 8.0e-6:
        sim.advance(max(1, round(0.5e-6 / (0.25 * sim.dt))))
        d = diagnostics(model, sim.state, sim.contacts)
        b = energy_budget(model, sim.state, sim.dt, sim.energy_reference, d)
        rows.append((d["work_walls"], b["energy_balance_error"], d["kinetic_energy_inertial"]))
    work, error, kinetic = np.asarray(rows).T
    late = work > 0.2 * work[-1]
    print(f"\n{count} cube(s): wall work {work[-1] * 1e3:.2f} mJ, balance {error[late].min():.1e} .. {error[late].max():.1e}, kinetic {kinetic[-1] / work[-1]:.1e} of the work")
    assert late.sum() >= 8
    # symplectic Euler's velocities lag the positions by half a step, and the books with them: -0.8 to
    # -2.1e-3 for one cube (halving with dt), -0.8 to -3.9e-3 for the stack, which rings on its
    # interface (kinetic 1.7% of the work; -2.3e-3 at a quarter of the step); no drift
    assert np.all(np.abs(error[late]) < 5e-3)
    assert kinetic[-1] < 0.02 * work[-1]
