"""Validation against impact theory (Chung & Ooi 2011 test 3) on the contact law itself: one block,
and the energy bound of an elastic meshed sphere. The meshed sphere's restitution and the oblique
impact (test 4) are in ``tests/test_restitution.py``."""

import numpy as np
import pytest
from helpers import DEVICES

from granwarp.validate import block_impact, floor_impact


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("e", [0.3, 0.8])
def test_block_rebound_follows_the_contact_law(device, e):
    """Check that one flat-landing block rebounds at the input restitution (the law's rebound does
    not depend on the spring's shape, so a face contact of constant area gives it too)."""
    measured, steps = block_impact(e, dt_safety=0.05, device=device)
    assert steps > 80  # the contact is resolved in ~100 steps
    # 0.3001 and 0.8001 at 99-130 steps per contact; 0.31 and 0.81 at 9-12 (dt_safety 0.5)
    np.testing.assert_allclose(measured, e, atol=5e-3)


@pytest.mark.parametrize("device", DEVICES)
def test_meshed_sphere_rebound_bounds(device):
    """Check that an elastic meshed sphere creates no energy at a floor impact (e <= 1) and that a
    damped one rebounds less."""
    elastic = floor_impact(diameter=0.04, mesh_size=0.015, velocity=(0, 0, -1.0), restitution=1.0, after=0.5, dt_safety=0.6, device=device)
    damped = floor_impact(diameter=0.04, mesh_size=0.015, velocity=(0, 0, -1.0), restitution=0.5, after=0.5, dt_safety=0.6, device=device)
    assert elastic.restitution <= 1.0 + 1e-4  # float32 momenta
    assert damped.restitution < elastic.restitution
