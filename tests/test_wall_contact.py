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
ENERGIES = ("block_energy_contact_loss", "block_energy_dashpot", "wall_contact_work", "block_energy_damping",
            "beam_energy_damping", "energy_friction", "wall_work")
EPS32 = float(np.finfo(np.float32).eps)  # 2^-23: one ulp of 1.0


@pytest.mark.parametrize("device", DEVICES)
def test_in_place_steps_match_two_state_steps(device):
    """Check that 6000 steps of one state in place (far pairs skipped) give bit for bit the motion,
    wall loads and energies of 6000 steps back and forth between two states (every slot written),
    through contacts that close and open on three walls, and that the mask marks exactly the touching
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


@pytest.mark.parametrize("device", DEVICES)
def test_in_place_step_matches_two_state_step(device):
    """Along the 6000 steps of the corner throw, every 20 steps take one step from the same state both
    in place and into a second state: check that the two results are the same to the bit (kinematics
    and the contacts' histories) and that the contact masks are equal."""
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
            np.testing.assert_array_equal(one.block_wall_mask.numpy(), out.block_wall_mask.numpy())
            touched |= check_mask(model, one).any(axis=0)
        else:
            solver.step(one, one, control, None, dt)
    assert touched[:3].all() and not touched[3], "the compared steps include contacts on three walls"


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
