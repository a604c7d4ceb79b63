"""The elastic lattice of a tetrahedral mesh: the beam parameters that give a material's E and nu.

A network of Timoshenko beams between the centroids of face-sharing tetrahedra (shear coefficient
0.9) is stiffer or softer than the beams' own modulus, and its Poisson ratio depends only on the
beams' shear-to-axial ratio, written as a beam Poisson parameter (which may exceed 0.5). The table
below is the stiffness calibration (:mod:`granwarp.calibration.stiffness`: a static virtual
compression of a cube of 8 mesh sizes) at Poisson ratios -0.05 to 0.425, from
``validation/lattice_table.py``. The specimen is meshed alike at every mesh size, so one table holds
for all; other specimens (cubes of 6 and 12 mesh sizes) move the values by about 1%.

Beam parameters left unset in a :class:`granwarp.material.Material` come from here, so that the
lattice has the material's macroscopic E and nu at any mesh size without a calibration run.
"""

from __future__ import annotations

import numpy as np

#: (material Poisson ratio, E_lattice / E_beam, beam Poisson parameter), Timoshenko kappa 0.9
LATTICE_STIFFNESS = (  # (poisson, E_lattice / E_beam, beam_poisson)
    (-0.050, 1.071321, -0.868412),
    (-0.025, 1.012621, -0.819863),
    (+0.000, 0.954474, -0.764199),
    (+0.025, 0.896978, -0.700417),
    (+0.050, 0.840247, -0.627281),
    (+0.075, 0.784393, -0.543254),
    (+0.100, 0.729253, -0.445910),
    (+0.125, 0.674943, -0.332594),
    (+0.150, 0.621566, -0.199888),
    (+0.175, 0.569181, -0.043206),
    (+0.200, 0.517771, 0.143901),
    (+0.225, 0.467512, 0.369448),
    (+0.250, 0.418326, 0.645946),
    (+0.275, 0.370317, 0.990554),
    (+0.300, 0.323559, 1.429177),
    (+0.325, 0.278140, 2.002201),
    (+0.350, 0.234158, 2.776316),
    (+0.375, 0.191697, 3.870321),
    (+0.400, 0.150837, 5.518159),
    (+0.425, 0.111651, 8.251869),
)

#: the shear coefficient the table was computed with
LATTICE_KAPPA = 0.9

_TABLE = np.array(LATTICE_STIFFNESS, dtype=np.float64)


def _quadratic(x: float, column: np.ndarray) -> float:
    """Lagrange interpolation of ``column`` at Poisson ratio ``x`` through the three nearest rows."""
    xs = _TABLE[:, 0]
    i = int(np.clip(np.argmin(np.abs(xs - x)) - 1, 0, len(xs) - 3))
    px, py = xs[i : i + 3], column[i : i + 3]
    return float(sum(py[k] * np.prod([(x - px[j]) / (px[k] - px[j]) for j in range(3) if j != k]) for k in range(3)))


def lattice_beam_stiffness(young: float, poisson: float) -> tuple[float, float]:
    """``(beam_young, beam_poisson)`` whose lattice has the macroscopic ``young`` (Pa) and ``poisson``.

    Quadratic interpolation in the table, of ``E_lattice / E_beam`` and of ``log(1 + beam_poisson)``
    (smooth in the Poisson ratio): between the rows the lattice's E is within 2e-3 and its nu within
    2e-4 of the targets (``tests/test_lattice.py``). ValueError outside the table's range."""
    nu = float(poisson)
    lo, hi = _TABLE[0, 0], _TABLE[-1, 0]
    if not lo <= nu <= hi:
        raise ValueError(f"a Poisson ratio of {nu:g} is outside what the tet lattice reaches ({lo:g} to {hi:g})")
    ratio = _quadratic(nu, _TABLE[:, 1])
    beam_poisson = float(np.expm1(_quadratic(nu, np.log1p(_TABLE[:, 2]))))
    return float(young) / ratio, beam_poisson
