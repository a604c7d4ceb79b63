"""The statistics of the crush12 rate study (validation/crush12_rate.py): band means and the standard
error of a change of seed means, which the rate verdict in docs/crush12.md rests on."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
import crush12_rate  # noqa: E402


def test_band_mean_is_the_mean_force_of_the_work_curve():
    """Check that the band mean of a history whose plate force rises linearly, F = k x, with the work
    integrated exactly, W = k x^2 / 2, is the force at the band's middle, k (lo + hi) / 2."""
    k = 2.0e6  # N/m
    x = np.linspace(0.0, 0.02, 2001)
    history = {"plate_displacement": x, "plate_force": k * x, "work_plate": 0.5 * k * x**2}
    lo, hi = 0.0024, 0.0073
    np.testing.assert_allclose(crush12_rate.band_mean(history, lo, hi), k * 0.5 * (lo + hi), rtol=1e-6)


def test_change_error_matches_the_scatter_of_simulated_ensembles():
    """Check that the standard error quoted for mean(b) / mean(a) - 1 with five seeds per speed is,
    in root mean square over simulated five-seed ensembles, the standard deviation of that change
    across them (drawn with the seed scatter of the crush12 20% loads: 20% and 15% of the mean)."""
    rng = np.random.default_rng(7)
    n, trials = 5, 20000
    a = rng.normal(8.0, 1.6, size=(trials, n))
    b = rng.normal(9.0, 1.35, size=(trials, n))
    changes = b.mean(axis=1) / a.mean(axis=1) - 1.0
    quoted = np.array([crush12_rate.change_error(a[i], b[i]) for i in range(4000)])
    # The n - 1 variance is unbiased, so the rms quoted error meets the true spread up to the
    # first-order propagation (about 1% here) and sampling (4000 ensembles: about 1%); a std with
    # n in place of n - 1 reads 10% low, a dropped mean(b) / mean(a) factor 13% low.
    np.testing.assert_allclose(np.sqrt(np.mean(quoted**2)), changes.std(), rtol=0.04)


def test_change_error_is_empty_for_one_seed():
    """Check that a change with a single seed on either side is given without an error estimate."""
    assert crush12_rate.change_error([1.0], [1.0, 2.0]) is None
    assert crush12_rate.change_error([1.0, 2.0], [3.0]) is None
