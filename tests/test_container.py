"""Container shapes: the cylinder's prism of planes, deposits into it, and a scene in it."""

import math
import textwrap

import numpy as np
import pytest
from helpers import CRUSH

import granwarp as gw
from granwarp.packing import container_area, container_names, container_walls, cylinder_apothem, deposit_spheres

LOWER, UPPER = [0.01, -0.04, 0.0], [0.11, 0.06, 0.3]  # a 10 cm cylinder about (0.06, 0.01)


@pytest.mark.parametrize("facets", [8, 32, 61])
def test_cylinder_prism_has_the_circles_section(facets):
    """Check that the cylinder's sides are ``facets`` planes at one distance from the axis, facing it
    with unit normals, whose polygon has the circle's area, and that the base comes first."""
    walls = container_walls("cylinder", LOWER, UPPER, facets)
    assert [w[0] for w in walls] == list(container_names("cylinder", facets)) and walls[0][0] == "base"
    axis = np.array([0.06, 0.01, 0.0])
    a = cylinder_apothem(0.05, facets)
    for _, point, normal in walls[1:]:
        np.testing.assert_allclose(np.linalg.norm(normal), 1.0, rtol=1e-12)
        assert normal[2] == 0.0
        np.testing.assert_allclose(np.dot(axis - point, normal), a, rtol=1e-12)
    # the polygon of the side planes: N a^2 tan(pi / N) = pi R^2
    np.testing.assert_allclose(facets * a * a * math.tan(math.pi / facets), math.pi * 0.05**2, rtol=1e-12)
    np.testing.assert_allclose(container_area("cylinder", LOWER, UPPER, facets), math.pi * 0.05**2, rtol=1e-15)
    # the polygon's corners lie outside the circle, its sides' midpoints inside
    assert a < 0.05 < a / math.cos(math.pi / facets)


@pytest.mark.parametrize("order", ["lattice", "sequential"])
def test_deposit_in_a_cylinder_rests_inside_every_plane(order):
    """Check that spheres deposited into a cylinder rest inside its base and every side plane (within
    the deposit's stated squeeze), touch the wall somewhere, and that the seed reproduces them."""
    d = np.full(14, 0.03)
    centers, info = deposit_spheres(d, LOWER, UPPER, density=2400.0, seed=4, order=order, kind="cylinder", facets=32)
    r = 0.5 * d
    clearance = np.stack([(centers - p) @ n - r for _, p, n in container_walls("cylinder", LOWER, UPPER, 32)], axis=1)
    # the deposit's spring squeezes a grain about 1e-3 d, force chains 2-3 times that (its docstring)
    assert clearance.min() > -3.0e-3 * d.min()
    np.testing.assert_allclose(info["max_wall_overlap"], max(0.0, -clearance.min()), rtol=1e-12)
    radial = np.linalg.norm(centers[:, :2] - [0.06, 0.01], axis=1)
    assert radial.max() + 0.015 > cylinder_apothem(0.05, 32) - 1.0e-3  # some grain leans on the wall
    assert info["kinetic_ratio"] < 1e-4
    again, _ = deposit_spheres(d, LOWER, UPPER, density=2400.0, seed=4, order=order, kind="cylinder", facets=32)
    np.testing.assert_array_equal(again, centers)


#: the reduced crush's two grains side by side across the axis of a 10 cm cylinder of 24 facets
CYLINDER = (
    CRUSH.replace("upper = [0.0802, 0.0402, 0.2]", "upper = [0.1, 0.1, 0.2]")
    .replace("[container]", '[container]\nkind = "cylinder"\nfacets = 24')
    .replace("centers = [[0.02, 0.02, 0.0201], [0.06, 0.02, 0.0201]]", "centers = [[0.05, 0.029, 0.0201], [0.05, 0.071, 0.0201]]")
    .replace("center = [0.02, 0.02, 0.0]", "center = [0.05, 0.029, 0.0]")
)


def _config(tmp_path, text, overrides=()):
    path = tmp_path / "crush.toml"
    path.write_text(textwrap.dedent(text))
    return gw.load_config(path, overrides=list(overrides))


def test_a_crush_in_a_cylinder_runs_with_its_walls_and_section(tmp_path):
    """Check that a crush scene in a 24-facet cylinder has the base, the 24 sides and the plate as
    walls, the rig takes the circle's area for the stress, the grains touch no more walls than
    their pair slots hold, and the plate's load grows."""
    cfg = _config(tmp_path, CYLINDER, ["simulation.duration=6.0e-4", "plate.velocity=0.5", "plate.stop_force=1.0e5"])
    sim = gw.Simulation(cfg)
    names = sim.model.wall_names
    assert names[0] == "base" and names[1:25] == [f"wall_{k:03d}" for k in range(24)] and names[25] == "plate"
    assert sim.model.wall_slot_count == 3
    np.testing.assert_allclose(sim.rig.area, math.pi * 0.05**2, rtol=1e-12)
    result = sim.run()
    assert result.summary["wall_slot_overflow"] == 0
    assert result.summary["peak_plate_force"] > 0.0


@pytest.mark.parametrize(
    "change, field",
    [
        (("upper = [0.1, 0.1, 0.2]", "upper = [0.1, 0.09, 0.2]"), "container.kind"),
        (("facets = 24", "facets = 6"), "container.facets"),
        (('kind = "cylinder"', 'kind = "sphere"'), "container.kind"),
    ],
)
def test_bad_cylinder_is_refused_naming_the_field(tmp_path, change, field):
    """Check that a cylinder whose bounds are not square about its axis, one of fewer than 8 facets,
    and an unknown container kind are refused with one ConfigError naming the field."""
    with pytest.raises(gw.ConfigError, match=field.replace(".", r"\.")):
        _config(tmp_path, CYLINDER.replace(*change))


def test_the_papers_rig_deposits_its_grains_one_by_one_into_its_cylinder():
    """Check that validation/crush12_rig.toml (12 spheres added one by one into a 110 mm cylinder, an
    ensemble of 16) validates and that its deposit rests every grain inside the cylinder's planes."""
    from pathlib import Path

    from granwarp.scene import grain_layout

    cfg = gw.load_config(Path(__file__).resolve().parents[1] / "validation" / "crush12_rig.toml")
    assert cfg.container.kind == "cylinder" and cfg.packing.order == "sequential" and cfg.ensemble.count == 16
    centers, diameters, info = grain_layout(cfg)
    assert len(centers) == 12
    box = cfg.container
    clearance = np.stack(
        [(centers - p) @ n - 0.5 * diameters for _, p, n in container_walls("cylinder", box.lower, box.upper, box.facets)], axis=1
    )
    assert clearance.min() > -3.0e-3 * diameters.min()
    assert info["kinetic_ratio"] < 1e-4
