"""Strength calibration: the crushing rig and the secant iteration on the beam strength."""

import numpy as np
import pytest
from helpers import DEVICES

import granwarp.calibration.strength as cal
from granwarp.calibration.strength import (
    crush_sphere,
    hiramatsu_oka_force,
    hiramatsu_oka_strength,
)
from granwarp.errors import GranwarpError

CONCRETE = {"young": 30.0e9, "poisson": 0.2, "tensile_strength": 3.0e6, "shear_strength": 9.0e6}


@pytest.mark.parametrize("device", DEVICES)
def test_crushing_is_quasi_static_and_stops_after_the_peak(device):
    """Check that a coarse sphere crushed by the rig stays quasi-static up to the peak (kinetic energy
    a small part of the work of the platens) and that the run stops on the load drop after breakage."""
    r = crush_sphere(CONCRETE, 0.04, 0.015, seed=0, plate_speed=0.5, device=device)  # 2x the rig default: a fast test
    assert r.stopped == "drop"
    assert r.broken_fraction > 0.0
    k = int(np.argmax(r.force))
    # the usual quasi-static criterion of explicit codes: kinetic energy below 5% of the work put in
    assert r.energy["kinetic"][: k + 1].max() < 0.05 * r.energy["plate_work"][k]
    # plate and floor carry the same load in equilibrium: compare them over the samples before the
    # peak (the last 20% of the travel to it), where both are large; the grain's inertia and the
    # single-step sampling of two contact sets leave a few percent
    w = slice(int(0.8 * k), k + 1)
    np.testing.assert_allclose(r.floor_force[w].mean(), r.force[w].mean(), rtol=0.1)
    np.testing.assert_allclose(r.strength, hiramatsu_oka_strength(r.peak_force, 0.04), rtol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
def test_split_rule_runs_past_the_first_drop_until_the_grain_splits(device):
    """Check that with ``split_fraction`` the crushing goes on past a load drop until the largest
    fragment holds less than that share of the grain, with a peak at least the first drop's: the same
    run up to the first drop, sample for sample (on every device: the step's sums are fixed point)."""
    first = crush_sphere(CONCRETE, 0.04, 0.015, seed=0, plate_speed=0.5, device=device)
    split = crush_sphere(CONCRETE, 0.04, 0.015, seed=0, plate_speed=0.5, device=device, split_fraction=0.75)
    assert first.stopped == "drop" and split.stopped == "split"
    n = len(first.force)
    assert split.steps >= first.steps and split.broken_fraction >= first.broken_fraction
    np.testing.assert_array_equal(split.force[:n], first.force)
    assert split.peak_force >= first.peak_force


def test_split_fraction_outside_0_1_is_refused():
    """Refuse a split_fraction that is not a share of the grain's mass, naming the field."""
    with pytest.raises(GranwarpError, match="split_fraction"):
        crush_sphere(CONCRETE, 0.04, 0.015, split_fraction=1.5)


def test_hiramatsu_oka_inverse():
    """Check that the Hiramatsu-Oka force and strength invert each other (4 cm, 3 MPa -> 5.39 kN)."""
    np.testing.assert_allclose(hiramatsu_oka_force(3.0e6, 0.04), 3.0e6 * np.pi * 0.04**2 / 2.8)
    np.testing.assert_allclose(hiramatsu_oka_strength(hiramatsu_oka_force(3.0e6, 0.04), 0.04), 3.0e6)


def test_secant_iteration_reaches_the_target(monkeypatch, tmp_path):
    """Check that the strength calibration converges on a super-linear response F = c s^1.15 with
    orientation scatter, keeps the shear/tensile ratio and caches its result."""
    calls = []

    def fake_crush(material, diameter, mesh_size, seeds, device="cpu", dt=None, **rig):
        s = material["beam_tensile_strength"]
        calls.append(s)
        peaks = [2.0e-4 * s**1.15 * (1.0 + 0.02 * (seed - 1)) for seed in seeds]
        return [cal.CrushResult(p, 0.0, hiramatsu_oka_strength(p, diameter), np.zeros(1), np.zeros(1), 0.1, 1, dt, 0.0, "drop") for p in peaks]

    monkeypatch.setattr(cal, "crush_spheres", fake_crush)
    monkeypatch.setattr(cal, "crush_step", lambda *args, **kw: 1.0e-7)
    r = cal.calibrate_strength(dict(CONCRETE), 0.04, 0.01, orientations=3, tol=0.01, cache_dir=tmp_path)
    np.testing.assert_allclose(r["mean_force"], hiramatsu_oka_force(3.0e6, 0.04), rtol=0.01)
    s_exact = (hiramatsu_oka_force(3.0e6, 0.04) / 2.0e-4) ** (1 / 1.15)
    np.testing.assert_allclose(r["beam_tensile_strength"], s_exact, rtol=0.01 / 1.15)
    np.testing.assert_allclose(r["beam_shear_strength"] / r["beam_tensile_strength"], 3.0)
    np.testing.assert_allclose(r["scatter"], np.std([0.98, 1.0, 1.02]), rtol=1e-6)
    n = len(calls)
    again = cal.calibrate_strength(dict(CONCRETE), 0.04, 0.01, orientations=3, tol=0.01, cache_dir=tmp_path)
    assert len(calls) == n and again == r


@pytest.mark.filterwarnings("ignore:strength calibration stopped")
def test_parallel_orientations_match_the_serial_ones(tmp_path):
    """Check that crushing the orientations in a process pool (jobs=2) gives the same peaks as one
    after the other (a short travel-limited crush of a coarse sphere, no secant step)."""
    rig = {"max_travel_fraction": 0.002, "samples_per_mm": 500.0}
    runs = [cal.calibrate_strength(dict(CONCRETE, beam_tensile_strength=15.0e6, beam_shear_strength=45.0e6), 0.04, 0.02, orientations=2, max_iterations=0, jobs=j, cache_dir=tmp_path / str(j), **rig) for j in (1, 2)]
    assert runs[0]["peak_forces"][0] > 0.0 and runs[0]["peak_forces"][0] != runs[0]["peak_forces"][1]
    assert runs[1]["peak_forces"] == runs[0]["peak_forces"]


def test_jobs_below_one_is_refused(tmp_path):
    """Refuse jobs = 0 with an error that names it."""
    with pytest.raises(cal.GranwarpError, match="jobs"):
        cal.calibrate_strength(dict(CONCRETE), 0.04, 0.02, jobs=0, cache_dir=tmp_path)


@pytest.mark.parametrize("device", DEVICES)
def test_spheres_crushed_as_worlds_match_one_by_one(device):
    """Check that three orientations crushed as the worlds of one model (crush_spheres) give each the
    crush of its own (crush_sphere) bit for bit at the same step: load curve, energies, steps, stop."""
    material = {"young": 30e9, "poisson": 0.2, "tensile_strength": 3e6, "shear_strength": 9e6, "density": 2400.0}
    rig = {"plate_speed": 2.0, "max_travel_fraction": 0.03, "samples_per_mm": 400.0}
    together = cal.crush_spheres(material, 0.04, 0.015, [0, 1, 2], device=device, dt=5e-8, **rig)
    for seed, world in enumerate(together):
        alone = cal.crush_sphere(material, 0.04, 0.015, seed=seed, device=device, dt=5e-8, **rig)
        assert alone.steps == world.steps and alone.stopped == world.stopped == "drop"
        assert np.array_equal(alone.force, world.force) and np.array_equal(alone.floor_force, world.floor_force)
        for name, values in alone.energy.items():
            assert np.array_equal(values, world.energy[name], equal_nan=True), name
        assert alone.broken_fraction == world.broken_fraction > 0.0
    assert len({r.steps for r in together}) == 3  # each stopped at its own step
