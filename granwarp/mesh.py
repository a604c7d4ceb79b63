"""Grain meshes: the :class:`TetMesh` container, gmsh sphere meshing with an on-disk
cache, reading meshes from files, and instancing a template mesh into many grains.

numpy only at import time; gmsh and meshio are imported inside the functions that
need them.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import subprocess
import sys
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MeshError
from .geometry import orient_tets, quat_to_matrix, tet_centroid, tet_inertia, tet_volume

__all__ = [
    "TetMesh",
    "mesh_sphere",
    "load_mesh",
    "default_cache_dir",
    "random_quaternions",
    "quat_to_matrix",
    "instance_grains",
]

# Bump when the meshing recipe in _gmsh_sphere changes, so stale caches are not reused.
_MESHER_REVISION = 1


@dataclass
class TetMesh:
    """A tetrahedral mesh: ``points`` (P, 3) float64 and positively oriented ``tets`` (T, 4) int64."""

    points: np.ndarray
    tets: np.ndarray

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        self.tets = np.ascontiguousarray(self.tets, dtype=np.int64)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"TetMesh.points must have shape (P, 3), got {self.points.shape}")
        if self.tets.ndim != 2 or self.tets.shape[1] != 4:
            raise ValueError(f"TetMesh.tets must have shape (T, 4), got {self.tets.shape}")

    @property
    def tet_count(self) -> int:
        """Number of tets T."""
        return int(self.tets.shape[0])

    @property
    def point_count(self) -> int:
        """Number of points P."""
        return int(self.points.shape[0])

    @property
    def tet_vertices(self) -> np.ndarray:
        """Vertex coordinates of every tet, (T, 4, 3)."""
        return self.points[self.tets]

    @property
    def tet_volumes(self) -> np.ndarray:
        """Signed volume of every tet, (T,) m^3 (positive for an oriented mesh)."""
        return tet_volume(self.tet_vertices)

    @property
    def volume(self) -> float:
        """Total volume (m^3)."""
        return float(self.tet_volumes.sum())

    @property
    def centroid(self) -> np.ndarray:
        """Volume-weighted centroid (3,)."""
        v = self.tet_vertices
        w = np.abs(tet_volume(v))
        return (tet_centroid(v) * w[:, None]).sum(axis=0) / w.sum()

    @property
    def bounding_radius(self) -> float:
        """Largest distance of a point from the volume-weighted centroid (m)."""
        return float(np.linalg.norm(self.points - self.centroid, axis=1).max())

    def inertia(self, density: float) -> np.ndarray:
        """Total inertia tensor (3, 3) about the volume-weighted centroid, kg m^2."""
        v = self.tet_vertices
        vol = np.abs(tet_volume(v))
        d = tet_centroid(v) - self.centroid
        mass = density * vol
        own = tet_inertia(v, density).sum(axis=0)
        shift = np.eye(3) * np.einsum("n,ni,ni->", mass, d, d) - np.einsum("n,ni,nj->ij", mass, d, d)
        return own + shift

    def centered(self) -> "TetMesh":
        """A copy translated so that the volume-weighted centroid is at the origin."""
        return TetMesh(self.points - self.centroid, self.tets.copy())


# --------------------------------------------------------------------------- helpers


def _drop_unused_points(points: np.ndarray, tets: np.ndarray):
    used = np.flatnonzero(np.bincount(tets.reshape(-1), minlength=points.shape[0]))
    if used.shape[0] == points.shape[0]:
        return points, tets
    remap = np.full(points.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.shape[0], dtype=np.int64)
    return points[used], remap[tets]


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0].strip()


def _positive_float(value, name: str) -> float:
    try:
        if isinstance(value, bool):
            raise TypeError
        x = float(value)
    except (TypeError, ValueError):
        raise MeshError(f"{name} must be a positive number (got {value!r})") from None
    if not math.isfinite(x) or x <= 0.0:
        raise MeshError(f"{name} must be a positive number (got {value!r})")
    return x


def default_cache_dir() -> Path:
    """Mesh cache folder: ``$GRANWARP_CACHE`` if set, else ``~/.cache/granwarp``."""
    env = os.environ.get("GRANWARP_CACHE")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "granwarp"


def _gmsh_version() -> str:
    try:
        from importlib.metadata import version

        return version("gmsh")
    except Exception:
        pass
    gmsh = _import_gmsh()
    return str(getattr(gmsh, "__version__", "unknown"))


def _import_gmsh():
    try:
        import gmsh  # noqa: PLC0415
    except Exception as exc:  # ImportError, or OSError when libgmsh cannot load
        raise MeshError(f"gmsh is needed to mesh grains but could not be imported ({_one_line(exc)}); "
                        "install it with 'pip install gmsh'") from None
    return gmsh


def _cache_path(cache_dir: Path, shape: str, params: dict) -> tuple[Path, str]:
    key = repr(sorted(params.items()))
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    return cache_dir / f"{shape}_{digest}.npz", key


def _read_cache(path: Path, key: str) -> TetMesh | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            return TetMesh(np.array(data["points"]), np.array(data["tets"]))
    except FileNotFoundError:
        return None
    except Exception as exc:  # corrupt or foreign file: remesh and overwrite
        warnings.warn(f"ignoring unreadable mesh cache {path} ({_one_line(exc)})", stacklevel=3)
        return None


def _find_cached(folder: Path, shape: str, params: dict) -> TetMesh | None:
    """A cached mesh whose key matches ``params`` in every entry but the gmsh version."""
    import ast

    for path in sorted(Path(folder).glob(f"{shape}_*.npz")):
        try:
            with np.load(path, allow_pickle=False) as data:
                entries = dict(ast.literal_eval(str(data["key"])))
                entries.pop("gmsh", None)
                if entries == params:
                    return TetMesh(np.array(data["points"]), np.array(data["tets"]))
        except Exception:
            continue
    return None


def _write_cache(path: Path, key: str, mesh: TetMesh) -> None:
    """Write atomically: a temporary file in the same folder, then os.replace."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            np.savez(f, key=np.array(key), points=mesh.points, tets=mesh.tets)
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        warnings.warn(f"could not write mesh cache {path} ({_one_line(exc)})", stacklevel=3)
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


# --------------------------------------------------------------------------- gmsh


#: what the child process of :func:`_gmsh_in_child` runs: ``argv[1]`` is the JSON job (shape, size,
#: gmsh options, output path, parent pid); it writes the nodes and 4-node tets to the output ``.npz``,
#: or one line on stderr and exit code 3
_GMSH_CHILD = r"""
import json, os, sys
job = json.loads(sys.argv[1])
try:  # Linux: die with the parent (PR_SET_PDEATHSIG = 1), so a killed run leaves no mesher behind
    import ctypes, signal
    ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))
except Exception:
    pass
if os.getppid() != job["parent"]:
    sys.exit(4)
import numpy as np
try:
    import gmsh
except ImportError:  # found by the parent on a path this interpreter does not search
    sys.path.append(job["gmsh_dir"])
    import gmsh
try:
    gmsh.initialize(readConfigFiles=False, interruptible=True)  # Ctrl-C at a terminal ends this process at once
except TypeError:  # a gmsh without the argument
    gmsh.initialize(readConfigFiles=False)
try:
    for name, value in job["options"].items():
        gmsh.option.setNumber(name, value)
    gmsh.model.add("granwarp")
    if job["shape"] == "sphere":
        gmsh.model.occ.addSphere(0.0, 0.0, 0.0, job["size"])
    else:
        gmsh.model.occ.addBox(0.0, 0.0, 0.0, job["size"], job["size"], job["size"])
    gmsh.model.occ.synchronize()
    gmsh.model.mesh.generate(3)
    tags, coords, _ = gmsh.model.mesh.getNodes()
    _, elems = gmsh.model.mesh.getElementsByType(4)
    np.savez(job["out"], tags=np.asarray(tags, dtype=np.int64), coords=np.asarray(coords, dtype=np.float64),
             elems=np.asarray(elems, dtype=np.int64))
except Exception as exc:
    sys.stderr.write(((str(exc).strip() or type(exc).__name__).splitlines() or [""])[0] + "\n")
    sys.exit(3)
finally:
    gmsh.finalize()
"""


def _gmsh_in_child(shape: str, size: float, options: dict, what: str):
    """Mesh a ``"sphere"`` of radius ``size`` (m, at the origin) or a ``"box"`` ``[0, size]^3`` with gmsh
    in a child Python process; returns gmsh's ``(node tags, coordinates, tet node tags)`` arrays.

    gmsh meshes in C++ and holds the interpreter, so in-process meshing could not be interrupted (a
    signal handler runs only when gmsh returns, which for a fine mesh is hours later). Here the
    caller waits on the child: Ctrl-C or SIGTERM raises at once (KeyboardInterrupt from the default
    or the CLI's handler), the child is killed, and nothing is cached; the child also dies with its
    parent (Linux) and keeps gmsh's memory out of the run's process. About 0.3 s of start-up per
    mesh, only when a mesh is not cached. Raises :class:`MeshError` naming ``what`` when gmsh fails."""
    gmsh = _import_gmsh()  # the same gmsh for the child (and the same one-line error when there is none)
    fd, out = tempfile.mkstemp(prefix="granwarp_gmsh_", suffix=".npz")
    os.close(fd)
    job = json.dumps({"shape": shape, "size": float(size), "options": options, "out": out, "parent": os.getpid(),
                      "gmsh_dir": os.path.dirname(os.path.abspath(gmsh.__file__))})
    try:
        proc = subprocess.Popen([sys.executable, "-c", _GMSH_CHILD, job], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            _, err = proc.communicate()
        except BaseException:  # KeyboardInterrupt, SystemExit: stop the mesher, then go on unwinding
            proc.kill()
            proc.wait()
            raise
        if proc.returncode != 0:
            lines = err.strip().splitlines()
            detail = lines[-1].strip() if lines else f"the gmsh process ended with code {proc.returncode}"
            raise MeshError(f"gmsh failed to mesh {what}: {detail}")
        with np.load(out, allow_pickle=False) as data:
            return data["tags"], data["coords"], data["elems"]
    finally:
        try:
            os.unlink(out)
        except OSError:
            pass


def gmsh_options(mesh_size: float) -> dict:
    """The one gmsh recipe of every mesh granwarp makes: uniform size ``mesh_size`` (m), Frontal-Delaunay
    surfaces, 3D Delaunay, optimized, linear tets, one thread and a fixed seed (reproducible)."""
    return {
        "General.Terminal": 0,
        "General.Verbosity": 0,
        "General.NumThreads": 1,
        "Mesh.MaxNumThreads1D": 1,
        "Mesh.MaxNumThreads2D": 1,
        "Mesh.MaxNumThreads3D": 1,
        "Mesh.RandomSeed": 1,
        "Mesh.MeshSizeMin": mesh_size,
        "Mesh.MeshSizeMax": mesh_size,
        "Mesh.MeshSizeFactor": 1.0,
        "Mesh.MeshSizeFromCurvature": 0,
        "Mesh.MeshSizeFromPoints": 1,
        "Mesh.MeshSizeExtendFromBoundary": 1,
        "Mesh.Algorithm": 6,  # Frontal-Delaunay surfaces
        "Mesh.Algorithm3D": 1,  # Delaunay
        "Mesh.Optimize": 1,
        "Mesh.ElementOrder": 1,
    }


def _gmsh_mesh(shape: str, size: float, mesh_size: float, what: str) -> TetMesh:
    """Mesh ``shape`` ("sphere" of radius ``size`` or "box" of side ``size``, m) with :func:`gmsh_options`
    in a child process (:func:`_gmsh_in_child`: Ctrl-C interrupts it); ``what`` names it in errors."""
    node_tags, coords, elem_nodes = _gmsh_in_child(shape, size, gmsh_options(mesh_size), what)
    node_tags = np.asarray(node_tags, dtype=np.int64)
    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    elem_nodes = np.asarray(elem_nodes, dtype=np.int64).reshape(-1, 4)
    if elem_nodes.shape[0] == 0:
        raise MeshError(f"gmsh produced no tetrahedra for {what}")
    lookup = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
    lookup[node_tags] = np.arange(node_tags.shape[0], dtype=np.int64)
    tets = lookup[elem_nodes]
    if (tets < 0).any():
        raise MeshError("gmsh returned tetrahedra that reference unknown nodes")
    points, tets = _drop_unused_points(coords, tets)
    return TetMesh(points, orient_tets(points, tets))


def _gmsh_sphere(radius: float, mesh_size: float) -> TetMesh:
    """Mesh a solid sphere of ``radius`` (m) with gmsh (:func:`_gmsh_mesh`)."""
    return _gmsh_mesh("sphere", radius, mesh_size, f"a sphere of radius {radius:g} m at mesh size {mesh_size:g} m")


def mesh_box(side: float, mesh_size: float, cache_dir=None) -> TetMesh:
    """Tet mesh of a cube of edge ``side`` (m) spanning ``[0, side]^3`` at ``mesh_size`` (m): the
    calibration specimen. Same recipe as :func:`mesh_sphere` (:func:`gmsh_options`), cached as
    ``box_<digest>.npz`` in ``cache_dir`` (default: the mesh cache)."""
    side = float(side)
    h = float(mesh_size)
    if not (math.isfinite(side) and math.isfinite(h) and 0.0 < h < side):
        raise MeshError(f"calibration specimen: mesh_size must be positive and below the cube side (got mesh_size={mesh_size!r}, side={side!r})")
    params = {"shape": "box", "side": repr(side), "mesh_size": repr(h), "revision": _MESHER_REVISION}
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return _cached_mesh(folder, "box", params, lambda: _gmsh_mesh("box", side, h, f"the calibration cube (side {side:g} m, mesh size {h:g} m)"))


def _cached_mesh(folder: Path, shape: str, params: dict, mesh) -> TetMesh:
    """The mesh of ``params`` (the recipe, without the gmsh version) from the cache in ``folder``,
    else ``mesh()`` (gmsh), cached; without gmsh here (e.g. a GPU node) a mesh cached elsewhere by
    any gmsh version will do."""
    params = dict(params)
    try:
        params["gmsh"] = _gmsh_version()
    except MeshError:
        found = _find_cached(folder, shape, params)
        if found is not None:
            return found
        raise
    path, key = _cache_path(folder, shape, params)
    cached = _read_cache(path, key)
    if cached is not None:
        return cached
    result = mesh()
    _write_cache(path, key, result)
    return result


def mesh_sphere(diameter: float, mesh_size: float, cache_dir=None) -> TetMesh:
    """Tet mesh of a solid sphere of ``diameter`` (m) centred at the origin.

    Meshed by gmsh (OpenCASCADE sphere, ``Mesh.MeshSizeMin = Mesh.MeshSizeMax =
    mesh_size`` used as given, no internal scaling; 3D Delaunay; one thread and a
    fixed random seed, so the result is deterministic for one gmsh version).

    The result is cached as an ``.npz`` keyed by (shape, diameter, mesh_size, gmsh
    version, meshing recipe revision) in ``cache_dir``, else ``$GRANWARP_CACHE``,
    else ``~/.cache/granwarp``; the cache is written atomically (temporary file +
    ``os.replace``). A cache that cannot be written only gives a warning.

    Raises :class:`~granwarp.errors.MeshError` for non-positive sizes,
    ``mesh_size >= diameter``, or when gmsh fails.
    """
    d = _positive_float(diameter, "grains.diameter")
    try:
        h = _positive_float(mesh_size, "grains.mesh_size")
    except MeshError:
        h = None
    if h is None or h >= d:
        raise MeshError(
            "grains.mesh_size must be positive and below grains.diameter "
            f"(got mesh_size={mesh_size!r}, diameter={diameter!r})"
        )

    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    params = {"shape": "sphere", "diameter": repr(d), "mesh_size": repr(h), "revision": _MESHER_REVISION}
    return _cached_mesh(folder, "sphere", params, lambda: _gmsh_sphere(0.5 * d, h))


# --------------------------------------------------------------------------- files


def load_mesh(path) -> TetMesh:
    """Read a tet mesh from any file meshio can read (``.msh``, ``.vtu``, ``.vtk``, ...).

    All ``tetra`` cell blocks are used (``tetra10`` blocks contribute their corner
    nodes). Tets are reoriented to positive volume and unused points are dropped.
    Raises :class:`~granwarp.errors.MeshError` naming the path when the file is
    missing, unreadable, has no tetra cells or has degenerate tets.
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise MeshError(f"grain mesh file {p!r} does not exist")
    try:
        import meshio  # noqa: PLC0415
    except Exception as exc:
        raise MeshError(f"meshio is needed to read {p!r} but could not be imported ({_one_line(exc)})") from None
    # meshio prints its own complaints and may even call sys.exit(1) on unreadable
    # files; capture both and turn them into one MeshError line.
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            m = meshio.read(p)
    except (Exception, SystemExit) as exc:
        detail = _one_line(exc) if isinstance(exc, Exception) else ""
        if not detail or detail == "1":
            text = " ".join(captured.getvalue().split()).removeprefix("Error: ")
            detail = text[:300] if text else "meshio could not parse it"
        raise MeshError(f"could not read grain mesh {p!r}: {detail}") from None
    blocks = [np.asarray(c.data)[:, :4] for c in m.cells if c.type in ("tetra", "tetra10")]
    if not blocks or sum(b.shape[0] for b in blocks) == 0:
        found = sorted({c.type for c in m.cells}) or ["none"]
        raise MeshError(f"grain mesh {p!r} has no tetra cells (found: {', '.join(found)})")
    points = np.asarray(m.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise MeshError(f"grain mesh {p!r} must have 3D points (got shape {points.shape})")
    tets = np.concatenate(blocks).astype(np.int64)
    if tets.min() < 0 or tets.max() >= points.shape[0]:
        raise MeshError(f"grain mesh {p!r} has tetra cells referencing missing points")
    points, tets = _drop_unused_points(points, tets)
    try:
        tets = orient_tets(points, tets)
    except MeshError as exc:
        raise MeshError(f"grain mesh {p!r}: {exc}") from None
    return TetMesh(points, tets)


# --------------------------------------------------------------------------- instancing


def random_quaternions(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniformly random unit quaternions, (n, 4) float64 in Warp's (x, y, z, w) order.

    Shoemake's method (Graphics Gems III, 1992): with u1, u2, u3 ~ U[0, 1),
    ``(sqrt(1-u1) sin 2pi u2, sqrt(1-u1) cos 2pi u2, sqrt(u1) sin 2pi u3, sqrt(u1) cos 2pi u3)``.
    """
    n = int(n)
    if n < 0:
        raise ValueError(f"n must be non-negative, got {n}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    u = rng.random((n, 3))
    a = np.sqrt(1.0 - u[:, 0])
    b = np.sqrt(u[:, 0])
    t2 = 2.0 * np.pi * u[:, 1]
    t3 = 2.0 * np.pi * u[:, 2]
    return np.stack([a * np.sin(t2), a * np.cos(t2), b * np.sin(t3), b * np.cos(t3)], axis=1)


def matrix_to_quat(r) -> np.ndarray:
    """Unit (x, y, z, w) quaternions of rotation matrices: (..., 3, 3) -> (..., 4), the inverse of
    :func:`quat_to_matrix` (Shepperd's method: the largest of ``w, x, y, z`` is taken from the
    diagonal, so no branch divides by a small number). The sign is fixed by ``w >= 0``."""
    r = np.asarray(r, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {r.shape}")
    m = r.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    # 4 q_k^2 - 1 for k = w, x, y, z from the diagonal; take the largest
    cand = np.stack([tr, 2.0 * m[:, 0, 0] - tr, 2.0 * m[:, 1, 1] - tr, 2.0 * m[:, 2, 2] - tr], axis=1)
    k = np.argmax(cand, axis=1)
    big = 0.5 * np.sqrt(1.0 + cand[np.arange(len(m)), k])
    inv = 0.25 / big
    q = np.empty((len(m), 4))
    w_pair = (m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1])  # 4 w (x, y, z)
    xy, xz, yz = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]  # 4 xy, 4 xz, 4 yz
    rows = {
        0: (w_pair[0] * inv, w_pair[1] * inv, w_pair[2] * inv, big),
        1: (big, xy * inv, xz * inv, w_pair[0] * inv),
        2: (xy * inv, big, yz * inv, w_pair[1] * inv),
        3: (xz * inv, yz * inv, big, w_pair[2] * inv),
    }
    for kk, comps in rows.items():
        sel = k == kk
        q[sel] = np.stack(comps, axis=1)[sel]
    q /= np.linalg.norm(q, axis=1)[:, None]
    q[q[:, 3] < 0.0] *= -1.0
    return q.reshape(r.shape[:-2] + (4,))


def instance_grains(template: TetMesh, centers, scales, quats):
    """Copies of ``template`` placed as G grains.

    For grain g the points are ``centers[g] + scales[g] * R(quats[g]) @ p`` for the
    points ``p`` of ``template.centered()``, and its tets are the template's offset
    by ``g * P``. ``scales`` is the ratio of each grain's diameter to the
    template's. Returns ``(points (G*P, 3) float64, tets (G*T, 4) int64,
    tet_grain (G*T,) int64)``; all grains' tets stay positively oriented for
    positive scales.
    """
    base = template.centered()
    P, T = base.point_count, base.tet_count
    centers = np.asarray(centers, dtype=np.float64)
    if centers.ndim != 2 or centers.shape[1] != 3:
        raise ValueError(f"centers must have shape (G, 3), got {centers.shape}")
    G = centers.shape[0]
    scales = np.broadcast_to(np.asarray(scales, dtype=np.float64), (G,))
    if np.any(~np.isfinite(scales)) or np.any(scales <= 0.0):
        raise ValueError("grain scales must be positive and finite")
    quats = np.asarray(quats, dtype=np.float64)
    if quats.shape != (G, 4):
        raise ValueError(f"quats must have shape ({G}, 4), got {quats.shape}")
    rot = quat_to_matrix(quats) * scales[:, None, None]
    points = centers[:, None, :] + np.einsum("gij,pj->gpi", rot, base.points)
    offsets = np.arange(G, dtype=np.int64) * np.int64(P)
    tets = base.tets[None, :, :] + offsets[:, None, None]
    tet_grain = np.repeat(np.arange(G, dtype=np.int64), T)
    return points.reshape(G * P, 3), tets.reshape(G * T, 4), tet_grain
