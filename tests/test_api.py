"""The low-level Python API: builder velocities in model.state(), Solver.step with contacts, a quiet Warp."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import warp as wp
from helpers import DEVICES, bipyramid

import granwarp as gw

#: what Warp's native library prints on a machine without a CUDA driver (not a Warp log message)
NO_DRIVER = "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver"


def two_tets(device, gap=2.0e-5, speed=0.5, friction=0.0):
    """Two 5 mm tets, each its own grain, face to face across ``gap`` m in x and approaching at
    ``speed`` m/s each (no gravity). Returns the model."""
    s = 0.005
    left = np.array([[0.0, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, s], [-s, s / 3, s / 3]])
    left[:, 0] -= gap / 2
    right = left * [-1.0, 1.0, 1.0]
    b = gw.ModelBuilder(gw.Material(friction=friction, restitution=0.5), gravity=(0.0, 0.0, 0.0))
    b.add_grains(np.vstack([left, right]), [[0, 1, 2, 3], [4, 5, 6, 7]], [0, 1], velocity=[[speed, 0.0, 0.0], [-speed, 0.0, 0.0]])
    return b.finalize(device)


@pytest.mark.parametrize("device", DEVICES)
def test_state_starts_with_the_builders_grain_velocities(device):
    """Check that model.state() holds the velocity and angular velocity given to add_grains: every
    block moves with its grain's rigid motion about the grain's volume centroid, with the matching
    angular momentum; a grain given none is at rest."""
    points, tets = bipyramid()
    v_grain, w_grain = np.array([0.3, -0.2, 0.1]), np.array([40.0, 0.0, 10.0])
    b = gw.ModelBuilder(gw.Material(), gravity=(0.0, 0.0, 0.0))
    b.mass_scaling = 10.0
    b.add_grains(points, tets, [0, 0], velocity=[v_grain], angular_velocity=[w_grain])
    b.add_grains(points + [0.02, 0.0, 0.0], tets, [0, 0])
    model = b.finalize(device)
    state = model.state()
    h = model.host
    x0 = h["block_rest_position"]
    volume = h["block_volume"]
    center = (volume[:2, None] * x0[:2]).sum(axis=0) / volume[:2].sum()
    want_v = np.vstack([v_grain + np.cross(w_grain, x0[:2] - center), np.zeros((2, 3))])
    want_w = np.vstack([np.tile(w_grain, (2, 1)), np.zeros((2, 3))])
    np.testing.assert_allclose(state.block_velocity.numpy(), want_v, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(state.block_angular_velocity.numpy(), want_w, rtol=1e-6, atol=1e-7)
    momentum = np.einsum("nij,nj->ni", h["block_inertia"] * model.mass_scaling, want_w)
    np.testing.assert_allclose(state.block_angular_momentum.numpy(), momentum, rtol=1e-5, atol=1e-12)
    assert np.abs(want_v[:2] - v_grain).max() > 1e-3, "the spin must show in the block velocities"
    # the helper the run uses agrees with the state
    v, w = gw.builder.initial_block_velocities(model)
    np.testing.assert_allclose(v, want_v, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(w, want_w, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("device", DEVICES)
def test_solver_step_with_contacts_makes_two_blocks_rebound(device):
    """Step two approaching blocks through the public API with a Contacts: check that they touch,
    rebound and keep their total momentum, while without contacts (None) they pass through each other."""
    model = two_tets(device)
    dt = 0.5 * model.dt_critical
    steps = int(4.0e-5 / dt)  # 2e-5 s to close the gap, then the contact
    mass = model.host["block_mass"]

    def run(with_contacts):
        state, control, solver = model.state(), model.control(), gw.Solver(model)
        contacts = None
        touched = 0
        if with_contacts:
            contacts = gw.Contacts(model)
            contacts.build(state)
            assert contacts.broad.total == 1  # the one pair of blocks is a candidate
        for n in range(steps):
            solver.step(state, state, control, contacts, dt)
            if contacts is not None and n % 5 == 4:
                touched = max(touched, contacts.read_stats()[0])
                motion, beams_changed = contacts.broad.read_watch()
                if motion > 0.25 * contacts.broad.skin or beams_changed:
                    contacts.build(state)
        return state.block_velocity.numpy().astype(np.float64), state.block_displacement.numpy(), touched

    v, _, touched = run(True)
    assert touched == 1
    assert v[0, 0] < -0.1 and v[1, 0] > 0.1, f"no rebound: {v[:, 0]}"
    momentum = (mass[:, None] * v).sum(axis=0)
    np.testing.assert_allclose(momentum, 0.0, atol=1e-5 * mass.sum() * 0.5)
    v_free, u_free, _ = run(False)
    np.testing.assert_allclose(v_free[:, 0], [0.5, -0.5], rtol=1e-5)
    assert u_free[0, 0] - u_free[1, 0] > 2.0e-5, "without contacts the blocks pass through each other"


WARP_SCRIPT = textwrap.dedent(
    """
    import numpy as np
    import granwarp as gw
    s = 0.005
    b = gw.ModelBuilder(gw.Material(), gravity=(0.0, 0.0, -9.81))
    b.add_grains([[0, 0, 0], [s, 0, 0], [0, s, 0], [0, 0, s]], [[0, 1, 2, 3]], [0], velocity=[[0, 0, -1.0]])
    b.add_wall((0.0, 0.0, -1.0e-4), (0.0, 0.0, 1.0))
    model = b.finalize("{device}")
    state, control = model.state(), model.control()
    gw.Solver(model).step(state, state, control, gw.Contacts(model), 0.5 * model.dt_critical)
    print("stepped", float(state.block_velocity.numpy()[0, 2]) < -0.9)
    """
)


def _run_python(code, **env):
    environ = {k: v for k, v in os.environ.items() if k != "GRANWARP_WARP_VERBOSE"}
    environ.update(env)
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, env=environ, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = [line for line in (out.stdout + out.stderr).splitlines() if line.strip()]
    if wp.get_cuda_device_count() == 0:
        lines = [line for line in lines if not line.startswith(NO_DRIVER)]
    return lines


@pytest.mark.parametrize("device", DEVICES)
def test_import_and_step_print_nothing_from_warp(device):
    """Import granwarp and take one step in a fresh interpreter: check that nothing but the script's
    own line reaches stdout or stderr, and that GRANWARP_WARP_VERBOSE=1 brings Warp's banner and
    module-load lines back."""
    code = WARP_SCRIPT.format(device=device)
    assert _run_python(code) == ["stepped True"]
    verbose = "\n".join(_run_python(code, GRANWARP_WARP_VERBOSE="1"))
    assert "initialized" in verbose and "Module granwarp.kernels" in verbose


def test_warp_log_level_set_before_import_is_kept():
    """Check that importing granwarp lowers Warp's default log level to warnings but keeps a level the
    user set before the import."""
    code = "import warp as wp; {set}import granwarp; print(wp.config.log_level)"
    assert _run_python(code.format(set="")) == [str(wp.LOG_WARNING)]
    assert _run_python(code.format(set="wp.config.log_level = wp.LOG_ERROR; ")) == [str(wp.LOG_ERROR)]
