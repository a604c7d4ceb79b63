"""Block-wall pairs: the pair slots per block that let the wall stage skip far pairs (kernels/wall_contact.py)."""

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


def wall_slots(model, state):
    """(N, K) wall index held by each pair slot of each block (-1: free)."""
    K = model.wall_slot_count
    slots = state.block_wall_slots.numpy().astype(np.int64)
    return ((slots[:, None] >> (8 * np.arange(K))[None, :]) & 255) - 1


def check_slots(model, state):
    """A block's slots hold distinct walls, a slot holds a wall exactly while that pair holds an
    overlap, and every free slot is zero. Returns (N, W) bool: the pairs in contact."""
    K = model.wall_slot_count
    held = wall_slots(model, state)
    spring = state.wall_normal_spring.numpy().reshape(-1, K, 2)
    tangential = state.wall_tangential.numpy().reshape(-1, K, 3)
    work = state.wall_contact_work.numpy().reshape(-1, K)
    used = held >= 0
    np.testing.assert_array_equal(used, spring[:, :, 1] > 0.0)
    assert not np.any(spring[~used]) and not np.any(tangential[~used]) and not np.any(work[~used])
    bits = np.zeros((len(held), model.wall_count), dtype=bool)
    rows, cols = np.nonzero(used)
    bits[rows, held[rows, cols]] = True
    assert bits.sum() == used.sum(), "a wall in two slots of one block"
    return bits


FIELDS = ("block_displacement", "block_orientation", "block_velocity", "block_angular_velocity",
          "block_angular_momentum", "wall_position", "wall_tangential", "wall_normal_spring")
ENERGIES = ("block_energy_contact_loss", "block_energy_dashpot", "wall_contact_work", "block_energy_damping",
            "beam_energy_damping", "energy_friction", "wall_work")
EPS32 = float(np.finfo(np.float32).eps)  # 2^-23: one ulp of 1.0


@pytest.mark.parametrize("device", DEVICES)
def test_in_place_steps_match_two_state_steps(device):
    """Check that 6000 steps of one state in place (far pairs skipped) give bit for bit the motion,
    wall loads and energies of 6000 steps back and forth between two states (every slot written),
    through contacts that close and open on three walls, and that the slots hold exactly the touching
    pairs (on CUDA too: the step's sums are fixed point, whatever order the threads add in)."""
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
            touched |= check_slots(model, one).any(axis=0)
    other = two[steps % 2]
    for name in FIELDS + ENERGIES + ("block_wall_slots", "wall_force", "beam_intact", "wall_slot_overflow"):
        np.testing.assert_array_equal(getattr(one, name).numpy(), getattr(other, name).numpy(), err_msg=name)
    bits = check_slots(model, one)
    # the sphere struck the floor and both side walls and left the side walls; the far wall never
    assert touched[:3].all() and not touched[3]
    assert not bits[:, 1:].any()
    # it really moved away from the corner after the rebound
    x = model.block_rest_position.numpy() + one.block_displacement.numpy()
    assert x[:, 0].min() > 1e-4 and x[:, 1].min() > 1e-4
    assert one.block_energy_contact_loss.numpy().sum() != 0.0


@pytest.mark.parametrize("device", DEVICES)
def test_in_place_step_matches_two_state_step(device):
    """Along the 6000 steps of the corner throw, every 20 steps take one step from the same state both
    in place and into a second state: check that the two results are the same to the bit (kinematics
    and the contacts' histories) and that the pair slots are equal."""
    model = corner_model(device)
    dt = 0.5 * model.dt_critical
    solver = Solver(model)
    control = model.control()
    one, copy, out = start(model), model.state(), model.state()
    touched = np.zeros(model.wall_count, dtype=bool)
    for n in range(6000):
        if n % 20 == 0:
            copy.assign(one)
            solver.step(copy, out, control, None, dt)
            solver.step(one, one, control, None, dt)
            for name in FIELDS:
                np.testing.assert_array_equal(getattr(one, name).numpy(), getattr(out, name).numpy(), err_msg=name)
            np.testing.assert_array_equal(one.block_wall_slots.numpy(), out.block_wall_slots.numpy())
            touched |= check_slots(model, one).any(axis=0)
        else:
            solver.step(one, one, control, None, dt)
    assert touched[:3].all() and not touched[3], "the compared steps include contacts on three walls"


def test_more_walls_than_a_pair_slot_holds_is_refused():
    """Check that a model with more walls in a world than a pair slot's 8 bits number is refused with a ConfigError."""
    template = mesh_sphere(0.01, 0.005)
    points, tets, grain = instance_grains(template, [[0.0, 0.0, 0.02]], [1.0], [[0.0, 0.0, 0.0, 1.0]])
    b = ModelBuilder(Material())
    b.add_grains(points, tets, grain)
    for k in range(MAX_WALLS + 1):
        b.add_wall(point=(0.0, 0.0, -0.01 * k), normal=(0.0, 0.0, 1.0), name=f"w{k}")
    with pytest.raises(ConfigError, match=f"at most {MAX_WALLS}"):
        b.finalize("cpu")


@pytest.mark.parametrize("law", ["common_plane", "overlap_volume"])
@pytest.mark.parametrize("device", DEVICES)
def test_a_contact_beyond_the_pair_slots_acts_and_is_counted(device, law):
    """Check that a tet cut by four walls at once (one more than its pair slots), moving out towards
    the fourth, takes from the four the force of the four one-wall tets together, that the fourth contact is counted as an overflow
    each step and loses its spring's work at once (contact loss equal to the work the one-wall tet's
    spring holds), while the first three keep theirs."""
    vertices = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]) * 2.0e-3
    vertices = vertices + np.array([0.0, 0.0, 0.01])
    center = vertices.mean(axis=0)
    walls = [(center + 0.9 * (v - center), -(v - center) / np.linalg.norm(v - center)) for v in vertices]

    def run(keep):
        b = ModelBuilder(Material(unbreakable=True, contact_law=law))
        b.add_grains(vertices, np.array([[0, 1, 2, 3]]), np.array([0]))
        for k in keep:
            b.add_wall(point=tuple(walls[k][0]), normal=tuple(walls[k][1]), friction=0.3, name=f"w{k}")
        model = b.finalize(device)
        state = model.state()
        # moving out towards the fourth wall, so that the springs do work in the step
        state.set_velocities(model, 0.05 * walls[3][1][None, :] * -1.0, np.zeros((1, 3)))
        solver = Solver(model)
        solver.step(state, state, model.control(), None, 0.5 * model.dt_critical)
        return model, state

    model, state = run(range(4))
    assert model.wall_slot_count == 3
    assert state.wall_slot_overflow.numpy()[0] == 1
    held = wall_slots(model, state)[0]
    assert sorted(held) == [0, 1, 2]
    singles = [run([k])[1] for k in range(4)]
    force = sum(s.block_force.numpy()[0].astype(np.float64) for s in singles)
    np.testing.assert_allclose(state.block_force.numpy()[0], force, rtol=1e-5, atol=1e-6 * np.abs(force).max())
    works = [float(s.wall_contact_work.numpy().sum()) for s in singles]
    assert works[3] > 0.0 and min(abs(w) for w in works) > 0.0
    np.testing.assert_allclose(state.wall_contact_work.numpy().sum(), sum(works[:3]), rtol=1e-6)
    loss = float(state.block_energy_contact_loss.numpy().sum())
    if law == "common_plane":
        np.testing.assert_allclose(loss, works[3], rtol=1e-6)
    else:
        # under the overlap-volume law the potential goes back into the motion: only the tangential
        # spring's work is lost, none in a first step without sliding history
        assert abs(loss) <= 1e-6 * works[3]
