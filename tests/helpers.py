"""Shared test helpers: the devices to run on and small models (imported by the test files)."""

from pathlib import Path

import numpy as np
import warp as wp

wp.config.quiet = True
if hasattr(wp, "LOG_ERROR"):
    wp.config.log_level = wp.LOG_ERROR

DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])

#: on CUDA float32 atomics add the loads of a block in a varying order, so two runs of one model
#: differ by round-off that the steps then carry on: after the 300 steps of a 20 m/s impact that
#: breaks beams, 2.6e-13 m on displacements of 3e-4 m (9e-10 of the field) on an H200. Runs compared
#: on CUDA agree to this fraction of each float field's largest entry; on the CPU, bit for bit
CUDA_ROUND_OFF = 1.0e-6


def assert_states_match(a, b, names, device):
    """Assert that the arrays ``names`` of States ``a`` and ``b`` are equal: bit for bit on the CPU
    (and for integer fields), within :data:`CUDA_ROUND_OFF` of each float field's largest entry on CUDA."""
    for name in names:
        x, y = getattr(a, name).numpy(), getattr(b, name).numpy()
        if device == "cpu" or x.dtype.kind != "f":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            x, y = x.astype(np.float64), y.astype(np.float64)
            scale = float(np.abs(y).max())
            assert np.abs(x - y).max() <= CUDA_ROUND_OFF * scale, f"{name}: {np.abs(x - y).max():.3g} of {scale:.3g}"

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
