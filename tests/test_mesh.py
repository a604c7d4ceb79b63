"""Tests for granwarp.mesh: gmsh sphere meshing and caching, mesh files, grain instancing."""

import sys
import threading
import warnings

import numpy as np
import pytest

from granwarp.errors import MeshError
from granwarp.geometry import boundary_faces, interior_faces, tet_volume, triangle_area
from granwarp.mesh import (
    TetMesh,
    instance_grains,
    load_mesh,
    mesh_box,
    mesh_sphere,
    quat_to_matrix,
    random_quaternions,
)


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    """A unit-diameter sphere meshed at size 0.08 (a few thousand tets)."""
    return mesh_sphere(1.0, 0.08, cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture
def small_mesh():
    """Two tets sharing a face, with an unused point and one inverted tet."""
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [9, 9, 9]])
    tets = np.array([[0, 1, 2, 3], [0, 1, 2, 4]])  # the second is inverted
    return pts, tets


def test_sphere_mesh_is_oriented_and_centred(sphere):
    """Check that the sphere mesh has positive tets, no unused points and sits at the origin."""
    assert isinstance(sphere, TetMesh)
    assert sphere.points.dtype == np.float64 and sphere.tets.dtype == np.int64
    assert 1000 < sphere.tet_count < 50000
    assert np.all(sphere.tet_volumes > 0)
    assert np.unique(sphere.tets).shape[0] == sphere.point_count
    np.testing.assert_allclose(sphere.centroid, 0.0, atol=1e-3)
    assert np.linalg.norm(sphere.points, axis=1).max() <= 0.5 + 1e-9
    assert sphere.bounding_radius == pytest.approx(0.5, rel=1e-2)


def test_sphere_volume_and_inertia(sphere):
    """Check the meshed sphere's volume and its inertia against (2/5) m r^2."""
    V = sphere.volume
    assert V == pytest.approx(np.pi / 6, rel=0.03)
    rho = 2500.0
    r = (3 * V / (4 * np.pi)) ** (1 / 3)
    expected = 0.4 * rho * V * r**2
    inertia = sphere.inertia(rho)
    np.testing.assert_allclose(np.diag(inertia), expected, rtol=0.005)  # 2% asked; ~0.03% seen
    assert np.abs(inertia - np.diag(np.diag(inertia))).max() < 0.01 * expected


def test_sphere_faces_count_and_surface_area(sphere):
    """Check that 4T = 2 F_interior + F_boundary and the boundary area is close to pi d^2."""
    face_tets, face_vertices = interior_faces(sphere.tets)
    bfaces = boundary_faces(sphere.tets)
    assert 4 * sphere.tet_count == 2 * face_tets.shape[0] + bfaces.shape[0]
    assert np.all(face_tets[:, 0] < face_tets[:, 1])
    p = sphere.points
    area = triangle_area(p[bfaces[:, 0]], p[bfaces[:, 1]], p[bfaces[:, 2]]).sum()
    assert area == pytest.approx(np.pi * 1.0**2, rel=0.03)
    # boundary vertices lie on the sphere surface
    np.testing.assert_allclose(np.linalg.norm(p[np.unique(bfaces)], axis=1), 0.5, rtol=1e-6)


def test_grain_size_sphere_has_about_a_thousand_tets(tmp_path):
    """Check that a 40 mm sphere at mesh size 5 mm has on the order of 1000 tets."""
    mesh = mesh_sphere(0.04, 0.005, cache_dir=tmp_path)
    assert 500 < mesh.tet_count < 3000
    assert mesh.volume == pytest.approx(np.pi / 6 * 0.04**3, rel=0.05)


def test_meshing_is_deterministic(tmp_path):
    """Check that meshing twice without the cache gives identical arrays."""
    a = mesh_sphere(0.04, 0.006, cache_dir=tmp_path / "a")
    b = mesh_sphere(0.04, 0.006, cache_dir=tmp_path / "b")
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.tets, b.tets)


def test_second_call_reads_cache_without_gmsh(tmp_path, monkeypatch):
    """Check that a second call is served from the npz cache even when gmsh cannot be imported."""
    first = mesh_sphere(0.04, 0.006, cache_dir=tmp_path)
    files = list(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"
    monkeypatch.setitem(sys.modules, "gmsh", None)  # any `import gmsh` now fails
    second = mesh_sphere(0.04, 0.006, cache_dir=tmp_path)
    np.testing.assert_array_equal(first.points, second.points)
    np.testing.assert_array_equal(first.tets, second.tets)
    # a different size is not in the cache, so it needs gmsh
    with pytest.raises(MeshError, match="gmsh"):
        mesh_sphere(0.04, 0.007, cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == files  # no temporary files left behind


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_a_node_without_gmsh_takes_a_mesh_cached_by_any_gmsh_version(tmp_path, monkeypatch, shape):
    """Check that where gmsh is not installed at all (no version to key on, as on a GPU node) a sphere
    and a calibration cube come from a cache written elsewhere, and a mesh not cached names gmsh."""
    make = (lambda h: mesh_sphere(0.04, h, cache_dir=tmp_path)) if shape == "sphere" else (lambda h: mesh_box(0.02, h, cache_dir=tmp_path))
    first = make(0.008)

    def no_gmsh():
        raise MeshError("gmsh is needed to mesh grains but could not be imported")

    monkeypatch.setattr("granwarp.mesh._gmsh_version", no_gmsh)
    second = make(0.008)
    np.testing.assert_array_equal(first.points, second.points)
    np.testing.assert_array_equal(first.tets, second.tets)
    with pytest.raises(MeshError, match="gmsh"):
        make(0.009)


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    """Check that GRANWARP_CACHE chooses the cache folder when cache_dir is not given."""
    monkeypatch.setenv("GRANWARP_CACHE", str(tmp_path / "envcache"))
    mesh_sphere(0.04, 0.008)
    assert len(list((tmp_path / "envcache").glob("*.npz"))) == 1


def test_corrupt_cache_is_replaced(tmp_path):
    """Check that an unreadable cache file is ignored with a warning and rewritten."""
    good = mesh_sphere(0.04, 0.008, cache_dir=tmp_path)
    (path,) = tmp_path.glob("*.npz")
    path.write_bytes(b"not an npz file")
    with pytest.warns(UserWarning, match="cache"):
        again = mesh_sphere(0.04, 0.008, cache_dir=tmp_path)
    np.testing.assert_array_equal(good.tets, again.tets)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh_sphere(0.04, 0.008, cache_dir=tmp_path)


def test_mesh_sphere_works_outside_main_thread(tmp_path):
    """Check that gmsh meshing runs in a worker thread."""
    out = {}

    def work():
        try:
            out["mesh"] = mesh_sphere(0.04, 0.009, cache_dir=tmp_path)
        except BaseException as exc:  # pragma: no cover - reported below
            out["error"] = exc

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert "error" not in out, out.get("error")
    assert out["mesh"].tet_count > 0


def test_mesh_sphere_leaves_callers_gmsh_session_open(tmp_path):
    """Check that meshing inside an already initialized gmsh session does not finalize it."""
    gmsh = pytest.importorskip("gmsh")
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", 123.0)
        mesh = mesh_sphere(0.04, 0.009, cache_dir=tmp_path)
        assert mesh.tet_count > 0
        assert gmsh.isInitialized()
        assert gmsh.option.getNumber("Mesh.MeshSizeMax") == 123.0
    finally:
        gmsh.finalize()


@pytest.mark.parametrize(
    "diameter, mesh_size, field",
    [
        (0.0, 0.005, "grains.diameter"),
        (-0.04, 0.005, "grains.diameter"),
        (float("nan"), 0.005, "grains.diameter"),
        ("big", 0.005, "grains.diameter"),
        (0.04, 0.0, "grains.mesh_size"),
        (0.04, -1.0, "grains.mesh_size"),
        (0.04, 0.05, "grains.mesh_size"),
        (0.04, 0.04, "grains.mesh_size"),
    ],
)
def test_bad_sphere_parameters_raise(tmp_path, diameter, mesh_size, field):
    """Check that invalid sphere sizes raise a one-line MeshError naming the field."""
    with pytest.raises(MeshError, match=field) as info:
        mesh_sphere(diameter, mesh_size, cache_dir=tmp_path)
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", [".vtu", ".msh"])
def test_load_mesh_round_trip(tmp_path, small_mesh, suffix):
    """Check that a mesh written by meshio reads back oriented and without unused points."""
    meshio = pytest.importorskip("meshio")
    pts, tets = small_mesh
    path = tmp_path / f"grain{suffix}"
    fmt = {"file_format": "gmsh22", "binary": False} if suffix == ".msh" else {}
    meshio.write(str(path), meshio.Mesh(pts, [("tetra", tets)]), **fmt)
    mesh = load_mesh(path)
    assert mesh.point_count == 5 and mesh.tet_count == 2
    np.testing.assert_allclose(mesh.points, pts[:5])
    np.testing.assert_array_equal(np.sort(mesh.tets, axis=1), np.sort(tets, axis=1))
    assert np.all(mesh.tet_volumes > 0)
    assert mesh.volume == pytest.approx(1 / 3)


def test_load_mesh_reads_gmsh_output(tmp_path):
    """Check that load_mesh reads a .msh file written by gmsh itself."""
    gmsh = pytest.importorskip("gmsh")
    path = tmp_path / "box.msh"
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.addBox(0, 0, 0, 1, 2, 3)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.5)
        gmsh.model.mesh.generate(3)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    mesh = load_mesh(path)
    assert mesh.volume == pytest.approx(6.0, rel=1e-9)
    assert np.all(mesh.tet_volumes > 0)


def test_load_mesh_missing_file(tmp_path):
    """Check that a missing mesh file raises MeshError naming the path."""
    path = tmp_path / "nope.msh"
    with pytest.raises(MeshError, match="nope.msh"):
        load_mesh(path)


def test_load_mesh_without_tetra_cells(tmp_path):
    """Check that a surface-only mesh file raises MeshError naming the path."""
    meshio = pytest.importorskip("meshio")
    path = tmp_path / "surface.vtu"
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    meshio.write(str(path), meshio.Mesh(pts, [("triangle", np.array([[0, 1, 2]]))]))
    with pytest.raises(MeshError, match=r"surface\.vtu.*no tetra"):
        load_mesh(path)


def test_load_mesh_unreadable_file(tmp_path):
    """Check that a garbage file raises a one-line MeshError naming the path."""
    path = tmp_path / "junk.vtu"
    path.write_text("this is not a mesh\n")
    with pytest.raises(MeshError, match="junk.vtu") as info:
        load_mesh(path)
    assert "\n" not in str(info.value)


def test_centered_moves_centroid_to_origin(small_mesh):
    """Check that centered() translates the volume-weighted centroid to the origin and copies."""
    pts, tets = small_mesh
    mesh = TetMesh(pts[:5] + 3.0, np.array([[0, 1, 2, 3], [0, 2, 1, 4]]))
    c = mesh.centered()
    np.testing.assert_allclose(c.centroid, 0.0, atol=1e-14)
    np.testing.assert_allclose(c.points, mesh.points - mesh.centroid)
    assert c.volume == pytest.approx(mesh.volume)
    c.tets[0, 0] = 99
    assert mesh.tets[0, 0] == 0


def test_random_quaternions_unit_and_reproducible():
    """Check that random quaternions are unit, seed-reproducible and roughly uniform."""
    q = random_quaternions(20000, np.random.default_rng(5))
    assert q.shape == (20000, 4) and q.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=1e-14)
    np.testing.assert_array_equal(q[:10], random_quaternions(10, np.random.default_rng(5))[:10])
    assert not np.array_equal(q[:10], random_quaternions(10, np.random.default_rng(6)))
    # uniform rotations: E[q q^T] = I/4 and E[R] = 0
    np.testing.assert_allclose(q.T @ q / len(q), np.eye(4) / 4, atol=0.01)
    np.testing.assert_allclose(quat_to_matrix(q).mean(axis=0), 0.0, atol=0.02)


def test_quat_to_matrix_conventions():
    """Check quat_to_matrix on a known rotation and that it returns proper rotations."""
    s = np.sqrt(0.5)
    Rz = quat_to_matrix(np.array([[0.0, 0.0, s, s]]))[0]  # +90 degrees about z, (x, y, z, w)
    np.testing.assert_allclose(Rz @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(np.array([0.0, 0, 0, 1])), np.eye(3))
    R = quat_to_matrix(random_quaternions(100, np.random.default_rng(7)))
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=1e-13)
    # q and -q give the same rotation
    q = random_quaternions(3, np.random.default_rng(8))
    np.testing.assert_allclose(quat_to_matrix(-q), quat_to_matrix(q), atol=1e-15)


def test_instance_grains_places_scaled_rotated_copies(sphere):
    """Check that instanced grains keep volume times scale^3, sit at their centres and rotate the inertia."""
    rng = np.random.default_rng(9)
    G = 5
    centers = rng.normal(size=(G, 3)) * 10
    scales = rng.uniform(0.5, 2.0, G)
    quats = random_quaternions(G, rng)
    points, tets, tet_grain = instance_grains(sphere, centers, scales, quats)
    P, T = sphere.point_count, sphere.tet_count
    assert points.shape == (G * P, 3) and tets.shape == (G * T, 4) and tet_grain.shape == (G * T,)
    assert tets.dtype == np.int64 and tet_grain.dtype == np.int64
    np.testing.assert_array_equal(tet_grain, np.repeat(np.arange(G), T))
    np.testing.assert_array_equal(tets[T:2 * T], sphere.tets + P)
    vol = tet_volume(points[tets])
    assert np.all(vol > 0)
    base_inertia = sphere.inertia(1.0)
    R = quat_to_matrix(quats)
    for g in range(G):
        grain = TetMesh(points[g * P:(g + 1) * P], tets[g * T:(g + 1) * T] - g * P)
        assert grain.volume == pytest.approx(sphere.volume * scales[g] ** 3, rel=1e-12)
        np.testing.assert_allclose(grain.centroid, centers[g], atol=1e-12 * 10)
        np.testing.assert_allclose(
            grain.inertia(1.0), scales[g] ** 5 * R[g] @ base_inertia @ R[g].T, rtol=1e-9, atol=1e-12
        )


def test_matrix_to_quat_inverts_quat_to_matrix():
    """Check that matrix_to_quat recovers the rotation of random and half-turn quaternions (the
    half turns have w = 0, where a trace-only formula divides by zero)."""
    from granwarp.mesh import matrix_to_quat, quat_to_matrix, random_quaternions

    q = np.concatenate([random_quaternions(2000, np.random.default_rng(3)), np.eye(4), [[0.6, 0.8, 0.0, 0.0]]])
    p = matrix_to_quat(quat_to_matrix(q))
    np.testing.assert_allclose(quat_to_matrix(p), quat_to_matrix(q), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1.0, rtol=1e-14)
    assert np.all(p[:, 3] >= 0.0)
