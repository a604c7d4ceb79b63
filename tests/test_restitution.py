"""Restitution of the contact law (Chung & Ooi 2011 tests 3 and 4 on an unbreakable meshed sphere).

The dashpot acts on the fragments' rigid-body velocity and is normalised by the contact's stored
spring energy (``granwarp.kernels.contact_force``), so the rebound of a meshed grain is the input
restitution whatever the shape of its contact stiffness. The sphere: 4 cm, 1.2 cm tets (129 blocks),
orientation of seed 0, arriving at 1 m/s on the concrete floor, no gravity.
"""

import numpy as np
import pytest
from helpers import DEVICES

from granwarp.material import energy_dashpot_restitution, restitution_damping_factor
from granwarp.validate import floor_impact, sliding_prediction

SPHERE = dict(diameter=0.04, mesh_size=0.012, after=0.5, dt_safety=0.6)


def rebound(chi, exponent, steps=20000):
    """Rebound/arrival speed of a unit mass on the spring ``F_s = d^exponent`` with the dashpot
    ``chi F_s d' / sqrt(d'^2 + 2 U)`` (no tension), arriving at 1 (symplectic Euler, ``steps`` steps
    over the undamped contact time)."""
    duration = {1: np.pi, 3: 3.118}[exponent]  # the undamped contact's duration at speed 1
    dt = duration / steps
    d, v = 0.0, 1.0  # overlap and approach rate
    while True:
        spring = max(d, 0.0) ** exponent
        energy = max(d, 0.0) ** (exponent + 1) / (exponent + 1)
        v_ref = np.sqrt(v * v + 2.0 * energy)
        force = max(spring * (1.0 + chi * v / v_ref), 0.0) if v_ref > 0.0 else spring
        v -= force * dt
        d += v * dt
        if d <= 0.0:
            return -v


def test_damping_factor_inverts_the_rebound():
    """Check that the damping factor of each restitution gives that restitution back, and that a
    mass on a linear and on a cubic spring (a face and a vertex contact) rebounds the same."""
    for e in (0.1, 0.3, 0.7, 0.95):
        np.testing.assert_allclose(energy_dashpot_restitution(restitution_damping_factor(e)), e, atol=1e-6)
    assert restitution_damping_factor(1.0) == 0.0
    chi = restitution_damping_factor(0.3)
    for exponent in (1, 3):
        # first order in dt: 2e4 steps per contact leave 1e-4
        np.testing.assert_allclose(rebound(chi, exponent), 0.3, atol=1e-3)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("e", [0.3, 0.7])
def test_meshed_sphere_rebounds_at_the_input_restitution(device, e):
    """Check that the centre of mass of an unbreakable meshed sphere leaves the floor at the input
    restitution times its arrival speed (Chung & Ooi test 3)."""
    r = floor_impact(velocity=(0.0, 0.0, -1.0), restitution=e, device=device, **SPHERE)
    print(f"e = {e}: measured {r.restitution:.4f}")
    # one flat block follows the law to 2e-4; this sphere lands on a vertex a little off its centre
    # line, so its centre leaves 0.4% below its contact point (e = 1: 0.9964 and 1.0005), and other
    # meshings and orientations spread the contact point by -0.013 / +0.026 (docs/validation.md);
    # the old block-mass dashpot gave 0.80 for an input of 0.2, so 0.01 separates the two by far
    assert abs(r.restitution - e) < 0.01
    assert abs(r.contact_restitution - e) < 0.01


@pytest.mark.parametrize("device", DEVICES)
def test_oblique_impact_in_gross_sliding(device):
    """Check Chung & Ooi test 4 at the input restitution: a sphere sliding throughout the contact
    leaves with vt' = vt - mu (1 + e) vn and the spin mu m (1 + e) vn R / I of the friction impulse
    (R w' = 2.5 mu (1 + e) vn for a solid sphere)."""
    e, mu, v = 0.5, 0.3, (3.0, 0.0, -1.0)  # vt / vn = 3 > 3.5 mu (1 + e) = 1.58: sliding throughout
    r = floor_impact(velocity=v, restitution=e, friction=mu, device=device, **SPHERE)
    twin = floor_impact(velocity=v, restitution=e, friction=0.0, device=device, **SPHERE)
    # the frictionless twin is a normal impact too
    assert abs(twin.restitution - e) < 0.01
    vt, w, axis = sliding_prediction(r, mu)
    # the tangential impulse is mu times the normal one while sliding; only the few steps of
    # tangential spring loading before slip differ (< 1e-3)
    np.testing.assert_allclose(r.velocity_out[0], vt, rtol=1e-3)
    np.testing.assert_allclose(r.velocity_out[0], v[0] - mu * (1.0 + e) * -v[2], rtol=5e-3)
    # spin: what the friction added to the frictionless twin's (on a faceted sphere the first contact
    # is a vertex off the centre line, whose normal force has a lever too: +3 rad/s here), against
    # the impulse times the lever over the mesh's own inertia (0.935 of 0.4 m R^2 at this mesh);
    # what is left is the change of that lever while the sphere turns during the contact (3%)
    spin = (r.omega_out - twin.omega_out) @ axis
    np.testing.assert_allclose(spin, w, rtol=3e-2)
    inertia = float(axis @ r.inertia @ axis)
    solid = -2.5 * mu * (1.0 + e) * -v[2] / r.radius * (0.4 * r.mass * r.radius**2 / inertia)
    np.testing.assert_allclose(spin, solid, rtol=3e-2)
