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
    walls, rebounds and leaves the side walls."""
    template = mesh_sphere(0.01, 0.005)
    points, tets, grain = instance_grains(template, [[0.0054, 0.0054, 0.0052]], [1.0], [[0.0, 0.0, 0.0, 1.0]])
    b = ModelBuilder(Material(unbreakable=True), gravity=(0.0, 0.0, -9.81))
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


@pytest.mark.parametrize("device", DEVICES)
def test_in_place_steps_match_two_state_steps(device):
    """Check that stepping one state in place (far pairs skipped) gives the same motion, wall loads
    and energies as stepping back and forth between two states (every slot written), through
    contacts that close and open on three walls, and that the mask marks exactly the touching pairs."""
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
    # On the CPU both paths add the same float32 terms in the same order. On CUDA the beam and wall
    # forces are summed by atomics in a varying order, and the two paths part by round-off that 6000
    # steps of contact grow: the H100 gave 4e-9 m on displacements of 4e-3 m (about 10 ulp of the
    # largest). There the floor is 1e-5 of the field's largest entry (about 100 ulp).
    for name in ("block_displacement", "block_velocity", "block_angular_velocity", "wall_tangential", "wall_normal_spring"):
        want = getattr(other, name).numpy()
        atol = 1e-9 if device == "cpu" else 1e-5 * float(np.abs(want).max())
        np.testing.assert_allclose(getattr(one, name).numpy(), want, rtol=1e-5, atol=atol, err_msg=name)
    np.testing.assert_array_equal(one.block_wall_mask.numpy(), other.block_wall_mask.numpy())
    for name in ("block_energy_contact_loss", "block_energy_dashpot", "wall_contact_work"):
        np.testing.assert_allclose(getattr(one, name).numpy().sum(), getattr(other, name).numpy().sum(), rtol=1e-5, atol=1e-12, err_msg=name)
    bits = check_mask(model, one)
    # the sphere struck the floor and both side walls and left the side walls; the far wall never
    assert touched[:3].all() and not touched[3]
    assert not bits[:, 1:].any()
    # it really moved away from the corner after the rebound
    x = model.block_rest_position.numpy() + one.block_displacement.numpy()
    assert x[:, 0].min() > 1e-4 and x[:, 1].min() > 1e-4
    assert one.block_energy_contact_loss.numpy().sum() != 0.0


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
