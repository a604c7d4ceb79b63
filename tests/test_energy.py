"""Energy budget: the work of the walls and gravity against kinetic, elastic and dissipated energy.

What the budget is: :func:`granwarp.diagnostics.energy_budget` (docs/physics.md, "Energy budget").
"""

import textwrap

import numpy as np
import pytest
from helpers import CRUSH, DEVICES, bipyramid

import granwarp as gw
from granwarp.builder import Material, ModelBuilder, initial_block_velocities
from granwarp.diagnostics import (
    BUDGET_TERMS,
    diagnostics,
    energy_budget,
    energy_reference,
)
from granwarp.solver import Solver

G = 9.81


def _falling_pair(device, mass_scaling=1.0, local_damping=0.0, velocity=(0.2, 0.0, 0.0)):
    """A bonded pair of tets in free fall (no wall, no contact): model, state, control, solver."""
    points, tets = bipyramid()
    b = ModelBuilder(Material(), gravity=(0.0, 0.0, -G))
    b.mass_scaling = mass_scaling
    b.local_damping = local_damping
    b.add_grains(points, tets, np.zeros(2, int), velocity=[velocity])
    model = b.finalize(device)
    state, control = model.state(), model.control()
    state.set_velocities(model, *initial_block_velocities(model))
    return model, state, control, Solver(model)


@pytest.mark.parametrize("mass_scaling", [1.0, 100.0])
@pytest.mark.parametrize("device", DEVICES)
def test_free_fall_keeps_kinetic_plus_potential(device, mass_scaling):
    """Check that a thrown pair in free fall turns gravity's work into inertial kinetic energy to
    round-off, with and without mass scaling, and that every other channel stays at zero."""
    v0 = np.array([0.01, 0.0, 0.05])
    model, state, control, solver = _falling_pair(device, mass_scaling, velocity=v0)
    dt, n = 1.0e-4, 200
    roundoff = 4 * n * np.finfo(np.float32).eps  # the float32 state gathers ~ eps a step (1e-4 here)
    ref = energy_reference(model, state, dt)
    for _ in range(n):
        solver.step(state, state, control, None, dt)
    d = diagnostics(model, state)
    e = energy_budget(model, state, dt, ref, d)
    m = model.host["block_mass"].sum()
    t = n * dt
    # gravity acts on the physical mass, the inertia is S times it: v_z = v0_z - g t / S, exactly
    gained = 0.5 * mass_scaling * m * ((v0[2] - G * t / mass_scaling) ** 2 - v0[2] ** 2)
    np.testing.assert_allclose(e["work_gravity"], gained, rtol=roundoff)
    assert abs(e["energy_balance_error"]) < roundoff
    for key in ("energy_damping", "energy_beam_damping", "energy_dashpot", "energy_contact_elastic", "energy_friction", "energy_broken", "work_walls"):
        assert d[key] == 0.0, key
    assert d["beam_energy"] < 1e-9 * abs(gained)
    # the plain m g . u runs half a step ahead of the velocities: by m g^2 t dt / (2 S)
    u = state.block_displacement.numpy().astype(np.float64)
    naive = float(np.sum(model.host["block_mass"] * -G * u[:, 2]))
    np.testing.assert_allclose(naive - e["work_gravity"], m * G * G / mass_scaling * t * dt / 2, rtol=0.01)


@pytest.mark.parametrize("device", DEVICES)
def test_local_damping_books_the_kinetic_energy_it_takes(device):
    """Check that under Cundall local damping alone (a damped free fall) the booked damping energy
    equals the kinetic energy the fall did not gain, to round-off."""
    alpha = 0.4
    model, state, control, solver = _falling_pair(device, mass_scaling=10.0, local_damping=alpha)
    dt, n = 1.0e-4, 200
    ref = energy_reference(model, state, dt)
    for _ in range(n):
        solver.step(state, state, control, None, dt)
    d = diagnostics(model, state)
    e = energy_budget(model, state, dt, ref, d)
    lost = ref["kinetic"] + e["work_gravity"] - d["kinetic_energy_inertial"]
    # the damping takes alpha of the weight: alpha / (1 - alpha) of what the fall gains
    np.testing.assert_allclose(d["energy_damping"], alpha / (1.0 - alpha) * (d["kinetic_energy_inertial"] - ref["kinetic"]), rtol=1e-3)
    roundoff = 4 * n * np.finfo(np.float32).eps
    np.testing.assert_allclose(d["energy_damping"], lost, rtol=roundoff)
    assert d["work_damping_reference"] == 0.0  # no plate rig: no reference field
    assert abs(e["energy_balance_error"]) < roundoff


@pytest.mark.parametrize("device", DEVICES)
def test_local_damping_of_a_spinning_pair_books_the_energy_lost(device):
    """Check that a spinning bonded pair (no gravity, no beam damping) loses kinetic plus beam energy
    only to the local damping, which books it within 1% (the rest is symplectic Euler's O(dt))."""
    points, tets = bipyramid()
    b = ModelBuilder(Material(beam_damping=0.0, unbreakable=True), gravity=(0.0, 0.0, 0.0))
    b.local_damping = 0.2
    b.add_grains(points, tets, np.zeros(2, int), angular_velocity=[[300.0, 0.0, 40.0]])
    model = b.finalize(device)
    state, control, solver = model.state(), model.control(), Solver(model)
    state.set_velocities(model, *initial_block_velocities(model))
    dt = 0.5 * model.dt_critical
    ref = energy_reference(model, state, dt)
    for _ in range(4000):
        solver.step(state, state, control, None, dt)
    d = diagnostics(model, state)
    lost = ref["kinetic"] + ref["beam"] - d["kinetic_energy_inertial"] - d["beam_energy"]
    assert lost > 1e-3 * ref["kinetic"]  # the damping did take something
    np.testing.assert_allclose(d["energy_damping"], lost, rtol=0.01)
    assert d["energy_beam_damping"] == 0.0


@pytest.fixture(scope="module", params=DEVICES)
def breakable_crush(request, tmp_path_factory):
    """The reduced 2-grain crush of tests/test_crush.py with breakable (softening) beams, pressed
    0.65 mm at 0.2 m/s (31,282 steps; 30 beams break)."""
    root = tmp_path_factory.mktemp("energy_crush")
    path = root / "crush.toml"
    path.write_text(textwrap.dedent(CRUSH))
    over = ["material.unbreakable=false", "plate.velocity=0.2", "plate.stop_displacement=6.5e-4", "plate.stop_force=1e6",
            f"simulation.device={request.param}"]
    cfg = gw.load_config(path, overrides=over)
    result = gw.Simulation(cfg, out_dir=root / "out").run()
    return result.summary, gw.read_history(root / "out" / "history.csv")


def test_breakable_crush_closes_its_energy_budget(breakable_crush):
    """Check that in a crush that breaks beams the work of the plate and gravity equals kinetic plus
    elastic plus dissipated energy within 0.5% at every history row past 5% of the work (7.4e-4
    measured on the CPU), with every channel non-negative
    (the contact dashpot's total may dip by a little between rows) and the contact law's
    non-conservative part under 2% of the work."""
    s, h = breakable_crush
    assert s["stop_reason"] == "stop_displacement" and s["broken_beams"] > 0, s
    assert s["work_plate"] > 0.0 and s["energy_contact_elastic"] > 0.0 and s["energy_dashpot"] > 0.0
    np.testing.assert_allclose(s["work_walls"], s["work_plate"])  # only the plate moves
    np.testing.assert_allclose(s["work_plate"], s["plate_work"], rtol=1e-6)
    loaded = h["work_plate"] > 0.05 * s["work_plate"]
    assert loaded.sum() > 5
    assert np.all(np.abs(h["energy_balance_error"][loaded]) < 5.0e-3), h["energy_balance_error"][loaded]
    assert abs(s["energy_balance_error"]) < 5.0e-3
    for key in ("kinetic_energy_inertial", "beam_energy", "energy_contact_elastic", "energy_damping", "energy_beam_damping", "energy_dashpot", "energy_friction", "energy_broken"):
        assert np.all(h[key] >= 0.0), key
    assert np.all(np.diff(h["energy_broken"]) >= 0.0) and np.all(np.diff(h["energy_friction"]) >= 0.0)
    assert np.all(np.diff(h["energy_beam_damping"]) >= 0.0)
    # the contact dashpot pushes on the fragments' rigid approach, and its work is booked on the
    # blocks' own motion: a touching block that moves against its fragment (vibration, or a piece
    # just broken off, damped with its old fragment until the next rebuild relabels it) takes back
    # some: under the overlap law's contacts, as stiff as the bonds, the blocks ring against their
    # fragments and rows fell by up to 11.7 mJ, 41% of the dashpot's 28 mJ total (the common plane's
    # ten times softer contacts: 1.5%); the balance above closes all the same
    assert np.all(np.diff(h["energy_dashpot"]) >= -0.5 * h["energy_dashpot"][-1])
    assert np.all(np.abs(h["energy_contact_nonconservative"]) < 0.02 * np.maximum(h["work_plate"], 1e-12))
    # the history's last row and the summary agree, and the terms add up to what went in
    for key in BUDGET_TERMS + ("work_gravity", "work_damping_reference", "energy_balance_error"):
        np.testing.assert_allclose(h[key][-1], s[key], rtol=1e-12, err_msg=key)
    entered = s["work_walls"] + s["work_gravity"] + s["work_damping_reference"]
    np.testing.assert_allclose(sum(s[k] for k in BUDGET_TERMS), entered, rtol=0.02)


@pytest.mark.parametrize("speed, duration", [(20.0, 1.5e-4), (1.98, 5.0e-4)])
@pytest.mark.parametrize("device", DEVICES)
def test_impacts_on_concrete_floor_with_fracture_close_their_budget(device, speed, duration, tmp_path):
    """Check that a 4 cm sphere of breakable concrete (1.5 cm tets) hitting the concrete floor at
    20 m/s and at the 1.98 m/s of a 20 cm drop, under the overlap-volume law and its lattice-tied
    stiffness, closes its energy budget within 1% at every history row, beams breaking in both."""
    raw = {
        "simulation": {"device": device, "duration": duration, "output_interval": 1.0e-5, "seed": 1, "dt_safety": 0.6},
        # the full moments and no bond friction: with them beams break at 1.98 m/s too (the default
        # criterion's bonds hold there at 1.5 cm tets), and the books must close with fracture
        "material": {"contact_law": "overlap_volume", "restitution": 0.5, "friction": 0.5, "bond_moment_factor": 1.0, "bond_friction": 0.0},
        "grains": {"diameter": 0.04, "mesh_size": 0.015, "centers": [[0.0, 0.0, 0.02005]], "velocity": [0.0, 0.0, -speed]},
        "walls": [{"name": "floor", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "friction": 0.5}],
        "output": {"frames": 0},
    }
    result = gw.Simulation(gw.config.validate(raw), out_dir=tmp_path / "out").run()
    s, h = result.summary, gw.read_history(tmp_path / "out" / "history.csv")
    print(f"\n{speed} m/s: {s['broken_beams']} beams broken, balance {h['energy_balance_error'].min():.1e} .. "
          f"{h['energy_balance_error'].max():.1e}, contact non-conservative {s['energy_contact_nonconservative']:.3g} J")
    assert np.all(np.abs(h["energy_balance_error"]) < 0.01)
    assert s["broken_beams"] > 0
