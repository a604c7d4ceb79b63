"""The step's fixed-point sums: order-free, per-world power-of-two units, out-of-range terms made loud."""

import math

import numpy as np
import pytest
import warp as wp
from helpers import DEVICES, bipyramid

from granwarp.builder import Material, ModelBuilder
from granwarp.kernels.loads import (
    BOUND_COUNTS,
    LoadSums,
    add_block_load,
    add_world_energy,
    fixed_units,
    launch_read_loads,
    launch_reset_loads,
    make_load_sums,
)


def _model(device, scales=(1.0,)):
    """One bipyramid per world, world ``k`` scaled by ``scales[k]`` (a floor in each)."""
    points, tets = bipyramid()
    b = ModelBuilder(Material(unbreakable=True), gravity=(0.0, 0.0, 0.0))
    for k, s in enumerate(scales):
        if k:
            b.begin_world()
        b.add_grains(points * s + np.array([0.0, 0.0, 0.01]), tets, np.zeros(2, int))
        b.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="floor")
    return b.finalize(device)


@wp.kernel
def _add_terms_kernel(sums: LoadSums, order: wp.array(dtype=wp.int32), terms: wp.array(dtype=wp.vec3)):
    t = wp.tid()
    k = order[t]
    add_block_load(sums, 0, 1, terms[k], -terms[k])


@wp.kernel
def _add_energies_kernel(sums: LoadSums, terms: wp.array(dtype=wp.float64)):
    t = wp.tid()
    add_world_energy(sums, 0, terms[t], -terms[t])


@pytest.mark.parametrize("device", DEVICES)
def test_small_and_large_energy_terms_keep_their_digits(device):
    """Check that a step's energy terms from 1e-16 J (a dashpot's work at first touch) to 1e-1 J (a
    breaking beam), 4096 of them, sum to the float64 sum within 1e-9 of it plus half a fine unit per
    term, whatever their size: the small ones are not rounded away by the large ones' unit."""
    model = _model(device)
    state = model.state()
    rng = np.random.default_rng(5)
    terms = 10.0 ** rng.uniform(-16, -1, 4096) * rng.choice([-1.0, 1.0], 4096)
    for chosen in (terms, terms[np.abs(terms) < 1e-9]):
        sums = make_load_sums(model)
        launch_reset_loads(model, state, sums)
        wp.launch(_add_energies_kernel, dim=len(chosen), inputs=[sums, wp.array(chosen, dtype=wp.float64, device=device)], device=device)
        before = state.energy_friction.numpy()[0]
        launch_read_loads(model, state, state, sums)
        got = state.energy_friction.numpy()[0] - before
        exact = math.fsum(chosen)
        unit = sums.units.numpy()[0]["energy"]
        assert abs(got - exact) <= 1e-9 * float(np.abs(chosen).sum()) + 0.5 * unit * len(chosen)
        assert abs(got - exact) <= 1e-6 * abs(exact)  # the small terms alone too: not lost to the unit


@pytest.mark.parametrize("device", DEVICES)
def test_a_sum_is_the_same_in_any_order(device):
    """Check that 4096 force terms spanning eight decades, added to one block in three different
    orders, give the same int64 sum bit for bit, and that it is the float64 sum to within half a
    unit per term."""
    model = _model(device)
    rng = np.random.default_rng(3)
    terms = (rng.standard_normal((4096, 3)) * 10.0 ** rng.uniform(-4, 4, (4096, 1))).astype(np.float32)
    terms_wp = wp.array(terms, dtype=wp.vec3, device=device)
    sums = make_load_sums(model)
    got = []
    for seed in range(3):
        order = np.random.default_rng(seed).permutation(len(terms)).astype(np.int32)
        launch_reset_loads(model, model.state(), sums)
        wp.launch(_add_terms_kernel, dim=len(terms), inputs=[sums, wp.array(order, dtype=wp.int32, device=device), terms_wp], device=device)
        got.append(sums.block_force.numpy()[1].copy())
    assert all(np.array_equal(got[0], g) for g in got[1:])
    unit = sums.units.numpy()[0]["force"]
    exact = terms.astype(np.float64).sum(axis=0)
    assert np.all(np.abs(got[0] * unit - exact) <= 0.5 * unit * len(terms))


def test_units_are_powers_of_two_of_each_world_alone():
    """Check that each world's units are powers of two at most its bound over 2^55 counts (a force
    bound from the world's own blocks), that a world twice the size gets a coarser force unit, and
    that a world's units and contact stiffness are those of its scene built alone."""
    model = _model("cpu", scales=(1.0, 2.0))
    units = fixed_units(model)
    for u in units:
        for name in ("force", "torque", "energy", "wall_force", "mass", "moment", "momentum", "angular_momentum", "inertia"):
            value = getattr(u, name)
            assert value > 0.0 and math.log2(value) == int(math.log2(value)), name
            assert getattr(u, name + "_scale") * value == 1.0
    assert units[1].force > units[0].force
    for k, s in enumerate((1.0, 2.0)):
        single = _model("cpu", scales=(s,))
        alone = fixed_units(single)[0]
        assert all(getattr(alone, n) == getattr(units[k], n) for n in ("force", "torque", "energy", "mass", "momentum", "inertia"))
        assert model.world_contact_normal_stiffness.numpy()[k] == single.world_contact_normal_stiffness.numpy()[0]
        assert model.wall_stiffness.numpy()[k] == single.wall_stiffness.numpy()[0]
    # the force unit is the power of two just below F_max / 2^55, F_max = max(kn d^3, E_beam d^2) of the world
    h = model.host
    starts = h["world_block_start"]
    for k in range(2):
        verts = np.asarray(h["block_rest_vertices"], dtype=np.float64).reshape(-1, 4, 3)[starts[k] : starts[k + 1]]
        d = 2.0 * np.linalg.norm(verts, axis=2).max()
        kn = max(float(model.world_contact_normal_stiffness.numpy()[k]), float(model.wall_stiffness.numpy()[k]))
        f_max = kn * d**3
        e0, e1 = h["world_beam_start"][k], h["world_beam_start"][k + 1]
        e_beam = model.beam_axial_stiffness.numpy()[e0:e1].astype(np.float64) * h["beam_rest_length"][e0:e1] / h["beam_area"][e0:e1]
        f_max = max(f_max, float(e_beam.max()) * d**2)
        assert units[k].force <= f_max / BOUND_COUNTS < 2.0 * units[k].force


@pytest.mark.parametrize("device", DEVICES)
def test_an_out_of_range_term_makes_its_worlds_loads_nan(device):
    """Check that a term past the sums' range (or not finite) is not wrapped into a wrong integer
    sum: it sets its world's overflow flag, and the readout writes NaN loads (blocks and walls) in
    that world, as a float sum would carry a blow-up on, while the other world reads its own loads."""
    model = _model(device, scales=(1.0, 1.0))
    state = model.state()
    for bad in (1.0e30, float("nan")):
        sums = make_load_sums(model)
        launch_reset_loads(model, state, sums)
        terms = wp.array(np.array([[bad, 0.0, 0.0]], np.float32), dtype=wp.vec3, device=device)
        wp.launch(_add_terms_kernel, dim=1, inputs=[sums, wp.array([0], dtype=wp.int32, device=device), terms], device=device)
        assert list(sums.overflow.numpy()) == [1, 0]
        launch_read_loads(model, state, state, sums)
        force, wall = state.block_force.numpy(), state.wall_force.numpy()
        assert np.isnan(force[:2]).all() and np.isnan(state.block_torque.numpy()[:2]).all() and np.isnan(wall[0]).all()
        assert np.isfinite(force[2:]).all() and np.isfinite(wall[1]).all()
