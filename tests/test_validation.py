"""Validation against impact theory (Chung & Ooi 2011 tests 3 and 4): the contact law's restitution
on one block, the rebound of a meshed sphere, and the oblique impact in gross sliding."""

import numpy as np
import pytest
from helpers import DEVICES

from granwarp.builder import restitution_damping_ratio
from granwarp.validate import block_impact, floor_impact, sliding_prediction


def linear_law_restitution(e):
    """Exact rebound ratio of a mass on a linear spring-dashpot of damping ratio zeta(e) that cannot
    pull (the contact ends when k x + c x' = 0): x = e^(-zeta t) sin(wd t) / wd with w = 1."""
    zeta = restitution_damping_ratio(e)
    wd = np.sqrt(1.0 - zeta**2)

    def force(t):  # k x + c x' with k = 1, c = 2 zeta (positive while the spring pushes)
        x = np.exp(-zeta * t) * np.sin(wd * t) / wd
        v = np.exp(-zeta * t) * (np.cos(wd * t) - zeta / wd * np.sin(wd * t))
        return x + 2.0 * zeta * v, v

    lo, hi = 0.5 * np.pi / wd, np.pi / wd  # the force vanishes after the deepest point, before x = 0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if force(mid)[0] > 0.0 else (lo, mid)
    return -force(lo)[1]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("e", [0.3, 0.8])
def test_block_rebound_follows_the_contact_law(device, e):
    """Check that one flat-landing block rebounds with the restitution of a linear spring-dashpot that
    lets go when its force vanishes (which is above the input e: the dashpot never pulls)."""
    measured, steps = block_impact(e, dt_safety=0.05, device=device)
    assert steps > 80  # the contact is resolved in ~100 steps
    # the scheme is first order in dt for the dashpot: halving dt moved e by 1e-3 (0.05 -> 0.025)
    np.testing.assert_allclose(measured, linear_law_restitution(e), atol=5e-3)


def test_linear_law_reference_is_the_input_when_undamped():
    """Check the reference: no damping gives e = 1, and damping gives more than the classic e."""
    np.testing.assert_allclose(linear_law_restitution(1.0), 1.0, rtol=1e-12)
    assert 0.5 < linear_law_restitution(0.5) < 1.0


@pytest.mark.parametrize("device", DEVICES)
def test_meshed_sphere_rebound_bounds(device):
    """Check that an elastic meshed sphere creates no energy at a floor impact (e <= 1) and that a
    damped one rebounds less than the elastic one but more than a single block of the same law (the
    dashpot is sized on a block's mass, the grain is a hundred times heavier)."""
    elastic = floor_impact(diameter=0.04, mesh_size=0.015, velocity=(0, 0, -1.0), restitution=1.0, after=0.5, device=device)
    damped = floor_impact(diameter=0.04, mesh_size=0.015, velocity=(0, 0, -1.0), restitution=0.5, after=0.5, device=device)
    assert elastic.restitution <= 1.0 + 1e-4  # float32 momenta
    assert linear_law_restitution(0.5) < damped.restitution < elastic.restitution


@pytest.mark.parametrize("device", DEVICES)
def test_oblique_impact_in_gross_sliding(device):
    """Check Chung & Ooi test 4: a sphere sliding throughout the contact leaves with
    vt' = vt - mu (vn + vn') and the spin mu m (vn + vn') R / I of the friction impulse."""
    mu, v = 0.3, (3.0, 0.0, -1.0)  # vt/vn = 3 > 3.5 mu (1 + e): sliding throughout
    r = floor_impact(diameter=0.04, mesh_size=0.015, velocity=v, restitution=0.5, friction=mu, after=0.5, device=device)
    twin = floor_impact(diameter=0.04, mesh_size=0.015, velocity=v, restitution=0.5, friction=0.0, after=0.5, device=device)
    vt, w, axis = sliding_prediction(r, mu)
    # the tangential impulse is exactly mu times the normal one while sliding: only the few steps of
    # tangential spring loading before slip differ (< 1%)
    np.testing.assert_allclose(r.velocity_out[0], vt, rtol=1e-2)
    # on a faceted sphere the normal force has a lever too (the contact vertex is not under the
    # centre); the frictionless twin of the same orientation carries that spin (about 1% of w along
    # the axis) and is subtracted; what is left differs by the change of that lever while the
    # sphere turns during the contact (w t_c R ~ 0.8 mm against mu R = 6 mm of friction lever,
    # times the 1% share): 3%
    np.testing.assert_allclose((r.omega_out - twin.omega_out) @ axis, w, rtol=3e-2)
