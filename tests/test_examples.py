"""The shipped examples: every config validates, and the calibrated ones find their beam parameters
in the calibration table that ships with granwarp (a clean checkout has no calibration cache)."""

from pathlib import Path

import pytest

from granwarp.calibration.cache import resolve_material
from granwarp.config import load_config

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.toml"))


@pytest.fixture
def empty_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GRANWARP_CACHE", str(tmp_path))
    return tmp_path


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_is_calibrated_from_the_shipped_table(path, empty_cache):
    """Load each example and check that it runs calibrated (the default path) with every beam
    parameter filled from the shipped table, none computed."""
    cfg = load_config(path)
    assert cfg.material.calibrated, f"{path.name}: material.calibrated should be true"
    material, source = resolve_material(cfg)
    assert source == {"stiffness": "granwarp/calibrations.json", "strength": "granwarp/calibrations.json"}
    for name in ("beam_young", "beam_poisson", "beam_tensile_strength", "beam_shear_strength"):
        assert getattr(material, name) is not None, name
    # the calibrated lattice is stiffer and stronger than the macroscopic targets it reproduces
    assert material.beam_young > material.young
    assert material.beam_tensile_strength > material.tensile_strength
    assert not list(empty_cache.glob("calibration_*.json"))
