"""The shipped examples: every config validates and runs the default laws, with nothing to compute
first (a clean checkout has no calibration cache)."""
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
def test_example_runs_the_default_laws_without_a_calibration(path, empty_cache):
    """Load each example and check that it runs the default laws (the lattice table's beams, the
    material's strengths, softening bonds, the overlap-volume contact) with nothing computed."""
    cfg = load_config(path)
    assert not cfg.material.calibrated, f"{path.name}: the examples run the default, uncalibrated beams"
    material, source = resolve_material(cfg)
    assert source == {"stiffness": "granwarp/lattice.py", "strength": "material"}
    assert material.beam_young > material.young  # the lattice is softer than its beams
    assert material.beam_tensile_strength is None and material.fracture_energy == 100.0
    assert material.contact_law == "overlap_volume"
    assert not list(empty_cache.glob("calibration_*.json"))
