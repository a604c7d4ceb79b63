"""The elastic lattice table shipped in granwarp/lattice.py: beam parameters against the material's
Poisson ratio.

For each target ``nu`` the stiffness calibration (:func:`granwarp.calibration.stiffness.calibrate_stiffness`:
a static virtual compression of a cube of 8 mesh sizes, Timoshenko beams with kappa 0.9) gives the beam
Poisson parameter and ``E_macro / E_beam``. The specimen is meshed alike at every mesh size (gmsh scales
it), so the result holds for every ``h``; other specimens (6 and 12 mesh sizes) move it by about 1%
(validation/results/stiffness.json). Prints the table as the Python literal of ``LATTICE_STIFFNESS``.

    python validation/lattice_table.py     (about 2 minutes on one CPU core)
"""

import numpy as np
from common import setup


def main():
    setup()
    from granwarp.calibration.stiffness import calibrate_stiffness

    rows = []
    for nu in np.round(np.arange(-0.05, 0.4251, 0.025), 3):
        r = calibrate_stiffness(30.0e9, float(nu), 0.01, tol=1.0e-4, use_cache=False)
        rows.append((float(nu), r["young_ratio"], r["beam_poisson"]))
    print("LATTICE_STIFFNESS = (  # (poisson, E_lattice / E_beam, beam_poisson)")
    for nu, ratio, nub in rows:
        print(f"    ({nu:+.3f}, {ratio:.6f}, {nub:.6f}),")
    print(")")


if __name__ == "__main__":
    main()
