"""Contact time of a meshed sphere on the floor against Hertz (the overlap-volume law).

A 4 cm concrete sphere (unbreakable, restitution 1, friction 0, no gravity) arrives at 1 m/s on a
concrete floor whose stiffness is the material's default ``kn = beam_young / h``. The beams carry the
shipped stiffness calibration of concrete (E = 30 GPa, nu = 0.2: ``beam_young`` 57.94 GPa,
``beam_poisson`` 0.1439, the same at 5 and 10 mm tets; ``granwarp/calibrations.json``), so the
lattice has the E that Hertz is given. Hertz for two equal bodies (``E_eff = E / (2 (1 - nu^2))``,
``R_eff = R``, ``m_eff = m``): ``t_H = 2.87 (m^2 / (R E_eff^2 v))^(1/5)`` = 0.192 ms. The contact
time runs from the first to the last step with a floor force (:func:`granwarp.validate.floor_impact`).
"""

import numpy as np
import pytest
from helpers import DEVICES

from granwarp.validate import floor_impact, hertz_contact_time

DIAMETER, YOUNG, POISSON, DENSITY = 0.04, 30.0e9, 0.2, 2400.0
CALIBRATED = {"beam_young": YOUNG / 0.5177708565718023, "beam_poisson": 0.14390146171134802}


@pytest.mark.parametrize("device", DEVICES)
def test_sphere_on_concrete_floor_stays_within_twice_hertz(device):
    """Check that a 4 cm sphere of 1 cm tets landing at 1 m/s in six random orientations (vertices,
    edges and a nearly flat face first) stays on the floor between half and twice Hertz's contact
    time under the overlap-volume law at its default, lattice-tied stiffness. The step is 0.6 of the
    critical one (the same ratios to two decimals as at the default 0.3)."""
    t_h = hertz_contact_time(DIAMETER, YOUNG, POISSON, DENSITY, 1.0)
    ratios = []
    for seed in range(6):
        r = floor_impact(diameter=DIAMETER, mesh_size=0.01, restitution=1.0, friction=0.0, young=YOUNG, seed=seed, device=device,
                         after=0.05, dt_safety=0.6, contact_law="overlap_volume", material=CALIBRATED)  # fmt: skip
        ratios.append(r.contact_time / t_h)
    print(f"\ncontact time / Hertz ({t_h * 1e3:.3f} ms): {np.round(ratios, 2)}")
    assert all(0.5 < q < 2.0 for q in ratios)
