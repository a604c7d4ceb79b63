"""Calibration: the static stiffness operator, the virtual compression, the inverse and its cache,
the beam parameters of a calibrated material, and the calibrate subcommand."""

import json

import numpy as np
import pytest
from helpers import DEVICES, beam_loads

from granwarp.builder import Material, ModelBuilder
from granwarp.calibration.cache import PACKAGED_CALIBRATIONS, lookup, strength_params
from granwarp.calibration.stiffness import (
    StiffnessOperator,
    calibrate_stiffness,
    compression_test,
    lattice_from_mesh,
    mesh_box,
)
from granwarp.errors import ConfigError, GranwarpError
from granwarp.mesh import mesh_sphere, quat_to_matrix

# A cube of 6 mesh sizes: the smallest with enough interior blocks (about 60) for the strain fit.
SIDE, H = 0.06, 0.01


@pytest.fixture(scope="module")
def cube():
    return mesh_box(SIDE, H)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GRANWARP_CACHE", str(tmp_path))
    return tmp_path


@pytest.mark.parametrize("device", DEVICES)
def test_operator_is_the_linearized_beam_kernel(device):
    """Check that K x of the static operator equals minus the beam kernel's loads for a small random
    displacement and rotation of every block of a meshed sphere."""
    mesh = mesh_sphere(0.04, 0.015)
    mat = Material(beam_damping=0.0, unbreakable=True)  # strain 1e-4 would break some 3 MPa beams
    b = ModelBuilder(mat, gravity=(0.0, 0.0, 0.0))
    b.add_grains(mesh.points, mesh.tets, np.zeros(mesh.tet_count, int))
    model = b.finalize(device)
    rng = np.random.default_rng(1)
    n = model.block_count
    u = 1.0e-7 * rng.standard_normal((n, 3))  # strain ~1e-4 on ~5 mm beams
    theta = 2.0e-5 * rng.standard_normal((n, 3))
    angle = np.linalg.norm(theta, axis=1, keepdims=True)
    q = np.concatenate([theta / angle * np.sin(angle / 2), np.cos(angle / 2)], axis=1)
    state = model.state()
    state.block_displacement.assign(u.astype(np.float32))
    state.block_orientation.assign(q.astype(np.float32))
    beam_loads(model, state)
    f = np.concatenate([state.block_force.numpy(), state.block_torque.numpy()], axis=1).astype(float)
    # the kernel's rotation is the float32 quaternion: use exactly that rotation vector
    R = quat_to_matrix(state.block_orientation.numpy().astype(float))
    rotvec = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    op = StiffnessOperator(lattice_from_mesh(mesh), mat.beam_modulus, mat.beam_shear_modulus, mat.shear_coefficient)
    k = op.apply(np.concatenate([u, rotvec], axis=1).reshape(-1)).reshape(n, 6)
    # linearization error ~ rotation (2e-5) and float32 chords (~1e-6 of a 5 mm beam over a 1e-7
    # stretch: 1e-4 of the force): 1e-3 of the largest load
    for part in (slice(0, 3), slice(3, 6)):
        scale = np.abs(k[:, part]).max()
        np.testing.assert_allclose(-f[:, part], k[:, part], atol=1e-3 * scale)


def test_compression_is_linear_in_the_beam_modulus(cube):
    """Check that doubling the beam modulus doubles E_macro and leaves nu_macro unchanged, and that the
    top and bottom reactions balance."""
    a = compression_test(cube, 10.0e9, 0.2)
    b = compression_test(cube, 20.0e9, 0.2)
    np.testing.assert_allclose(b.young, 2.0 * a.young, rtol=1e-6)  # CG solved to 1e-9
    np.testing.assert_allclose(b.poisson, a.poisson, rtol=1e-6)
    # equilibrium: the loads of the solution sum to zero (bottom reaction = -top reaction)
    lat = lattice_from_mesh(cube)
    op = StiffnessOperator(lat, 10.0e9, 10.0e9 / 2.4, 0.9)
    load = op.apply(a.displacement.reshape(-1)).reshape(-1, 6)
    np.testing.assert_allclose(load[:, 2].sum(), 0.0, atol=1e-9 * a.force)
    assert a.force > 0.0


def test_timoshenko_lattice_has_positive_poisson(cube):
    """Check the micro-macro relations of the tet lattice: Euler-Bernoulli-like beams (G = 5 E) make the
    tet lattice auxetic, Timoshenko beams of nu_beam = 0.2 give E_macro near 0.5 E_beam and nu near 0.2."""
    eb = compression_test(cube, 30.0e9, -0.9)
    tim = compression_test(cube, 30.0e9, 0.2)
    assert eb.poisson < 0.0
    # expected E_macro ~ 0.55 E_beam, nu ~ 0.19 (docs/physics.md, Calibration); a 6-cell cube has ~60 interior blocks, so the fit
    # carries a few percent of mesh noise: 20% on E, 0.05 on nu
    np.testing.assert_allclose(tim.young / 30.0e9, 0.55, rtol=0.2)
    np.testing.assert_allclose(tim.poisson, 0.19, atol=0.05)


def test_calibrated_lattice_has_the_target(cube, cache):
    """Check that the calibrated beam parameters give the target E and nu on the specimen, and that a
    second call comes from the cache."""
    r = calibrate_stiffness(30.0e9, 0.25, H, side=SIDE)
    check = compression_test(cube, r["beam_young"], r["beam_poisson"])
    np.testing.assert_allclose(check.young, 30.0e9, rtol=1e-6)  # linear in the beam modulus
    np.testing.assert_allclose(check.poisson, 0.25, atol=1e-3)  # the root search tolerance
    assert r["poisson_range"][0] < 0.25 < r["poisson_range"][1]
    assert list(cache.glob("calibration_stiffness_*.json"))
    again = calibrate_stiffness(60.0e9, 0.25, H, side=SIDE)
    assert again["solves"] == r["solves"]
    np.testing.assert_allclose(again["beam_young"], 2.0 * r["beam_young"], rtol=1e-12)


def test_unreachable_poisson_is_refused(cache):
    """Check that a Poisson ratio beyond the lattice's range is refused naming material.poisson."""
    with pytest.raises(GranwarpError, match=r"material\.poisson = 0\.49 is outside .* reaches \(-?0\.\d+ to 0\.\d+"):
        calibrate_stiffness(30.0e9, 0.49, H, side=SIDE)


@pytest.mark.parametrize("device", DEVICES)
def test_beam_parameters_replace_the_material_ones(device):
    """Check that beam_young, beam_poisson and beam strengths set the beams while the contact
    stiffness stays 0.1 young / h."""
    from helpers import bipyramid

    points, tets = bipyramid()

    def model(**kw):
        b = ModelBuilder(Material(contact_law="common_plane", **kw), gravity=(0.0, 0.0, 0.0))
        b.add_grains(points, tets, np.zeros(2, int))
        return b.finalize(device)

    plain = model(beam_young=30.0e9, beam_poisson=0.2)  # the material's own E and nu
    cal = model(beam_young=60.0e9, beam_poisson=1.0, beam_tensile_strength=7.0e6, beam_shear_strength=8.0e6)
    np.testing.assert_allclose(cal.beam_axial_stiffness.numpy(), 2.0 * plain.beam_axial_stiffness.numpy(), rtol=1e-6)
    # G = 60e9 / 4 = 15e9 against 30e9 / 2.4 = 12.5e9
    np.testing.assert_allclose(cal.beam_torsion_stiffness.numpy(), 1.2 * plain.beam_torsion_stiffness.numpy(), rtol=1e-6)
    np.testing.assert_allclose(cal.beam_tensile_strength.numpy(), 7.0e6)
    np.testing.assert_allclose(cal.beam_shear_strength.numpy(), 8.0e6)
    assert cal.contact_normal_stiffness == plain.contact_normal_stiffness
    assert cal.dt_critical < plain.dt_critical  # stiffer beams


def test_calibrated_without_cache_is_a_config_error(cache):
    """Check that calibrated = true with nothing cached fails with a one-line hint to calibrate."""
    from granwarp.config import validate
    from granwarp.scene import build_model

    cfg = validate({"simulation": {"duration": 1e-4}, "material": {"calibrated": True}, "grains": {"mesh_size": 0.015, "centers": [[0, 0, 0.03]]}})
    with pytest.raises(ConfigError, match="granwarp calibrate"):
        build_model(cfg, "cpu")


def test_cli_writes_a_runnable_calibrated_config(tmp_path, cache):
    """Check that 'granwarp calibrate --stiffness-only' writes a config whose beams carry the
    calibration and that it loads and builds."""
    from granwarp.cli import main
    from granwarp.config import load_config
    from granwarp.scene import build_model

    src = tmp_path / "in.toml"
    src.write_text('[simulation]\nduration = 1e-4\n[material]\npoisson = 0.22\n[grains]\ndiameter = 0.04\nmesh_size = 0.015\ncenters = [[0.0, 0.0, 0.03]]\n')
    out = tmp_path / "out.toml"
    assert main(["calibrate", str(src), "--out", str(out), "--stiffness-only", "--quiet"]) == 0
    cfg = load_config(out)
    r = calibrate_stiffness(30.0e9, 0.22, 0.015)  # cached by the CLI call
    np.testing.assert_allclose(cfg.material.beam_young, r["beam_young"], rtol=1e-12)
    model = build_model(cfg, "cpu")
    assert model.material.beam_young == cfg.material.beam_young
    assert main(["calibrate", str(tmp_path / "missing.toml"), "--quiet"]) == 2


def test_shipped_calibration_serves_an_empty_cache(cache):
    """Check that calibrated = true with an empty cache takes the beams of the shipped table
    (granwarp/calibrations.json) for the 10 mm concrete entry, and that the table's stiffness entry
    is what a fresh calibration computes."""
    import json

    from granwarp.calibration.cache import PACKAGED_CALIBRATIONS
    from granwarp.config import validate
    from granwarp.scene import build_model

    entries = json.loads(PACKAGED_CALIBRATIONS.read_text())["entries"]
    strength = next(e for e in entries if e["kind"] == "strength" and e["params"]["mesh_size"] == 0.01)
    stiffness = next(e for e in entries if e["kind"] == "stiffness" and e["params"]["mesh_size"] == 0.01)
    # the shipped strength calibrations are of brittle bonds under the common plane
    # the laws and the bond criterion of the shipped strength calibrations
    material = {"calibrated": True, "contact_law": "common_plane", "fracture_energy": 0.0, "bond_moment_factor": 1.0, "bond_friction": 0.0}
    cfg = validate({"simulation": {"duration": 1e-4}, "material": material, "grains": {"mesh_size": 0.01, "centers": [[0, 0, 0.03]]}})
    model = build_model(cfg, "cpu")
    assert not list(cache.glob("calibration_*.json"))  # nothing computed: all from the table
    assert model.material.beam_tensile_strength == strength["result"]["beam_tensile_strength"]
    np.testing.assert_allclose(model.material.beam_young, 30.0e9 / stiffness["result"]["young_ratio"], rtol=1e-12)
    fresh = calibrate_stiffness(30.0e9, 0.2, 0.01, use_cache=False)
    np.testing.assert_allclose(fresh["young_ratio"], stiffness["result"]["young_ratio"], rtol=1e-3)
    np.testing.assert_allclose(fresh["beam_poisson"], stiffness["result"]["beam_poisson"], rtol=1e-2)


@pytest.mark.parametrize("flag", [["--jobs", "0"], ["--start=-1e6"]])
def test_cli_refuses_bad_jobs_and_start(tmp_path, capsys, flag):
    """Refuse --jobs 0 and a negative --start with exit code 2 and a one-line error naming the option."""
    from granwarp.cli import main

    src = tmp_path / "in.toml"
    src.write_text('[simulation]\nduration = 1e-4\n[grains]\ndiameter = 0.04\nmesh_size = 0.015\ncenters = [[0.0, 0.0, 0.03]]\n')
    assert main(["calibrate", str(src), "--quiet", *flag]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag[0].split("=")[0] in err[0]


def test_strength_key_names_only_a_non_default_contact_law(cache):
    """Keep the strength calibrations' keys of the default contact law (the shipped ones still match)
    and give another contact law calibrations of its own."""
    entry = next(e for e in json.loads(PACKAGED_CALIBRATIONS.read_text())["entries"] if e["kind"] == "strength")
    params = entry["params"]
    material = dict(params["material"], contact_law="common_plane")
    assert strength_params(material, params["diameter"], params["mesh_size"]) == params
    assert lookup("strength", params) == entry["result"]
    other = strength_params(dict(material, contact_law="overlap_volume"), params["diameter"], params["mesh_size"])
    assert other["material"]["contact_law"] == "overlap_volume"
    assert lookup("strength", other) is None
