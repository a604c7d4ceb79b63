"""Shared test helpers: the devices to run on and small models (imported by the test files)."""

from pathlib import Path

import numpy as np
import warp as wp

from granwarp.kernels.beam import launch_beam_forces
from granwarp.kernels.loads import launch_read_loads, launch_reset_loads, make_load_sums

wp.config.quiet = True
if hasattr(wp, "LOG_ERROR"):
    wp.config.log_level = wp.LOG_ERROR

DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])

def assert_states_match(a, b, names, device):
    """Assert that the arrays ``names`` of States ``a`` and ``b`` are equal bit for bit, on every
    device (the step's sums are fixed point: the order of the GPU's threads does not change them)."""
    for name in names:
        np.testing.assert_array_equal(getattr(a, name).numpy(), getattr(b, name).numpy(), err_msg=f"{name} on {device}")


def beam_loads(model, state, dt=0.0):
    """Run the beam stage alone on ``state`` (in place): its loads into ``state.block_force/torque``,
    its broken beams and their energy into ``state``, as a step's stages and readout would."""
    sums = make_load_sums(model)
    launch_reset_loads(model, state, sums)
    launch_beam_forces(model, state, state, sums, dt)
    launch_read_loads(model, state, state, sums)

#: overrides of :data:`CRUSH` for a fast breaking crush: weak brittle bonds and a fast plate, so that
#: beams break within a few hundred steps and each seed's grains reach the 700 N stop load at their
#: own step (seeds 4, 5, 6: about 800, 1300 and 1600)
FAST_CRUSH = [
    "simulation.duration=0.006",
    "simulation.dt=2.0e-7",
    "simulation.output_interval=1.0e-4",
    "material.unbreakable=false",
    "material.tensile_strength=3.0e4",
    "material.shear_strength=9.0e4",
    "material.fracture_energy=0",
    "plate.velocity=0.5",
    "plate.stop_force=700.0",
]

#: the reduced crush (validation/reduced_crush.toml): two coarse 4 cm grains side by side in a box, a
#: plate at 0.05 m/s stopping at 1 kN, unbreakable beams (tests of the rig override what they need)
CRUSH = (Path(__file__).resolve().parents[1] / "validation" / "reduced_crush.toml").read_text()


def bipyramid(side=0.004, height=0.004):
    """Two tets glued on an equilateral face in the plane z = 0 (apexes at -h and +h): points, tets."""
    tri = np.array(
        [[side, 0.0, 0.0], [-side / 2, side * np.sqrt(3) / 2, 0.0], [-side / 2, -side * np.sqrt(3) / 2, 0.0]]
    )
    points = np.vstack([tri, [[0.0, 0.0, -height], [0.0, 0.0, height]]])
    tets = np.array([[0, 1, 2, 3], [0, 2, 1, 4]])
    return points, tets


def quat_axis_angle(axis, angle):
    """(x, y, z, w) quaternion of a rotation by ``angle`` (rad) about ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def momenta(model, state):
    """Total linear momentum and angular momentum about the origin (float64, from the device state):
    orbital ``sum m x x v`` plus spin ``R I R^T w`` recomputed from orientation and angular velocity
    (not the integrator's own ``block_angular_momentum``)."""
    from granwarp.mesh import quat_to_matrix

    m = model.host["block_mass"] * model.mass_scaling
    x = model.block_rest_position.numpy().astype(float) + state.block_displacement.numpy().astype(float)
    v = state.block_velocity.numpy().astype(float)
    p = (m[:, None] * v).sum(0)
    R = quat_to_matrix(state.block_orientation.numpy().astype(float))
    w = state.block_angular_velocity.numpy().astype(float)
    spin = np.einsum("nij,njk,nlk,nl->ni", R, model.host["block_inertia"] * model.mass_scaling, R, w)
    L = (m[:, None] * np.cross(x, v)).sum(0) + spin.sum(0)
    return p, L

#: one coarse grain (50 blocks) landing on a floor at 1 m/s: 16 steps, frames at the start and the end
TINY_RUN = """
[simulation]
duration = 4.0e-7
dt = 2.5e-8
[grains]
diameter = 0.02
mesh_size = 0.008
centers = [[0.0, 0.0, 0.0101]]
velocity = [0.0, 0.0, -1.0]
[[walls]]
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
[output]
frames = 1
"""
