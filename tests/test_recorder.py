"""What a run records: the configuration as run (resolved beam parameters and their source) and the material."""

import json

from granwarp.config import load_config
from granwarp.simulation import Simulation

CALIBRATED = """
[simulation]
duration = 2.0e-6
gravity = [0.0, 0.0, 0.0]
[material]
calibrated = true
contact_law = "common_plane"  # the laws of the shipped strength calibrations
fracture_energy = 0.0
bond_moment_factor = 1.0
bond_friction = 0.0
[grains]
diameter = 0.04
mesh_size = 0.01
centers = [[0.0, 0.0, 0.0]]
[output]
frames = 0
"""


def test_run_records_the_resolved_beam_parameters_and_their_source(tmp_path, monkeypatch):
    """Run a calibrated config with an empty cache; check config.toml holds the shipped table's beam values
    with their source, summary.json the material, and that config.toml alone rebuilds the same material."""
    monkeypatch.setenv("GRANWARP_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "in.toml"
    path.write_text(CALIBRATED)
    cfg = load_config(path)
    assert cfg.material.beam_young is None
    sim = Simulation(cfg, out_dir=tmp_path / "run")
    sim.run()
    material = sim.model.material
    text = (tmp_path / "run" / "config.toml").read_text()
    assert text.splitlines()[0].startswith("# ") and "granwarp/calibrations.json" in text.splitlines()[0]
    again = load_config(tmp_path / "run" / "config.toml")
    for name in ("beam_young", "beam_poisson", "beam_tensile_strength", "beam_shear_strength"):
        assert getattr(again.material, name) == getattr(material, name) is not None, name
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["material"]["beam_tensile_strength"] == material.beam_tensile_strength
    assert summary["material_source"] == {"stiffness": "granwarp/calibrations.json", "strength": "granwarp/calibrations.json"}
    assert Simulation(again).model.material == material  # the recorded config builds the same beams


def test_explicit_beam_parameters_are_recorded_as_given(tmp_path):
    """Give the beam parameters in the config; check the run says they came from the config."""
    path = tmp_path / "in.toml"
    path.write_text(CALIBRATED.replace("calibrated = true", "calibrated = false\nbeam_young = 5.0e10\nbeam_poisson = 0.3"))
    sim = Simulation(load_config(path), out_dir=tmp_path / "run")
    summary = sim.run().summary
    assert summary["material_source"] == {"stiffness": "config", "strength": "material"}
    assert summary["material"]["beam_young"] == 5.0e10


def test_default_beams_are_the_lattice_table_and_are_recorded(tmp_path):
    """Run the default material; check the beams' stiffness comes from the built-in lattice table,
    is written into config.toml, and that config.toml alone rebuilds the same material."""
    from granwarp.lattice import lattice_beam_stiffness

    path = tmp_path / "in.toml"
    path.write_text(CALIBRATED.replace('calibrated = true\ncontact_law = "common_plane"  # the laws of the shipped strength calibrations\nfracture_energy = 0.0\n', ""))
    cfg = load_config(path)
    assert not cfg.material.calibrated
    sim = Simulation(cfg, out_dir=tmp_path / "run")
    summary = sim.run().summary
    assert summary["material_source"] == {"stiffness": "granwarp/lattice.py", "strength": "material"}
    assert (sim.model.material.beam_young, sim.model.material.beam_poisson) == lattice_beam_stiffness(30.0e9, 0.2)
    again = load_config(tmp_path / "run" / "config.toml")
    assert Simulation(again).model.material == sim.model.material

