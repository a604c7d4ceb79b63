"""Bond softening (``material.fracture_energy``, crack band) and Weibull bond strengths.

A pair of tets pulled apart by prescribed displacements traces the softening law; a frozen copy of the
brittle beam kernel as it was before softening existed checks that the default path is unchanged bit
for bit; a breakable crush with softening closes its energy budget; the Weibull factors have mean 1
and the modulus asked for.
"""

import math
import textwrap

import numpy as np
import pytest
import warp as wp
from helpers import CRUSH, DEVICES, assert_states_match, beam_loads, bipyramid

import granwarp as gw
from granwarp import checkpoint as ck
from granwarp import diagnostics
from granwarp.builder import Material, ModelBuilder, softening_limit, weibull_strength_factors
from granwarp.errors import ConfigError
from granwarp.kernels import beam as kb
from granwarp.kernels.loads import LoadSums, add_block_load, add_world_energy
from granwarp.mesh import mesh_sphere
from granwarp.solver import Solver
from granwarp.version import __version__

G_F = 100.0  # J/m^2


def _pair(device, height=0.004, **material):
    """Two tets glued on one face (beam length ``height / 2``), no damping, no gravity: model, block
    i, block j and the sign of the beam axis (i to j) along z."""
    points, tets = bipyramid(height=height)
    b = ModelBuilder(Material(beam_damping=0.0, **material), gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, tets, np.zeros(2, int))
    model = b.finalize(device)
    i, j = (int(k) for k in model.host["beam_blocks"][0])
    sign = float(np.sign(model.host["block_rest_position"][j, 2] - model.host["block_rest_position"][i, 2]))
    return model, i, j, sign


def _beam_energy(model, state):
    """Elastic energy (J) the beams of ``state`` hold, as the diagnostics read it."""
    return diagnostics.beam_measures(model, state)[0]


def _pull(model, j, sign, openings, state=None):
    """Prescribe the axial openings (m) of block j one after the other (block i fixed, no rotation),
    evaluating the beam each time on the same state: the axial force (N, tension positive) the beam
    carries at each, the booked energy_broken (J) and the elastic energy (J) after each, and the state."""
    state = model.state() if state is None else state
    force, broken, elastic = [], [], []
    u = np.zeros((2, 3), np.float32)
    for d in openings:
        u[j, 2] = sign * d
        state.block_displacement.assign(u)
        state.block_force.zero_()
        state.block_torque.zero_()
        beam_loads(model, state)
        force.append(-sign * float(state.block_force.numpy()[j, 2]))
        broken.append(float(state.energy_broken.numpy()[0]))
        elastic.append(_beam_energy(model, state))
    return np.array(force), np.array(broken), np.array(elastic), state


def _law(model, d):
    """The crack-band law: axial force (N) at the openings ``d`` (m) of a beam with G_f = G_F."""
    mat = model.material
    E, st = mat.beam_modulus, mat.tensile_strength
    A = float(model.host["beam_area"][0])
    L = float(model.host["beam_rest_length"][0])
    d0, df = st * L / E, 2.0 * G_F / st
    return np.where(d <= d0, E * A / L * d, np.clip(st * A * (df - d) / (df - d0), 0.0, None))


@pytest.mark.parametrize("height", [0.004, 0.008])
@pytest.mark.parametrize("device", DEVICES)
def test_pulled_bond_softens_linearly_and_dissipates_its_fracture_energy(device, height):
    """Check that a bond pulled apart rises elastically to sigma_t A, falls linearly to zero at the
    opening 2 G_f / sigma_t (force within 0.3% of the peak of the law), breaks there, and books
    G_f A as energy_broken within 0.5%, for beams of 2 and 4 mm: the energy per area does not depend
    on the bond length."""
    model, _, j, sign = _pair(device, height=height, fracture_energy=G_F)
    mat = model.material
    A = float(model.host["beam_area"][0])
    L = float(model.host["beam_rest_length"][0])
    d0, df = mat.tensile_strength * L / mat.beam_modulus, 2.0 * G_F / mat.tensile_strength
    assert float(model.host["beam_softening_limit"][0]) == pytest.approx(2.0 * G_F * mat.beam_modulus / (mat.tensile_strength**2 * L))
    d = np.concatenate([np.linspace(0.0, d0, 40, endpoint=False), np.linspace(d0, 1.02 * df, 2000)])
    force, broken, elastic, state = _pull(model, j, sign, d)
    peak = mat.tensile_strength * A
    np.testing.assert_allclose(force, _law(model, d), atol=3e-3 * peak, rtol=0.0)
    assert force.max() == pytest.approx(peak, rel=3e-3)
    assert state.beam_intact.numpy()[0] == 0 and state.beam_damage.numpy()[0] == 1.0
    assert np.all(d[force > 0.0] < df)  # nothing carried past the opening of the law
    assert broken[-1] == pytest.approx(G_F * A, rel=5e-3)
    assert np.all(np.diff(broken) >= 0.0)
    # work done on the bond = stored + booked, at every opening (trapezoid of the force curve)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (force[1:] + force[:-1]) * np.diff(d))])
    np.testing.assert_allclose(elastic + broken, work, atol=5e-3 * G_F * A)


@pytest.mark.parametrize("device", DEVICES)
def test_damaged_bond_unloads_on_the_secant_and_closes_in_compression(device):
    """Check that a bond damaged half-way unloads along its secant (1 - D) E A / L, books nothing
    while below its history maximum, reports (1 - D) of its undamaged elastic energy, and carries
    compression at the full stiffness E A / L (the crack closes)."""
    model, _, j, sign = _pair(device, fracture_energy=G_F)
    mat = model.material
    A = float(model.host["beam_area"][0])
    L = float(model.host["beam_rest_length"][0])
    ka = mat.beam_modulus * A / L
    d0 = mat.tensile_strength * L / mat.beam_modulus  # kappa = 2 here: D = 1 - (kappa_f - 2) / (2 (kappa_f - 1)), about 0.5
    up = np.linspace(0.0, 2.0 * d0, 400)
    force, broken, _, state = _pull(model, j, sign, up)
    damage = float(state.beam_damage.numpy()[0])
    kappa_f = float(model.host["beam_softening_limit"][0])
    assert damage == pytest.approx(1.0 - (kappa_f - 2.0) / (2.0 * (kappa_f - 1.0)), rel=1e-4)
    np.testing.assert_allclose(force[-1], (1.0 - damage) * ka * up[-1], rtol=1e-4)
    back = np.linspace(2.0 * d0, -0.5 * d0, 300)
    f2, b2, e2, state = _pull(model, j, sign, back, state)
    assert state.beam_damage.numpy()[0] == damage and state.beam_intact.numpy()[0] == 1
    np.testing.assert_array_equal(b2, broken[-1])
    tension = back > 0.0
    np.testing.assert_allclose(f2[tension], (1.0 - damage) * ka * back[tension], rtol=1e-4, atol=1e-6 * ka * d0)
    np.testing.assert_allclose(e2[tension], (1.0 - damage) * 0.5 * ka * back[tension] ** 2, rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(f2[~tension], ka * back[~tension], rtol=1e-4)
    np.testing.assert_allclose(e2[~tension], 0.5 * ka * back[~tension] ** 2, rtol=1e-4)


def test_softening_limit_clamps_snap_back_to_brittle():
    """Check kappa_f = 2 G_f E / (sigma_t^2 L), that a beam longer than 2 G_f E / sigma_t^2 is clamped
    to 1 (brittle) and counted, and that an unset G_f gives 1 everywhere."""
    kappa, clamped = softening_limit(100.0, 30.0e9, 3.0e6, [0.002, 0.004, 1.0])
    np.testing.assert_allclose(kappa, [2 * 100 * 30e9 / (9e12 * 0.002), 2 * 100 * 30e9 / (9e12 * 0.004), 1.0])
    assert clamped == 1
    kappa, clamped = softening_limit(None, 30.0e9, 3.0e6, [0.002, 1.0])
    np.testing.assert_array_equal(kappa, 1.0)
    assert clamped == 0


def test_builder_warns_once_for_snap_back_beams():
    """Check that a fracture energy too small for the bond length warns once, naming the key and the
    G_f that would soften every beam, and leaves those beams brittle."""
    points, tets = bipyramid()
    b = ModelBuilder(Material(fracture_energy=1.0e-4), gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, tets, np.zeros(2, int))
    with pytest.warns(UserWarning, match="material.fracture_energy: 1 of 1 beams"):
        model = b.finalize("cpu")
    assert model.beam_softening_limit.numpy()[0] == 1.0


def test_refuse_a_negative_fracture_energy_or_a_non_positive_weibull_modulus():
    """Refuse fracture_energy < 0 (0 is brittle) and weibull_modulus <= 0 with one line naming the key."""
    with pytest.raises(ConfigError, match="material.fracture_energy must be >= 0"):
        Material(fracture_energy=-1.0).validate()
    with pytest.raises(ConfigError, match="material.weibull_modulus must be positive"):
        Material(weibull_modulus=-1.0).validate()


# --------------------------------------------------------------------------- the brittle path, frozen
@wp.kernel
def brittle_beam_forces_kernel(
    beam_blocks: wp.array(dtype=wp.vec2i),
    beam_rest_rotation: wp.array(dtype=wp.quat),
    beam_rest_length: wp.array(dtype=float),
    beam_area: wp.array(dtype=float),
    beam_axial_stiffness: wp.array(dtype=float),
    beam_torsion_stiffness: wp.array(dtype=float),
    beam_bending_stiffness: wp.array(dtype=float),
    beam_shear_factor: wp.array(dtype=float),
    beam_damping: wp.array(dtype=float),
    beam_tensile_strength: wp.array(dtype=float),
    beam_shear_strength: wp.array(dtype=float),
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    block_velocity: wp.array(dtype=wp.vec3),
    block_angular_velocity: wp.array(dtype=wp.vec3),
    beam_intact_in: wp.array(dtype=wp.int32),
    dt: float,
    beam_intact_out: wp.array(dtype=wp.int32),
    sums: LoadSums,
    beam_energy_damping: wp.array(dtype=wp.float64),
):
    """The beam kernel of granwarp before softening existed, verbatim but for its sums, which are the
    step's fixed-point ones (the reference of the brittle path)."""
    b = wp.tid()
    if beam_intact_in[b] == 0:
        beam_intact_out[b] = 0
        return
    ij = beam_blocks[b]
    i = ij[0]
    j = ij[1]
    q_i = block_orientation[i]
    q_j = block_orientation[j]
    q_m = kb.beam_kinematics_frame(q_i, q_j)
    q_m_inv = wp.quat_inverse(q_m)
    frame, c0 = kb.beam_rest_frame_chord(beam_rest_rotation[b], beam_rest_length[b])
    du = block_displacement[j] - block_displacement[i]
    dfm = kb.beam_deformation(frame, c0, q_m_inv, du, q_i, q_j)
    w_i = block_angular_velocity[i]
    w_j = block_angular_velocity[j]
    w_m = 0.5 * (w_i + w_j)
    chord = c0 + du
    v_rel = block_velocity[j] - block_velocity[i] - wp.cross(w_m, chord)
    dd_loc = frame * wp.quat_rotate(q_m_inv, v_rel)
    dth_i_loc = frame * wp.quat_rotate(q_m_inv, w_i - w_m)
    dth_j_loc = frame * wp.quat_rotate(q_m_inv, w_j - w_m)
    L = beam_rest_length[b]
    ka = beam_axial_stiffness[b]
    kt = beam_torsion_stiffness[b]
    kbend = beam_bending_stiffness[b]
    phi = beam_shear_factor[b]
    elastic = kb.beam_local_loads(dfm.d, dfm.theta_i, dfm.theta_j, L, ka, kt, kbend, phi)
    stress = kb.bond_stress(elastic, beam_area[b], L, 1.0)  # the full moments, as before the factor
    if stress[0] > beam_tensile_strength[b] or stress[1] > beam_shear_strength[b]:
        beam_intact_out[b] = 0
        add_world_energy(sums, 0, wp.float64(0.0), wp.float64(kb.beam_elastic_energy(elastic, dfm)))
        return
    beam_intact_out[b] = 1
    beta = beam_damping[b]
    rates = kb.beam_local_loads(dd_loc, dth_i_loc, dth_j_loc, L, ka, kt, kbend, phi)
    if beta > 0.0:
        power = beta * (wp.dot(rates.force_j, dd_loc) + wp.dot(rates.moment_i, dth_i_loc) + wp.dot(rates.moment_j, dth_j_loc))
        beam_energy_damping[b] = beam_energy_damping[b] + wp.float64(power * dt)
    frame_t = wp.transpose(frame)
    f_j = -wp.quat_rotate(q_m, frame_t * (elastic.force_j + beta * rates.force_j))
    m_i_w = -wp.quat_rotate(q_m, frame_t * (elastic.moment_i + beta * rates.moment_i))
    m_j_w = -wp.quat_rotate(q_m, frame_t * (elastic.moment_j + beta * rates.moment_j))
    residual = m_i_w + m_j_w + wp.cross(chord, f_j)
    m_i_w = m_i_w - 0.5 * residual
    m_j_w = m_j_w - 0.5 * residual
    add_block_load(sums, 0, i, -f_j, m_i_w)
    add_block_load(sums, 0, j, f_j, m_j_w)


def _brittle_launch(model, state_in, state_out, sums, dt=0.0):
    # through the step's launcher, so that the solver records it with the rest of the step
    from granwarp.kernels.launching import launch

    m = model
    launch(
        brittle_beam_forces_kernel,
        dim=m.beam_count,
        inputs=[
            m.beam_blocks, m.beam_rest_rotation, m.beam_rest_length, m.beam_area, m.beam_axial_stiffness,
            m.beam_torsion_stiffness, m.beam_bending_stiffness, m.beam_shear_factor, m.beam_damping,
            m.beam_tensile_strength, m.beam_shear_strength, state_in.block_displacement, state_in.block_orientation,
            state_in.block_velocity, state_in.block_angular_velocity, state_in.beam_intact, float(dt),
        ],
        outputs=[state_out.beam_intact, sums, state_out.beam_energy_damping],
        device=m.device,
    )


#: the impact's contact law: its fixed step of 5e-8 s is the common plane's (the bonds are under test);
#: the bond criterion with the full moments and no bond friction, under which beams break and soften
#: within its 300 steps (with the default criterion's stronger bonds few do)
IMPACT = {"contact_law": "common_plane", "bond_moment_factor": 1.0, "bond_friction": 0.0}
#: brittle bonds (fracture_energy 0) in the impact
BRITTLE = Material(**IMPACT, fracture_energy=0.0)


def _impact(device, material, steps=300, ping_pong=False):
    """A coarse 4 cm sphere (10 mm tets) arriving at 20 m/s on a floor it touches: the state after
    ``steps`` steps of 5e-8 s (some beams break); ``ping_pong``: each step into the other of two
    States instead of in place."""
    mesh = mesh_sphere(0.04, 0.01)
    b = ModelBuilder(material, gravity=(0.0, 0.0, -9.81))
    points = mesh.points - np.array([0.0, 0.0, mesh.points[:, 2].min()])
    b.add_grains(points, mesh.tets, np.zeros(mesh.tets.shape[0], int), velocity=(0.0, 0.0, -20.0))
    b.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), friction=0.5, name="floor")
    b.spectrum_grains = [0]
    model = b.finalize(device)
    state, control = model.state(), model.control()
    other = model.state() if ping_pong else state
    solver = Solver(model)
    for _ in range(steps):
        solver.step(state, other, control, None, 5.0e-8)
        state, other = other, state
    return model, state


@pytest.mark.parametrize("device", DEVICES)
def test_zero_fracture_energy_is_the_brittle_law_bit_for_bit(device, monkeypatch):
    """Check that with fracture_energy 0 (and with one so small that every beam snaps back to
    brittle) an impact that breaks beams gives every state array bit-identical to the beam kernel as
    it was before softening."""
    model, state = _impact(device, BRITTLE)
    broken = model.beam_count - int(state.beam_intact.numpy().sum())
    assert 0 < broken < model.beam_count
    with pytest.warns(UserWarning, match="snap back"):
        _, tiny = _impact(device, Material(**IMPACT, fracture_energy=1.0e-6))
    monkeypatch.setattr("granwarp.solver.launch_beam_forces", _brittle_launch)
    _, reference = _impact(device, BRITTLE)
    names = [name for name in state.array_names if name != "beam_damage"]
    assert_states_match(state, reference, names, device)
    assert_states_match(tiny, reference, names, device)
    np.testing.assert_array_equal(state.beam_damage.numpy(), 1.0 - reference.beam_intact.numpy())


@pytest.mark.parametrize("device", DEVICES)
def test_softening_impact_damages_before_it_breaks(device):
    """Check that with fracture_energy the same impact leaves beams part-damaged (0 < D < 1), breaks
    fewer than the brittle bonds do, and that damage and breakage agree (D = 1 exactly on the broken)."""
    _, brittle = _impact(device, BRITTLE)
    _, soft = _impact(device, Material(**IMPACT, fracture_energy=G_F))
    damage = soft.beam_damage.numpy()
    intact = soft.beam_intact.numpy()
    assert np.all(damage[intact == 0] == 1.0) and np.all(damage[intact == 1] < 1.0)
    assert np.count_nonzero((damage > 0.0) & (damage < 1.0)) > 0
    assert (intact == 0).sum() < (brittle.beam_intact.numpy() == 0).sum()


@pytest.mark.parametrize("device", DEVICES)
def test_softening_steps_into_another_state_as_in_place(device):
    """Check that stepping from one State into another (the damage carried over) ends where stepping
    in place does, bit for bit (the load accumulators aside: they stay in the step's input State)."""
    _, here = _impact(device, Material(**IMPACT, fracture_energy=G_F))
    _, there = _impact(device, Material(**IMPACT, fracture_energy=G_F), ping_pong=True)
    assert np.count_nonzero(here.beam_damage.numpy()) > 0
    names = [name for name in here.array_names if name not in ("block_force", "block_torque", "wall_force", "measure_force")]
    assert_states_match(here, there, names, device)


def test_version_5_checkpoint_reads_with_the_damage_of_its_broken_beams(tmp_path):
    """Check that a format-5 checkpoint (brittle bonds, no beam_damage) reads with D = 1 on its broken
    beams and 0 on the others."""
    path = tmp_path / ck.CHECKPOINT_NAME
    np.savez(
        path, format=np.array(ck.FORMAT), format_version=np.array(5), granwarp_version=np.array(__version__),
        config=np.array(""), extra=np.array("{}"), **{"state/beam_intact": np.array([1, 0, 1], np.int32)},
    )
    data = ck.read_checkpoint(path)
    np.testing.assert_array_equal(data["state/beam_damage"], np.array([0.0, 1.0, 0.0], np.float32))
    assert data["state/beam_damage"].dtype == np.float32


# --------------------------------------------------------------------------- energy budget
@pytest.fixture(scope="module", params=DEVICES)
def softening_crush(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(f"soft_{request.param.replace(':', '_')}")
    path = root / "crush.toml"
    path.write_text(textwrap.dedent(CRUSH))
    over = [
        "material.unbreakable=false",
        f"material.fracture_energy={G_F}",
        # the full moments, no bond friction: beams break within the 0.3 mm of travel
        "material.bond_moment_factor=1.0",
        "material.bond_friction=0.0",
        "plate.velocity=0.1",
        "plate.stop_displacement=3.0e-4",
        f"simulation.device={request.param}",
    ]
    cfg = gw.load_config(path, overrides=over)
    result = gw.Simulation(cfg, out_dir=root / "out").run()
    return result.summary, gw.read_history(root / "out" / "history.csv")


def test_softening_crush_closes_its_energy_budget(softening_crush):
    """Check that a breakable crush with softening bonds (G_f = 100 J/m^2; 0.3 mm of plate travel,
    a few beams broken, the energy_broken channel then about a tenth of the plate's work) keeps
    |energy_balance_error| under 1% at every loaded history row and at the end (measured: 0.4% at
    most), energy_broken never falling."""
    s, h = softening_crush
    assert s["stop_reason"] == "stop_displacement" and s["broken_beams"] > 0, s
    assert s["energy_broken"] > 0.05 * s["work_plate"], s
    assert abs(s["energy_balance_error"]) < 0.01, s["energy_balance_error"]
    loaded = h["work_plate"] > 0.05 * s["work_plate"]
    assert loaded.sum() >= 3 and np.all(np.abs(h["energy_balance_error"][loaded]) < 0.01), h["energy_balance_error"]
    assert np.all(np.diff(h["energy_broken"]) >= 0.0)


# --------------------------------------------------------------------------- Weibull strengths
def _pairs(count, **material):
    """``count`` separate bonded pairs (one beam each), finalized on cpu."""
    points, tets = bipyramid()
    offsets = 0.02 * np.arange(count)[:, None, None] * np.array([1.0, 0.0, 0.0])
    b = ModelBuilder(Material(**material), gravity=(0.0, 0.0, 0.0))
    b.add_grains(
        (points[None] + offsets).reshape(-1, 3), (tets[None] + 5 * np.arange(count)[:, None, None]).reshape(-1, 4), np.repeat(np.arange(count), 2)
    )
    b.spectrum_grains = [0]
    return b


def _weibull_modulus_fit(x):
    """Maximum-likelihood Weibull modulus of the sample ``x`` (location 0)."""
    from scipy import stats

    return stats.weibull_min.fit(x, floc=0.0)[0]


@pytest.mark.parametrize("modulus", [3.0, 10.0])
def test_weibull_factors_have_mean_one_and_the_modulus(modulus):
    """Check that the strength factors of 4000 beams have mean 1 (within 2%) and a fitted Weibull
    modulus within 10% of material.weibull_modulus, and that tensile and shear strength share them."""
    b = _pairs(4000, weibull_modulus=modulus)
    b.strength_seed = 7
    model = b.finalize("cpu")
    factor = model.host["beam_strength_factor"]
    assert factor.mean() == pytest.approx(1.0, abs=0.02)
    assert _weibull_modulus_fit(factor) == pytest.approx(modulus, rel=0.10)
    mat = model.material
    np.testing.assert_allclose(model.beam_tensile_strength.numpy(), mat.tensile_strength * factor, rtol=1e-6)
    np.testing.assert_allclose(model.beam_shear_strength.numpy(), mat.shear_strength * factor, rtol=1e-6)
    assert np.std(factor) / np.mean(factor) == pytest.approx(
        math.sqrt(math.gamma(1 + 2 / modulus) / math.gamma(1 + 1 / modulus) ** 2 - 1), rel=0.1
    )


def test_weibull_strengths_repeat_with_the_seed():
    """Check that the same seed gives the same strengths, another seed others, and no modulus
    uniform strengths."""
    a = _pairs(200, weibull_modulus=5.0)
    b = _pairs(200, weibull_modulus=5.0)
    c = _pairs(200, weibull_modulus=5.0)
    a.strength_seed = b.strength_seed = 3
    c.strength_seed = 4
    sa, sb, sc = (x.finalize("cpu").beam_tensile_strength.numpy() for x in (a, b, c))
    np.testing.assert_array_equal(sa, sb)
    assert not np.array_equal(sa, sc)
    np.testing.assert_array_equal(weibull_strength_factors(200, 5.0, 3), a.finalize("cpu").host["beam_strength_factor"])
    plain = _pairs(50).finalize("cpu")
    np.testing.assert_array_equal(plain.host["beam_strength_factor"], 1.0)
    np.testing.assert_array_equal(plain.beam_tensile_strength.numpy(), np.float32(Material().tensile_strength))
