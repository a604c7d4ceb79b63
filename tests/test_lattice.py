"""The built-in elastic lattice: beam parameters that give a tet mesh the material's E and nu."""

import numpy as np
import pytest

from granwarp.calibration.stiffness import compression_test, mesh_box
from granwarp.errors import ConfigError
from granwarp.lattice import LATTICE_STIFFNESS, lattice_beam_stiffness
from granwarp.material import Material


@pytest.fixture(scope="module")
def cube():
    return mesh_box(0.08, 0.01)  # the table's specimen: a cube of 8 mesh sizes


@pytest.mark.parametrize("poisson", [-0.0375, 0.0125, 0.2125, 0.3875, 0.42])
def test_table_gives_the_lattice_the_material_modulus_and_poisson_ratio_between_its_rows(cube, poisson):
    """Check that the interpolated beam parameters give the virtual compression the target E to 2e-3
    and nu to 2e-4 at Poisson ratios half-way between the table's rows (the worst places)."""
    beam_young, beam_poisson = lattice_beam_stiffness(30.0e9, poisson)
    r = compression_test(cube, beam_young, beam_poisson)
    assert abs(r.young / 30.0e9 - 1.0) < 2.0e-3
    assert abs(r.poisson - poisson) < 2.0e-4


def test_table_rows_are_returned_exactly():
    """Check that a Poisson ratio of a row gives that row's values (the interpolation passes through them)."""
    for nu, ratio, beam_poisson in LATTICE_STIFFNESS:
        e, b = lattice_beam_stiffness(1.0, nu)
        assert e == pytest.approx(1.0 / ratio, rel=1e-12)
        assert b == pytest.approx(beam_poisson, rel=1e-9, abs=1e-12)


def test_unset_beam_parameters_come_from_the_lattice_and_set_ones_win():
    """Check that a Material without beam parameters takes the lattice's and that given ones are kept."""
    m = Material(young=20.0e9, poisson=0.25)
    e, b = lattice_beam_stiffness(20.0e9, 0.25)
    assert m.beam_modulus == e and m.beam_poisson_ratio == b
    assert m.beam_shear_modulus == pytest.approx(e / (2.0 * (1.0 + b)))
    given = Material(young=20.0e9, poisson=0.25, beam_young=50.0e9, beam_poisson=0.3)
    assert given.beam_modulus == 50.0e9 and given.beam_shear_modulus == pytest.approx(50.0e9 / 2.6)


@pytest.mark.parametrize(
    ("fields", "named"),
    [({"poisson": 0.45}, "material.poisson"), ({"shear_coefficient": 0.8}, "material.shear_coefficient")],
)
def test_a_material_the_table_does_not_cover_is_refused_unless_the_beams_are_given(fields, named):
    """Check that a Poisson ratio beyond the lattice's reach, or another shear coefficient, is a
    one-line ConfigError naming the field, and passes once the beams' own parameters are given."""
    with pytest.raises(ConfigError, match=named):
        Material(**fields).validate()
    Material(**fields, beam_young=40.0e9, beam_poisson=0.3).validate()
    assert np.isfinite(Material(**fields, beam_young=40.0e9, beam_poisson=0.3).beam_shear_modulus)
