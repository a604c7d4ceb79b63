"""Block-wall pairs: the contact mask that lets the wall stage skip far pairs (kernels/wall_contact.py)."""

import numpy as np
import pytest
from helpers import DEVICES

from granwarp.builder import MAX_WALLS, Material, ModelBuilder, initial_block_velocities
from granwarp.errors import ConfigError
from granwarp.mesh import instance_grains, mesh_sphere
from granwarp.solver import Solver


def corner_model(device):
    """A 1 cm sphere next to the corner of the floor and two side walls, thrown into the corner at
    (-0.3, -0.3, -0.05) m/s (mass scaling 1e4, so that 6000 steps last 33 ms): it strikes the three
    walls, rebounds and leaves the side walls. Common-plane contact: its step (8 times the overlap
    law's at the default stiffness) lets the 6000 steps reach the walls."""
    template = mesh_sphere(0.01, 0.005)
    points, tets, grain = instance_grains(template, [[0.0054, 0.0054, 0.0052]], [1.0], [[0.0, 0.0, 0.0, 1.0]])
    b = ModelBuilder(Material(unbreakable=True, contact_law="common_plane"), gravity=(0.0, 0.0, -9.81))
    b.mass_scaling = 1.0e4
    b.add_grains(points, tets, grain, velocity=[[-0.3, -0.3, -0.05]])
    b.add_wall(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), friction=0.3, name="floor")
    b.add_wall(point=(0.0, 0.0, 0.0), normal=(1.0, 0.0, 0.0), friction=0.3, name="x0")
    b.add_wall(point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), friction=0.3, name="y0")
    b.add_wall(point=(0.0, 0.0, 0.5), normal=(0.0, 0.0, -1.0), friction=0.3, name="far")
    model = b.finalize(device)
    return model


def start(model):
    state = model.state()
    v, w = initial_block_velocities(model)
    state.set_velocities(model, v, w)
    return state


def check_mask(model, state):
    """Bit k of a block's mask is set exactly when its pair with wall k holds an overlap, and the
    slots of every pair whose bit is clear are zero. Returns the mask."""
    W = model.wall_count
    mask = state.block_wall_mask.numpy()
    bits = (mask[:, None] >> np.arange(W)[None, :]) & 1
    spring = state.wall_normal_spring.numpy().reshape(-1, W, 2)
    tangential = state.wall_tangential.numpy().reshape(-1, W, 3)
    work = state.wall_contact_work.numpy().reshape(-1, W)
    np.testing.assert_array_equal(bits == 1, spring[:, :, 1] > 0.0)
    clear = bits == 0
    assert not np.any(spring[clear]) and not np.any(tangential[clear]) and not np.any(work[clear])
    return bits


FIELDS = ("block_displacement", "block_orientation", "block_velocity", "block_angular_velocity",
          "block_angular_momentum", "wall_position", "wall_tangential", "wall_normal_spring")
#: the contact histories of FIELDS (see test_in_place_step_matches_two_state_step_to_round_off)
HISTORIES = ("wall_tangential", "wall_normal_spring")
ENERGIES = ("block_energy_contact_loss", "block_energy_dashpot", "wall_contact_work", "block_energy_damping",
            "beam_energy_damping", "energy_friction", "wall_work")
EPS32 = float(np.finfo(np.float32).eps)  # 2^-23: one ulp of 1.0


@pytest.mark.parametrize("device", ["cpu"])
def test_in_place_steps_match_two_state_steps(device):
    """Check that 6000 steps of one state in place (far pairs skipped) give bit for bit the motion,
    wall loads and energies of 6000 steps back and forth between two states (every slot written),
    through contacts that close and open on three walls, and that the mask marks exactly the touching
    pairs. (CPU only: there both paths add the same float32 terms in the same order. On CUDA the loads
    are summed by atomics in a varying order, so two runs of either path part by round-off that
    thousands of contact steps grow; the next test compares single steps there.)"""
    model = corner_model(device)
    dt = 0.5 * model.dt_critical
    solver = Solver(model)
    control = model.control()
    a = start(model)
    one = start(model)
    two = [a, model.state()]
    touched = np.zeros(model.wall_count, dtype=bool)
    steps = 6000
    for n in range(steps):
        solver.step(one, one, control, None, dt)
        solver.step(two[n % 2], two[(n + 1) % 2], control, None, dt)
        if n % 50 == 0:
            touched |= check_mask(model, one).any(axis=0)
    other = two[steps % 2]
    for name in FIELDS + ENERGIES + ("block_wall_mask", "wall_force", "beam_intact"):
        np.testing.assert_array_equal(getattr(one, name).numpy(), getattr(other, name).numpy(), err_msg=name)
    bits = check_mask(model, one)
    # the sphere struck the floor and both side walls and left the side walls; the far wall never
    assert touched[:3].all() and not touched[3]
    assert not bits[:, 1:].any()
    # it really moved away from the corner after the rebound
    x = model.block_rest_position.numpy() + one.block_displacement.numpy()
    assert x[:, 0].min() > 1e-4 and x[:, 1].min() > 1e-4
    assert one.block_energy_contact_loss.numpy().sum() != 0.0


def ulp_distance(a, b, scale):
    """Largest ``|a - b|`` over ``ulp(max(|a|, |b|, scale))`` (float32 ulps, float64 arithmetic): the
    difference in ulps of each entry, or of ``scale`` (m, m/s, ...: the field's largest entry) for
    entries far below it, where the ulp of the entry itself says nothing of the sum it came from."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    size = np.maximum(np.maximum(np.abs(a), np.abs(b)), max(scale, float(np.finfo(np.float32).tiny)))
    ulp = np.exp2(np.floor(np.log2(size)) - 23.0)  # float32 spacing at size (np.spacing flushes to 0 here)
    d = np.abs(a - b) / ulp
    return float(np.max(d)) if np.all(np.isfinite(d)) else float("inf")


@pytest.mark.parametrize("device", DEVICES)
def test_in_place_step_matches_two_state_step_to_round_off(device):
    """Along the 6000 steps of the corner throw, every 20 steps take one step from the same state both
    in place and into a second state: check that the two results agree within 8 float32 ulps of each
    kinematic field's largest entry and 64 of the contacts' histories (exactly on the CPU, where the
    order of every sum is fixed), and that the contact masks are equal.

    On CUDA the loads on a block (up to 4 beams and the vertex contacts of 3 walls) and the fragment
    sums are added by atomics in a varying order. One step from equal inputs then differs by the
    rounding of the result (1 ulp) plus that of the reordered sums, a few ulps of the step's increment,
    which is far below the field itself; 8 ulps bounds both with room (3 measured on an H200). A
    contact's tangential spring at the Coulomb cap and its normal spring's books are recomputed each
    step from the normal force ``kn A d - c v_d``, whose dashpot velocity is a fragment's atomic sum and
    which cancels against the spring: the reordering shows there amplified (34 ulps measured), so 64.
    Over thousands of contact steps such differences grow chaotically, so the long comparison above is
    a CPU test."""
    model = corner_model(device)
    dt = 0.5 * model.dt_critical
    solver = Solver(model)
    control = model.control()
    one, copy, out = start(model), model.state(), model.state()
    worst = dict.fromkeys(FIELDS, 0.0)
    touched = np.zeros(model.wall_count, dtype=bool)
    for n in range(6000):
        if n % 20 == 0:
            copy.assign(one)
            solver.step(copy, out, control, None, dt)
            solver.step(one, one, control, None, dt)
            for name in FIELDS:
                a, b = getattr(one, name).numpy(), getattr(out, name).numpy()
                if device == "cpu":
                    np.testing.assert_array_equal(a, b, err_msg=name)
                worst[name] = max(worst[name], ulp_distance(a, b, float(np.abs(b).max())))
            np.testing.assert_array_equal(one.block_wall_mask.numpy(), out.block_wall_mask.numpy())
            touched |= check_mask(model, one).any(axis=0)
        else:
            solver.step(one, one, control, None, dt)
    assert touched[:3].all() and not touched[3], "the compared steps include contacts on three walls"
    assert max(worst[name] for name in FIELDS if name not in HISTORIES) <= 8.0, worst
    assert max(worst[name] for name in HISTORIES) <= 64.0, worst


def test_more_walls_than_the_mask_holds_is_refused():
    """Check that a model with more walls than the contact mask has bits is refused with a ConfigError."""
    template = mesh_sphere(0.01, 0.005)
    points, tets, grain = instance_grains(template, [[0.0, 0.0, 0.02]], [1.0], [[0.0, 0.0, 0.0, 1.0]])
    b = ModelBuilder(Material())
    b.add_grains(points, tets, grain)
    for k in range(MAX_WALLS + 1):
        b.add_wall(point=(0.0, 0.0, -0.01 * k), normal=(0.0, 0.0, 1.0), name=f"w{k}")
    with pytest.raises(ConfigError, match="at most 31"):
        b.finalize("cpu")
