"""Calibration of the beam parameters against the material's macroscopic properties.

A bonded lattice of tetrahedral blocks is not the continuum whose ``young`` and ``poisson`` the
user gives: a tet-centroid lattice is softer than its beams (E_macro about 0.55 E_beam) and its
Poisson ratio is set by the beams' shear/bending ratio, not by ``poisson``. The modules measure the
lattice and invert it: :mod:`.stiffness` (a static compression of a cube), :mod:`.strength` (the
crushing of a sphere against Hiramatsu & Oka), :mod:`.cache` (where the results are kept and looked
up). Import the module you need; this package imports none of them, so the scene can read the cache
without loading the crushing runs.
"""
