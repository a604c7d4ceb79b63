"""Beam stage: Timoshenko stiffness against analytic beam theory, rigid motions, failure."""

import numpy as np
import pytest
from helpers import DEVICES, beam_loads, bipyramid, quat_axis_angle

from granwarp.builder import Material, ModelBuilder, beam_local_stiffness
from granwarp.diagnostics import beam_measures


def _pair(device, **material):
    """Two tets joined by one beam, undamped; brittle bonds (fracture_energy 0) unless ``material`` says otherwise."""
    points, tets = bipyramid()
    b = ModelBuilder(Material(beam_damping=0.0, **{"fracture_energy": 0.0, **material}), gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, tets, np.zeros(2, int))
    model = b.finalize(device)
    i, j = model.host["beam_blocks"][0]
    return model, int(i), int(j)


def _loads(model, u, q):
    """Beam loads on the blocks (force, torque) for block displacements ``u`` and orientations ``q``."""
    state = model.state()
    state.block_displacement.assign(np.asarray(u, np.float32))
    state.block_orientation.assign(np.asarray(q, np.float32))
    beam_loads(model, state)
    return state.block_force.numpy().astype(float), state.block_torque.numpy().astype(float), state


def _section(model):
    mat = model.material
    A = model.host["beam_area"][0]
    L = model.host["beam_rest_length"][0]
    I = A * A / (4 * np.pi)
    return mat.beam_modulus, mat.beam_shear_modulus, mat.shear_coefficient, A, L, I


@pytest.mark.parametrize("device", DEVICES)
def test_cantilever_tip_force(device):
    """Check that the analytic Timoshenko tip deflection and rotation of a cantilever under a tip
    force P are held by exactly P at the tip and P L at the clamp."""
    model, i, j = _pair(device, unbreakable=True)
    E, G, kappa, A, L, I = _section(model)
    P = 0.5  # N, small: rotations of 1e-5 rad keep the co-rotational terms negligible
    deflection = P * L**3 / (3 * E * I) + P * L / (kappa * G * A)
    rotation = P * L**2 / (2 * E * I)
    axis_sign = np.sign(model.host["block_rest_position"][j, 2] - model.host["block_rest_position"][i, 2])
    u = np.zeros((2, 3))
    u[j, 0] = deflection
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    q[j] = quat_axis_angle([0, 1, 0], axis_sign * rotation)
    f, t, _ = _loads(model, u, q)
    np.testing.assert_allclose(f[j], [-P, 0.0, 0.0], atol=2e-3 * P)
    np.testing.assert_allclose(t[j], 0.0, atol=2e-3 * P * L)
    np.testing.assert_allclose(np.abs(t[i, 1]), P * L, rtol=2e-3)


@pytest.mark.parametrize("device", DEVICES)
def test_cantilever_tip_moment(device):
    """Check that the analytic tip deflection M L^2 / 2EI and rotation M L / EI under a tip moment
    are held by the moment alone (no transverse force)."""
    model, i, j = _pair(device, unbreakable=True)
    E, G, kappa, A, L, I = _section(model)
    M = 1.0e-3  # N m
    axis_sign = np.sign(model.host["block_rest_position"][j, 2] - model.host["block_rest_position"][i, 2])
    u = np.zeros((2, 3))
    u[j, 0] = M * L**2 / (2 * E * I)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    q[j] = quat_axis_angle([0, 1, 0], axis_sign * M * L / (E * I))
    f, t, _ = _loads(model, u, q)
    np.testing.assert_allclose(f[j], 0.0, atol=2e-3 * M / L)
    np.testing.assert_allclose(np.abs(t[j, 1]), M, rtol=2e-3)
    np.testing.assert_allclose(t[j, [0, 2]], 0.0, atol=2e-3 * M)


@pytest.mark.parametrize("device", DEVICES)
def test_axial_stretch_and_torsion(device):
    """Check that a stretch d gives E A d / L along the axis and a twist phi gives G J phi / L."""
    model, i, j = _pair(device, unbreakable=True)
    E, G, kappa, A, L, I = _section(model)
    axis_sign = np.sign(model.host["block_rest_position"][j, 2] - model.host["block_rest_position"][i, 2])
    d = 1.0e-7
    u = np.zeros((2, 3))
    u[j, 2] = axis_sign * d
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    f, t, _ = _loads(model, u, q)
    np.testing.assert_allclose(f[j, 2], -axis_sign * E * A * d / L, rtol=1e-4)
    np.testing.assert_allclose(f[i], -f[j], rtol=1e-6)
    phi = 1.0e-5
    q[j] = quat_axis_angle([0, 0, 1], phi)
    f, t, _ = _loads(model, np.zeros((2, 3)), q)
    np.testing.assert_allclose(t[j, 2], -G * 2 * I * phi / L, rtol=1e-3)
    np.testing.assert_allclose(t[i, 2], -t[j, 2], rtol=1e-3)


@pytest.mark.parametrize("device", DEVICES)
def test_rigid_rotation_gives_zero_load(device):
    """Check that rotating the bonded pair rigidly by a large angle about any point gives zero load."""
    model, i, j = _pair(device, unbreakable=True)
    x0 = model.host["block_rest_position"]
    rng = np.random.default_rng(3)
    for _ in range(3):
        qr = quat_axis_angle(rng.standard_normal(3), rng.uniform(0.5, 3.0))
        from granwarp.mesh import quat_to_matrix

        R = quat_to_matrix(qr[None])[0]
        pivot = rng.standard_normal(3) * 0.01
        shift = rng.standard_normal(3) * 1e-3
        u = (x0 - pivot) @ R.T + pivot + shift - x0
        f, t, _ = _loads(model, u, np.tile(qr, (2, 1)))
        scale = model.host["beam_area"][0] * model.material.beam_modulus * 1e-6  # load of a 1e-6 strain
        np.testing.assert_allclose(f, 0.0, atol=scale)
        np.testing.assert_allclose(t, 0.0, atol=scale * model.host["beam_rest_length"][0])


@pytest.mark.parametrize("device", DEVICES)
def test_kernel_matches_stiffness_matrix(device):
    """Check that the kernel's loads for a small random deformation equal K d of the 12-DOF matrix."""
    model, i, j = _pair(device, unbreakable=True)
    E, G, kappa, A, L, I = _section(model)
    K = beam_local_stiffness([L], [A], E, G, kappa)[0]
    F = model.host["beam_rest_frame"][0]
    rng = np.random.default_rng(0)
    uj = rng.standard_normal(3) * 1e-8
    thi = rng.standard_normal(3) * 1e-6
    thj = rng.standard_normal(3) * 1e-6
    u = np.zeros((2, 3))
    u[j] = uj
    q = np.zeros((2, 4))
    q[i] = quat_axis_angle(thi, np.linalg.norm(thi))
    q[j] = quat_axis_angle(thj, np.linalg.norm(thj))
    f, t, _ = _loads(model, u, q)
    dof = np.concatenate([np.zeros(3), F @ thi, F @ uj, F @ thj])
    expect = -(K @ dof)  # loads on the blocks, local frame
    got = np.concatenate([F @ f[i], F @ t[i], F @ f[j], F @ t[j]])
    scale = np.abs(expect).max()
    np.testing.assert_allclose(got, expect, atol=2e-3 * scale)


@pytest.mark.parametrize("device", DEVICES)
def test_beam_breaks_past_strength_and_stays_broken(device):
    """Check that a stretch beyond sigma_t L / E breaks the beam and that it stays broken when the
    stretch is removed, while a stretch just below the strength keeps it."""
    model, i, j = _pair(device)
    E, G, kappa, A, L, I = _section(model)
    axis_sign = np.sign(model.host["block_rest_position"][j, 2] - model.host["block_rest_position"][i, 2])
    limit = model.material.tensile_strength * L / E
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    u = np.zeros((2, 3))
    u[j, 2] = axis_sign * 0.95 * limit
    _, _, state = _loads(model, u, q)
    assert state.beam_intact.numpy()[0] == 1
    u[j, 2] = axis_sign * 1.05 * limit
    f, _, state = _loads(model, u, q)
    assert state.beam_intact.numpy()[0] == 0
    np.testing.assert_array_equal(f, 0.0)
    state.block_displacement.zero_()
    state.block_force.zero_()
    beam_loads(model, state)
    assert state.beam_intact.numpy()[0] == 0
    np.testing.assert_array_equal(state.block_force.numpy(), 0.0)
    assert state.energy_broken.numpy()[0] > 0.0


@pytest.mark.parametrize("device", DEVICES)
def test_compression_raises_the_shear_strength_by_the_bond_friction(device):
    """Check the Mohr-Coulomb bond: sheared under an axial compression sigma, a beam breaks past
    tau_c + mu sigma (material.bond_friction = mu), and past tau_c alone with mu = 0."""
    mu, sigma = 0.5, 4.0e6
    for friction in (0.0, mu):
        model, i, j = _pair(device, bond_friction=friction)
        E, G, kappa, A, L, I = _section(model)
        axis_sign = np.sign(model.host["block_rest_position"][j, 2] - model.host["block_rest_position"][i, 2])
        q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
        u = np.zeros((2, 3))
        u[j, 2] = -axis_sign * sigma * L / E  # shortened: N / A = -sigma
        u[j, 0] = 1.0e-7
        _, _, state = _loads(model, u, q)
        _, stress = beam_measures(model, state)
        tension, shear = stress[0]
        np.testing.assert_allclose(tension, -sigma, rtol=1e-3)  # the orientations held: no bending at the bond
        per_m = shear / 1.0e-7  # shear stress per lateral metre (linear)
        strength = model.material.shear_strength + friction * sigma
        for factor, intact in ((0.97, 1), (1.03, 0)):
            u[j, 0] = factor * strength / per_m
            _, _, state = _loads(model, u, q)
            assert state.beam_intact.numpy()[0] == intact, (friction, factor)
        if friction > 0.0:
            # above the plain shear strength, below the raised one: intact
            u[j, 0] = 1.03 * model.material.shear_strength / per_m
            _, _, state = _loads(model, u, q)
            assert state.beam_intact.numpy()[0] == 1


@pytest.mark.parametrize("device", DEVICES)
def test_moment_factor_scales_the_bending_stress_of_the_strength(device):
    """Check that under pure relative rotation (bending, no stretch) the bond's tensile stress is
    bond_moment_factor times the full edge stress, and that the beam breaks where that reaches sigma_t."""
    angle = 1.0e-6  # a bending stress far below the strength
    stresses = {}
    for beta in (1.0, 0.5, 0.0):
        model, i, j = _pair(device, bond_moment_factor=beta)
        q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
        q[j] = quat_axis_angle([1.0, 0.0, 0.0], angle)
        _, _, state = _loads(model, np.zeros((2, 3)), q)
        _, stress = beam_measures(model, state)
        stresses[beta] = stress[0]
    full = stresses[1.0][0]
    assert full > 0.0
    np.testing.assert_allclose(stresses[0.5][0], 0.5 * full, rtol=1e-5)
    assert abs(stresses[0.0][0]) < 1e-6 * full  # no stretch: no axial stress
    sigma_t = Material().tensile_strength
    for beta, factor, intact in ((1.0, 0.97, 1), (1.0, 1.03, 0), (0.5, 1.03, 1), (0.5, 2.06, 0), (0.0, 10.0, 1)):
        model, i, j = _pair(device, bond_moment_factor=beta)
        q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
        q[j] = quat_axis_angle([1.0, 0.0, 0.0], factor * angle * sigma_t / full)
        _, _, state = _loads(model, np.zeros((2, 3)), q)
        assert state.beam_intact.numpy()[0] == intact, (beta, factor)
