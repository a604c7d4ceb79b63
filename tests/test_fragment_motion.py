"""Rigid-body motion of fragments (kernels/fragment_motion.py) against a float64 numpy oracle."""

import numpy as np
import pytest
import warp as wp
from helpers import DEVICES, quat_axis_angle

from granwarp.builder import Material, ModelBuilder
from granwarp.kernels.fragment_motion import FragmentIndex, FragmentMotion
from granwarp.kernels.loads import make_load_sums
from granwarp.mesh import instance_grains, mesh_sphere, quat_to_matrix


def oracle(model, state, label):
    """Mass, centre, velocity, angular velocity and inverse inertia about the centre of every
    fragment root, in float64 from the block state: sums of m, m x, m v, the orbital and spin
    angular momenta, and the parallel-axis inertia."""
    m = model.host["block_mass"] * model.mass_scaling
    x = model.block_rest_position.numpy().astype(float) + state.block_displacement.numpy().astype(float)
    v = state.block_velocity.numpy().astype(float)
    R = quat_to_matrix(state.block_orientation.numpy().astype(float))
    I_world = np.einsum("nij,njk,nlk->nil", R, model.host["block_inertia"] * model.mass_scaling, R)
    spin = state.block_angular_momentum.numpy().astype(float)
    out = {}
    for f in np.unique(label):
        sel = label == f
        M = m[sel].sum()
        c = (m[sel, None] * x[sel]).sum(0) / M
        V = (m[sel, None] * v[sel]).sum(0) / M
        r = x[sel] - c
        L = (m[sel, None] * np.cross(r, v[sel] - V)).sum(0) + spin[sel].sum(0)
        I = I_world[sel].sum(0) + np.einsum("n,nij->ij", m[sel], np.einsum("n,ij->nij", (r * r).sum(1), np.eye(3)) - np.einsum("ni,nj->nij", r, r))
        out[f] = (M, c, V, np.linalg.solve(I, L), np.linalg.inv(I))
    return out


@pytest.mark.parametrize("size, scaling", [(1.0, 100.0), (0.05, 1.0)], ids=["4cm-S100", "2mm-S1"])
@pytest.mark.parametrize("device", DEVICES)
def test_fragment_motion_matches_the_rigid_body_sums(device, size, scaling):
    """Check that every fragment's mass, centre of mass, velocity, angular velocity and inverse
    inertia equal the float64 sums over its blocks, for two rotated, moving grains split into three
    fragments plus a one-block fragment, with random block velocities and spins, twice in a row (the
    sums are cleared); also for 2 mm grains of 0.4 mm tets without mass scaling, whose inertia
    determinants leave float32's range (the inverses must be scaled)."""
    template = mesh_sphere(0.02, 0.008)
    template = type(template)(template.points * size, template.tets)
    q0 = quat_axis_angle([1.0, 2.0, 3.0], 0.7)
    centers = np.array([[0.0, 0.0, 0.03], [0.05, 0.01, 0.03]]) * size
    points, tets, grain = instance_grains(template, centers, [1.0, 1.0], [q0, [0, 0, 0, 1.0]])
    b = ModelBuilder(Material())
    b.mass_scaling = scaling
    b.add_grains(points, tets, grain)
    model = b.finalize(device)
    state = model.state()
    n = model.block_count
    rng = np.random.default_rng(3)
    # move and turn every block a little (not rigidly): the oracle reads the same state
    state.block_displacement.assign((rng.normal(size=(n, 3)) * 1e-4 * size).astype(np.float32))
    quats = np.array([quat_axis_angle(a, t) for a, t in zip(rng.normal(size=(n, 3)), rng.uniform(0, 3, n))])
    state.block_orientation.assign(quats.astype(np.float32))
    state.set_velocities(model, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 50.0)
    # fragments: grain 0 cut by the plane x = 0 into two, grain 1 whole; label = smallest block index
    grain_of = model.host["block_grain"]
    x = model.block_rest_position.numpy()
    part = np.where(grain_of == 0, (x[:, 0] > 0.0).astype(int), 2)
    part[np.flatnonzero(grain_of == 1)[5]] = 3  # one block of grain 1 on its own
    label = np.empty(n, dtype=np.int32)
    for p in range(4):
        label[part == p] = np.flatnonzero(part == p).min()
    index = FragmentIndex(model, wp.array(label, dtype=wp.int32, device=device))
    assert index.number(model) == 4
    fm = FragmentMotion(model, make_load_sums(model))
    expect = oracle(model, state, label)
    assert len(expect) == 4
    for _ in range(2):
        fm.update(model, state, index)
        got = [a.numpy() for a in (fm.mass, fm.center, fm.velocity, fm.angular_velocity, fm.inv_inertia)]
        # fragments are numbered in the order of their roots
        for f, (M, c, V, w, inv) in zip(range(4), (expect[r] for r in sorted(expect))):
            # float32 sums over ~100 blocks: 1e-5 relative; the centre to 1e-6 of the grain size
            np.testing.assert_allclose(got[0][f], M, rtol=1e-5)
            np.testing.assert_allclose(got[1][f], c, atol=2e-8 * size)
            np.testing.assert_allclose(got[2][f], V, atol=1e-5)
            np.testing.assert_allclose(got[3][f], w, rtol=1e-3, atol=1e-3 * np.linalg.norm(w))
            np.testing.assert_allclose(got[4][f], inv, rtol=1e-3, atol=1e-3 * np.abs(inv).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("device", DEVICES)
def test_fragments_are_numbered_in_root_order_and_the_capacity_grows(device, seed):
    """Check that the fragment numbers of random labellings (two grains, a random share of their beams
    broken) are the ranks of the roots, that each fragment's root is its smallest block, that the
    capacity grows (and the version with it) exactly when the fragments no longer fit, and that the
    fragment motion follows the new capacity."""
    from granwarp.fragments import fragment_labels
    from granwarp.kernels.broad_phase import launch_fragment_labels

    template = mesh_sphere(0.02, 0.008)
    points, tets, grain = instance_grains(template, np.array([[0.0, 0.0, 0.03], [0.05, 0.0, 0.03]]), [1.0, 1.0], [[0, 0, 0, 1.0]] * 2)
    b = ModelBuilder(Material())
    b.add_grains(points, tets, grain)
    model = b.finalize(device)
    state = model.state()
    rng = np.random.default_rng(seed)
    label = wp.zeros(model.block_count, dtype=wp.int32, device=device)
    changed = wp.zeros(1, dtype=wp.int32, device=device)
    index = FragmentIndex(model, label)
    fm = FragmentMotion(model, make_load_sums(model))
    assert index.capacity == fm.capacity == model.grain_count == 2
    for share in (0.0, 0.3, 0.9, 1.0):
        intact = (rng.random(model.beam_count) >= share).astype(np.int32)
        launch_fragment_labels(model, wp.array(intact, dtype=wp.int32, device=device), label, changed)
        capacity, version = index.capacity, index.version
        count = index.number(model)
        # the host oracle numbers the components by their smallest block too
        number = fragment_labels(model.block_count, model.host["beam_blocks"], intact)
        roots = np.full(number.max() + 1, model.block_count)
        np.minimum.at(roots, number, np.arange(model.block_count))
        assert count == len(roots)
        np.testing.assert_array_equal(label.numpy(), roots[number])
        np.testing.assert_array_equal(index.block_fragment.numpy(), number)
        np.testing.assert_array_equal(index.fragment_root.numpy()[:count], roots)
        assert (index.version == version + 1) == (count > capacity)
        assert index.capacity >= count and (index.capacity == capacity or count > capacity)
        fm.update(model, state, index)
        assert fm.capacity == index.capacity and len(fm.mass) == index.capacity
        # every fragment has its blocks' mass; the slots past the count stay empty
        mass = np.bincount(index.block_fragment.numpy(), weights=model.host["block_mass"] * model.mass_scaling, minlength=index.capacity)
        np.testing.assert_allclose(fm.mass.numpy(), mass, rtol=1e-5)
    assert index.count == model.block_count
