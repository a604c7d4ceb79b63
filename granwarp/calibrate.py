"""Calibration of the beam parameters against the material's macroscopic properties.

A bonded lattice of tetrahedral blocks is not the continuum whose ``young`` and ``poisson`` the
user gives: a tet-centroid lattice is softer than its beams (E_macro about 0.55 E_beam) and its
Poisson ratio is set by the beams' shear/bending ratio, not by ``poisson``. This module measures the
lattice and inverts it.

Stiffness (:func:`compression_test`, :func:`calibrate_stiffness`)
    A virtual uniaxial compression of a meshed cube at the user's mesh size, solved as a *static*
    linear problem: at small strain the beam network is linear, ``K d = f``, with ``K`` the
    Timoshenko elements of :func:`granwarp.builder.beam_local_stiffness` rotated into world axes
    (the same element the beam kernel applies and :func:`granwarp.builder.beam_network_lambda_max`
    assembles). The blocks with a face on the bottom are held at ``u_z = 0``, those with a face on
    the top are moved by ``u_z = -strain * side``, everything else (lateral motion of the loaded
    blocks, all rotations) is free; the three rigid modes left (two translations and the spin about
    z) are pinned at two bottom blocks (the load is self-equilibrated, so the pins carry nothing).
    Block-Jacobi preconditioned conjugate gradients on the free DOFs, matrix free, numpy only.
    ``E = sigma / eps_zz`` with ``sigma`` the top reaction over the cube's section and ``eps`` the
    least-squares displacement gradient of the interior blocks (away from the loaded and free
    faces); ``nu = -(eps_xx + eps_yy) / (2 eps_zz)``.

    Inverse: ``E_macro`` is proportional to the beam modulus at a fixed ratio ``G_beam/E_beam``
    (``K`` scales with it), and ``nu_macro`` depends on that ratio only; the ratio is written as a
    beam Poisson ratio ``G_beam = E_beam / (2 (1 + beam_poisson))`` and found by a 1D root search.
    ``beam_poisson`` is a lattice parameter, not a material's Poisson ratio: it may exceed 0.5.
    Stiffer beams in shear (``beam_poisson -> -1``, Euler-Bernoulli like) make the lattice auxetic;
    softer ones raise ``nu_macro`` up to the limit of a central-force network, where the lattice
    loses its shear rigidity. A target outside what the lattice reaches is refused with the range.

Strength (:func:`crush_sphere`, :func:`calibrate_strength`)
    A single sphere crushed between the floor and a plate moving down at constant speed
    (:meth:`granwarp.model.Control.set_wall_velocity`); the load is the plate's wall force, the run
    stops once the load has fallen below ``stop_fraction`` of its peak (the floor moves up at the
    same speed, so the grain's centre stays put). Hiramatsu & Oka (1966):
    ``sigma_t = 2.8 F / (pi d^2)``. The beam tensile strength (shear/tensile ratio kept) is found by
    a secant iteration on the mean peak over a few random orientations.

Results are cached as JSON in :func:`granwarp.mesh.default_cache_dir` keyed by everything they
depend on; ``[material] calibrated = true`` makes a run use them.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import geometry
from .builder import beam_local_stiffness
from .errors import ConfigError, GranwarpError, MeshError
from .mesh import TetMesh, default_cache_dir

#: bump when the calibration recipe changes, so stale cached results are not reused
CALIBRATION_REVISION = 2

#: default cube side in mesh sizes (the interior region then holds several blocks across)
DEFAULT_SIDE_CELLS = 8.0


# --------------------------------------------------------------------------- specimen mesh
def mesh_box(side: float, mesh_size: float, cache_dir=None) -> TetMesh:
    """Tet mesh of a cube of edge ``side`` (m) spanning ``[0, side]^3`` at ``mesh_size`` (m).

    Same gmsh recipe as :func:`granwarp.mesh.mesh_sphere` (fixed sizes, 3D Delaunay, one thread,
    fixed seed), cached as ``box_<digest>.npz`` in ``cache_dir`` (default: the mesh cache).
    """
    from . import mesh as mesh_mod

    side = float(side)
    h = float(mesh_size)
    if not (math.isfinite(side) and math.isfinite(h) and 0.0 < h < side):
        raise MeshError(f"calibration specimen: mesh_size must be positive and below the cube side (got mesh_size={mesh_size!r}, side={side!r})")
    params = {"shape": "box", "side": repr(side), "mesh_size": repr(h), "gmsh": mesh_mod._gmsh_version(), "revision": mesh_mod._MESHER_REVISION}
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    path, key = mesh_mod._cache_path(folder, "box", params)
    cached = mesh_mod._read_cache(path, key)
    if cached is not None:
        return cached
    options = {
        "General.Terminal": 0,
        "General.Verbosity": 0,
        "General.NumThreads": 1,
        "Mesh.MaxNumThreads1D": 1,
        "Mesh.MaxNumThreads2D": 1,
        "Mesh.MaxNumThreads3D": 1,
        "Mesh.RandomSeed": 1,
        "Mesh.MeshSizeMin": h,
        "Mesh.MeshSizeMax": h,
        "Mesh.MeshSizeFromCurvature": 0,
        "Mesh.Algorithm": 6,
        "Mesh.Algorithm3D": 1,
        "Mesh.Optimize": 1,
        "Mesh.ElementOrder": 1,
    }
    # in a child process, like the grains' spheres: Ctrl-C interrupts it (granwarp.mesh._gmsh_in_child)
    node_tags, coords, elem_nodes = mesh_mod._gmsh_in_child(
        "box", side, options, f"the calibration cube (side {side:g} m, mesh size {h:g} m)"
    )
    node_tags = np.asarray(node_tags, dtype=np.int64)
    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    elem = np.asarray(elem_nodes, dtype=np.int64).reshape(-1, 4)
    lookup = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
    lookup[node_tags] = np.arange(len(node_tags))
    points, tets = mesh_mod._drop_unused_points(coords, lookup[elem])
    result = TetMesh(points, geometry.orient_tets(points, tets))
    mesh_mod._write_cache(path, key, result)
    return result


# --------------------------------------------------------------------------- lattice and K
@dataclass
class Lattice:
    """The beam network of one tet mesh (float64 numpy, SI).

    ``centroid`` (N,3) m; ``beams`` (B,2) block ids; ``length`` (B,) m; ``area`` (B,) m^2 (shared
    face); ``frame`` (B,3,3) rows e1 (axis), e2, e3 -- the same construction as the builder's."""

    centroid: np.ndarray
    beams: np.ndarray
    length: np.ndarray
    area: np.ndarray
    frame: np.ndarray
    volume: np.ndarray = field(default=None)

    @property
    def block_count(self) -> int:
        return len(self.centroid)


def lattice_from_mesh(mesh: TetMesh) -> Lattice:
    """Beams between face-sharing tets of one grain, as :meth:`ModelBuilder.finalize` makes them."""
    points, tets = mesh.points, geometry.orient_tets(mesh.points, mesh.tets)
    verts = points[tets]
    centroid = geometry.tet_centroid(verts)
    face_tets, face_vertices = geometry.interior_faces(tets)
    area = geometry.triangle_area(points[face_vertices[:, 0]], points[face_vertices[:, 1]], points[face_vertices[:, 2]])
    chord = centroid[face_tets[:, 1]] - centroid[face_tets[:, 0]]
    length = np.linalg.norm(chord, axis=1)
    e1 = chord / length[:, None]
    helper = np.where(np.abs(e1[:, [0]]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e2 = np.cross(e1, helper)
    e2 /= np.linalg.norm(e2, axis=1)[:, None]
    e3 = np.cross(e1, e2)
    return Lattice(centroid, face_tets, length, area, np.stack([e1, e2, e3], axis=1), geometry.tet_volume(verts))


class StiffnessOperator:
    """Matrix-free stiffness ``K`` (6N x 6N, N/m, N, N m) of a beam network, DOFs per block
    ``(u_x, u_y, u_z, theta_x, theta_y, theta_z)``.

    ``K x`` is the load the beams resist with (the linearization of the beam kernel at the rest
    pose, where no beam is stressed, so there is no geometric stiffness)."""

    def __init__(self, lattice: Lattice, young: float, shear_modulus: float, kappa: float):
        self.n = lattice.block_count
        Kl = beam_local_stiffness(lattice.length, lattice.area, young, shear_modulus, kappa)
        T = np.zeros((len(lattice.length), 12, 12))
        for k in range(4):
            T[:, 3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = lattice.frame
        #: (B,12,12) element stiffness in world axes, T^T K T
        self.element = np.einsum("bji,bjk,bkl->bil", T, Kl, T)
        i, j = lattice.beams[:, 0], lattice.beams[:, 1]
        self.idx = np.concatenate([6 * i[:, None] + np.arange(6), 6 * j[:, None] + np.arange(6)], axis=1)  # (B,12)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``K x`` for a (6N,) vector."""
        fe = np.einsum("bij,bj->bi", self.element, x[self.idx])
        return np.bincount(self.idx.ravel(), weights=fe.ravel(), minlength=6 * self.n)

    def diagonal_blocks(self) -> np.ndarray:
        """(N,6,6) diagonal blocks of ``K`` (for the block-Jacobi preconditioner)."""
        out = np.zeros((self.n, 6, 6))
        blocks = self.idx[:, [0, 6]] // 6
        np.add.at(out, blocks[:, 0], self.element[:, :6, :6])
        np.add.at(out, blocks[:, 1], self.element[:, 6:, 6:])
        return out


def conjugate_gradient(apply, b, precondition, rtol=1e-9, max_iterations=20000):
    """Preconditioned CG for ``A x = b`` (A symmetric positive (semi)definite, consistent ``b``).

    Returns ``(x, iterations, relative residual)``; raises GranwarpError when it does not converge."""
    def dot(a, c):  # einsum, not BLAS: BLAS threads thrash on a shared few-core machine
        return float(np.einsum("i,i->", a, c))

    x = np.zeros_like(b)
    r = b.copy()
    norm_b = math.sqrt(dot(b, b))
    if norm_b == 0.0:
        return x, 0, 0.0
    z = precondition(r)
    p = z.copy()
    rz = dot(r, z)
    for it in range(1, max_iterations + 1):
        q = apply(p)
        alpha = rz / dot(p, q)
        x += alpha * p
        r -= alpha * q
        res = math.sqrt(dot(r, r)) / norm_b
        if res < rtol:
            return x, it, res
        z = precondition(r)
        rz_new = dot(r, z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    raise GranwarpError(f"the calibration solve did not converge in {max_iterations} iterations (residual {res:.2e}): the beam network is not rigid (beam_poisson too large?)")


# --------------------------------------------------------------------------- compression test
@dataclass
class CompressionResult:
    """Outcome of a virtual uniaxial compression: ``young`` (Pa) and ``poisson`` of the lattice,
    ``force`` (N) on the top face, ``strain`` (the imposed nominal one), CG ``iterations``,
    ``interior_blocks`` used for the strain fit, and the solution ``displacement`` (N,6)."""

    young: float
    poisson: float
    force: float
    strain: np.ndarray
    iterations: int
    interior_blocks: int
    displacement: np.ndarray


def compression_test(mesh: TetMesh, beam_young: float, beam_poisson: float, kappa: float = 0.9, strain: float = 1.0e-4, interior=0.2) -> CompressionResult:
    """Frictionless uniaxial compression (z) of the cube ``mesh`` (spanning ``[0, a]^3``) whose beams
    have modulus ``beam_young`` (Pa), ``G = beam_young / (2 (1 + beam_poisson))`` and Timoshenko
    ``kappa``; nominal strain ``strain`` (the result is linear in it).

    ``interior``: the fraction of the side left out at every face for the strain fit (blocks whose
    centroid lies in ``[interior a, (1 - interior) a]^3``)."""
    if not beam_young > 0.0:
        raise GranwarpError(f"beam_young must be positive (got {beam_young})")
    if not beam_poisson > -1.0:
        raise GranwarpError(f"beam_poisson must be > -1 (got {beam_poisson})")
    lat = lattice_from_mesh(mesh)
    pts = mesh.points
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    side = float(hi[2] - lo[2])
    section = float((hi[0] - lo[0]) * (hi[1] - lo[1]))
    tol = 1e-6 * side
    vz = pts[mesh.tets][:, :, 2]
    bottom = np.flatnonzero(np.sum(np.abs(vz - lo[2]) < tol, axis=1) >= 3)
    top = np.flatnonzero(np.sum(np.abs(vz - hi[2]) < tol, axis=1) >= 3)
    if len(bottom) < 2 or len(top) < 1:
        raise GranwarpError("calibration specimen has no blocks on its loaded faces: is the mesh a cube spanning [0, a]^3?")
    op = StiffnessOperator(lat, beam_young, beam_young / (2.0 * (1.0 + beam_poisson)), kappa)
    n = lat.block_count
    fixed = np.zeros(6 * n, bool)
    value = np.zeros(6 * n)
    fixed[6 * bottom + 2] = True
    fixed[6 * top + 2] = True
    value[6 * top + 2] = -strain * side
    # pin the rigid modes left: x, y translation at the bottom block nearest the centre of the
    # bottom face, and x at the bottom block farthest from it along y (stops the spin about z)
    c = lat.centroid[bottom]
    centre = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])])
    a = bottom[np.argmin(np.sum((c[:, :2] - centre) ** 2, axis=1))]
    b = bottom[np.argmax(np.abs(c[:, 1] - lat.centroid[a, 1]) - np.abs(c[:, 0] - lat.centroid[a, 0]))]
    fixed[[6 * a, 6 * a + 1, 6 * b]] = True
    free = ~fixed

    D = op.diagonal_blocks()
    Df = D.copy()
    mask = free.reshape(n, 6)
    Df *= mask[:, :, None] * mask[:, None, :]
    Df[~mask] += np.eye(6)[np.nonzero(~mask)[1]]
    Dinv = np.linalg.inv(Df)

    def apply(x):
        return free * op.apply(free * x)

    def precondition(r):
        return np.einsum("nij,nj->ni", Dinv, r.reshape(n, 6)).reshape(-1)

    rhs = -(free * op.apply(value))
    x, iterations, _ = conjugate_gradient(apply, rhs, precondition)
    d = np.where(free, x, value)
    load = op.apply(d).reshape(n, 6)
    force = float(-load[top, 2].sum())  # compressive reaction the top platen carries (N, > 0)
    sigma = -force / section

    lo_i, hi_i = lo + interior * (hi - lo), hi - interior * (hi - lo)
    inside = np.all((lat.centroid >= lo_i) & (lat.centroid <= hi_i), axis=1)
    if inside.sum() < 12:
        raise GranwarpError(f"calibration cube too coarse: {int(inside.sum())} interior blocks; use a side of at least {DEFAULT_SIDE_CELLS:g} mesh sizes")
    X = np.concatenate([lat.centroid[inside], np.ones((int(inside.sum()), 1))], axis=1)
    coef, *_ = np.linalg.lstsq(X, d.reshape(n, 6)[inside, :3], rcond=None)
    grad = coef[:3].T  # du_i/dx_j
    eps = 0.5 * (grad + grad.T)
    young = sigma / eps[2, 2]
    poisson = -(eps[0, 0] + eps[1, 1]) / (2.0 * eps[2, 2])
    return CompressionResult(float(young), float(poisson), force, eps, iterations, int(inside.sum()), d.reshape(n, 6))


# --------------------------------------------------------------------------- cache
def _gmsh_version_or_none():
    """The installed gmsh's version, or None where gmsh is absent (a GPU node meshing from the cache)."""
    from .mesh import _gmsh_version

    try:
        return _gmsh_version()
    except MeshError:
        return None


def _cache_file(kind: str, params: dict, cache_dir=None) -> tuple[Path, str]:
    params = dict(params, kind=kind, revision=CALIBRATION_REVISION, gmsh=_gmsh_version_or_none())
    key = json.dumps(params, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return folder / f"calibration_{kind}_{digest}.json", key


#: calibrations shipped with granwarp (``granwarp/calibrations.json``): the examples' materials and
#: mesh sizes, so that ``calibrated = true`` runs on a clean checkout. Each entry holds the ``kind``,
#: the ``params`` of the cache key without the gmsh version (meshes of other gmsh versions differ in
#: detail, not in statistics), the ``result`` and its ``source`` (command, device, gmsh version).
PACKAGED_CALIBRATIONS = Path(__file__).with_name("calibrations.json")


def _packaged_key(kind: str, params: dict) -> str:
    return json.dumps(dict(params, kind=kind, revision=CALIBRATION_REVISION), sort_keys=True)


def _read_packaged(kind: str, params: dict):
    """The shipped calibration for ``params`` (a dict as for :func:`_cache_file`), or None."""
    try:
        entries = json.loads(PACKAGED_CALIBRATIONS.read_text())["entries"]
    except (OSError, ValueError, KeyError):
        return None
    key = _packaged_key(kind, params)
    for entry in entries:
        if _packaged_key(entry["kind"], entry["params"]) == key:
            return entry["result"]
    return None


def _lookup(kind: str, params: dict, cache_dir=None):
    """A calibration result from the user's cache (same gmsh version), else the shipped table, else None."""
    found = _read_json(*_cache_file(kind, params, cache_dir))
    return found if found is not None else _read_packaged(kind, params)


def _read_json(path: Path, key: str):
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        warnings.warn(f"ignoring unreadable calibration cache {path} ({exc})", stacklevel=3)
        return None
    return data.get("result") if data.get("key") == key else None


def _write_json(path: Path, key: str, result: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as f:
            json.dump({"key": key, "result": result}, f, indent=1)
        os.replace(tmp, path)
    except OSError as exc:
        warnings.warn(f"could not write calibration cache {path} ({exc})", stacklevel=3)


# --------------------------------------------------------------------------- stiffness inverse
#: the beam Poisson parameter searched: from nearly Euler-Bernoulli beams (G = 5 E) to soft shear
BEAM_POISSON_RANGE = (-0.9, 10.0)


def stiffness_params(mesh_size: float, kappa: float = 0.9, side: float | None = None) -> dict:
    """The parameters a stiffness calibration depends on (besides the target Poisson ratio)."""
    side = DEFAULT_SIDE_CELLS * mesh_size if side is None else side
    return {"mesh_size": float(mesh_size), "side": float(side), "kappa": float(kappa)}


def calibrate_stiffness(young: float, poisson: float, mesh_size: float, kappa: float = 0.9, side: float | None = None, tol: float = 1.0e-3, cache_dir=None, use_cache=True, log=None) -> dict:
    """Beam parameters whose lattice has the macroscopic ``young`` (Pa) and ``poisson``.

    The specimen is a cube of ``side`` (m, default 8 mesh sizes) meshed at ``mesh_size`` (m).
    ``nu_macro(beam_poisson)`` is found to ``tol`` by regula falsi (Illinois) on ``log(1 + beam_poisson)``
    over :data:`BEAM_POISSON_RANGE`; then ``beam_young = young * E_beam / E_macro`` (exact: the
    lattice is linear in the beam modulus). Returns a dict with ``beam_young`` (Pa),
    ``beam_poisson``, ``young_ratio`` (E_macro / E_beam), ``lattice_poisson`` (nu_macro at ``beam_poisson``),
    ``poisson_range`` (what the lattice reaches), the specimen
    and the number of ``solves``. Cached as JSON (the result does not depend on ``young``).

    Raises GranwarpError naming ``material.poisson`` when the lattice cannot reach it."""
    params = dict(stiffness_params(mesh_size, kappa, side), poisson=round(float(poisson), 6), tol=float(tol))
    path, key = _cache_file("stiffness", params, cache_dir)
    cached = _lookup("stiffness", params, cache_dir) if use_cache else None
    say = log or (lambda msg: None)
    if cached is None:
        mesh = mesh_box(params["side"], mesh_size, cache_dir=cache_dir)
        probe = 1.0e9  # any modulus: the ratio E_macro / E_beam does not depend on it
        solves = []

        def nu_at(s):
            r = compression_test(mesh, probe, math.expm1(s), kappa)
            solves.append((math.expm1(s), r.young / probe, r.poisson))
            say(f"calibrate: beam_poisson {math.expm1(s):.4g} -> lattice E/E_beam {r.young / probe:.4f}, nu {r.poisson:.4f}")
            return r.poisson - poisson

        a, b = math.log1p(BEAM_POISSON_RANGE[0]), math.log1p(BEAM_POISSON_RANGE[1])
        fa, fb = nu_at(a), nu_at(b)
        reach = (fa + poisson, fb + poisson)
        if fa * fb > 0.0:
            raise GranwarpError(
                f"material.poisson = {poisson:g} is outside what this tet lattice reaches "
                f"({min(reach):.3f} to {max(reach):.3f} at mesh size {mesh_size:g} m); set material.poisson inside that range"
            )
        for _ in range(40):  # Illinois: the bracket [a, b] keeps a sign change
            s = (a * fb - b * fa) / (fb - fa)
            fs = nu_at(s)
            if abs(fs) < tol:
                break
            if fs * fb < 0.0:
                a, fa = b, fb
            else:
                fa *= 0.5
            b, fb = s, fs
        beam_poisson, ratio, nu = solves[-1]
        cached = {
            "beam_poisson": beam_poisson,
            "young_ratio": ratio,
            "lattice_poisson": nu,
            "poisson_range": [float(min(reach)), float(max(reach))],
            "side": params["side"],
            "mesh_size": float(mesh_size),
            "tets": int(mesh.tet_count),
            "solves": len(solves),
        }
        _write_json(path, key, cached)
    result = dict(cached)
    result["beam_young"] = float(young) / cached["young_ratio"]
    result["target_young"] = float(young)
    result["target_poisson"] = float(poisson)
    return result


# --------------------------------------------------------------------------- crushing
def hiramatsu_oka_strength(force: float, diameter: float) -> float:
    """Tensile strength (Pa) of a sphere of ``diameter`` (m) crushed at ``force`` (N) between two
    plates, Hiramatsu & Oka (1966): ``sigma_t = 2.8 F / (pi d^2)``."""
    return 2.8 * force / (math.pi * diameter**2)


def hiramatsu_oka_force(strength: float, diameter: float) -> float:
    """Crushing force (N) of a sphere of ``diameter`` (m) and tensile strength ``strength`` (Pa)."""
    return strength * math.pi * diameter**2 / 2.8


@dataclass
class CrushResult:
    """One crushing run: ``peak_force`` (N) on the plate, ``peak_displacement`` (m of plate travel
    at the peak), ``strength`` (Pa, Hiramatsu-Oka of the peak), the sampled ``displacement`` and
    ``force`` curves (m, N), ``broken_fraction`` at the end, ``steps``, ``dt`` (s), ``wall_seconds``
    and why it ``stopped`` ("drop": the load fell below ``stop_fraction`` of its peak, or
    "travel": the plate reached ``max_travel``). ``energy`` holds per-sample energies (J) of the
    budget (:func:`granwarp.simulation.energy_budget`): ``plate_work`` (both platens' work, booked on
    the device), ``kinetic`` (inertial), ``beam_elastic``, ``contact_elastic``, ``broken``,
    ``friction``, ``damping`` (local), ``beam_damping``, ``dashpot``, ``contact_nonconservative``,
    ``damping_reference`` and ``gravity`` (works), and the relative ``balance_error``.
    ``floor_force`` (N) is the floor's load at the same samples (equal to the plate's in
    quasi-static loading)."""

    peak_force: float
    peak_displacement: float
    strength: float
    displacement: np.ndarray
    force: np.ndarray
    broken_fraction: float
    steps: int
    dt: float
    wall_seconds: float
    stopped: str
    energy: dict = field(default_factory=dict)
    floor_force: np.ndarray = field(default=None)


#: defaults of the crushing rig (SI); see :func:`crush_sphere`
CRUSH_DEFAULTS = {
    "plate_speed": 0.25,  # m/s closing speed; halving it changed the peak by a few percent (docs/validation.md)
    "local_damping": 0.5,  # Cundall alpha
    "mass_scaling": 1.0,
    "plate_friction": 0.5,
    "stop_fraction": 0.5,
    "max_travel_fraction": 0.1,  # of the diameter
    "samples_per_mm": 4000.0,  # load samples per mm of plate travel
}


def crush_config(material: dict, diameter: float, mesh_size: float, seed: int = 0, device: str = "cpu", dt_safety: float = 0.5, **rig) -> tuple[dict, dict]:
    """The resolved run configuration of a crushing test and the rig parameters (defaults filled).

    ``material``: a ``[material]`` table (raw or resolved). The sphere (random orientation from
    ``seed``) sits on the floor ``z = z_min`` with the plate touching its top ``z = z_max``; no
    gravity (the weight is 1e-4 of the crushing load)."""
    from . import config as config_mod
    from .simulation import build_grains

    unknown = set(rig) - set(CRUSH_DEFAULTS)
    if unknown:
        raise GranwarpError(f"unknown crushing rig parameter(s) {sorted(unknown)}; known: {sorted(CRUSH_DEFAULTS)}")
    rig = {**CRUSH_DEFAULTS, **rig}
    mat = {k: v for k, v in material.items() if v is not None and k != "calibrated"}
    raw = {
        "simulation": {
            "device": device,
            "duration": 1.0,
            "gravity": [0.0, 0.0, 0.0],
            "seed": int(seed),
            "damping": float(rig["local_damping"]),
            "mass_scaling": float(rig["mass_scaling"]),
            "dt_safety": float(dt_safety),
        },
        "material": mat,
        "grains": {"shape": "sphere", "diameter": float(diameter), "mesh_size": float(mesh_size), "centers": [[0.0, 0.0, 0.0]], "orientation": "random"},
        "output": {"frames": 0},
    }
    cfg = config_mod.validate(raw)
    points = build_grains(cfg)[0]
    lo, hi = float(points[:, 2].min()), float(points[:, 2].max())
    cfg["walls"] = [
        {"point": [0.0, 0.0, lo], "normal": [0.0, 0.0, 1.0], "friction": rig["plate_friction"], "stiffness": None, "name": "floor"},
        {"point": [0.0, 0.0, hi], "normal": [0.0, 0.0, -1.0], "friction": rig["plate_friction"], "stiffness": None, "name": "plate"},
    ]
    return cfg, rig


#: diagnostics keys of a crushing's energy samples and the names :class:`CrushResult` gives them
_ENERGY_KEYS = (
    "work_walls",
    "kinetic_energy_inertial",
    "beam_energy",
    "energy_contact_elastic",
    "energy_broken",
    "energy_friction",
    "energy_damping",
    "energy_beam_damping",
    "energy_dashpot",
    "energy_contact_nonconservative",
    "work_damping_reference",
)
_ENERGY_NAMES = (
    "plate_work",
    "kinetic",
    "beam_elastic",
    "contact_elastic",
    "broken",
    "friction",
    "damping",
    "beam_damping",
    "dashpot",
    "contact_nonconservative",
    "damping_reference",
)


def crush_sphere(material: dict, diameter: float, mesh_size: float, seed: int = 0, device: str = "cpu", log=None, dt_safety: float = 0.5, **rig) -> CrushResult:
    """Crush one sphere between the floor and a plate closing at ``plate_speed`` (m/s: each moves
    at half of it, symmetrically, so the grain's rigid-body mode is not driven).

    ``material``: the ``[material]`` table; ``diameter``, ``mesh_size`` m; ``seed`` picks the
    orientation. Rig parameters (:data:`CRUSH_DEFAULTS`): ``plate_speed`` m/s, ``local_damping``
    (Cundall alpha: it acts on each block's net force, which quasi-static equilibrium keeps near
    zero, so it damps the vibrations without loading the grain), ``mass_scaling``,
    ``plate_friction``, ``stop_fraction`` (stop once the load is below this fraction of its peak,
    after at least one beam broke), ``max_travel_fraction`` (of the diameter), ``samples_per_mm``.
    """
    import time

    import warp as wp

    from .simulation import Simulation, diagnostics, energy_budget

    cfg, rig = crush_config(material, diameter, mesh_size, seed=seed, device=device, dt_safety=dt_safety, **rig)
    sim = Simulation(cfg, device=device)
    model = sim.model
    speed = float(rig["plate_speed"])
    if not speed > 0.0:
        raise GranwarpError(f"plate_speed must be positive in m/s (got {speed})")
    # both platens move, at half the speed each: the grain's centre then stays at rest, and the plate
    # never drives the grain onto the floor through its rigid-body mode (on the soft vertex
    # contacts of a faceted sphere that mode has a period of milliseconds, as long as the test)
    sim.control.set_wall_velocity(0, (0.0, 0.0, 0.5 * speed))
    sim.control.set_wall_velocity(1, (0.0, 0.0, -0.5 * speed))
    chunk = max(1, round(1.0e-3 / rig["samples_per_mm"] / (speed * sim.dt)))
    max_travel = rig["max_travel_fraction"] * diameter
    disp, force, floor, energy_rows = [], [], [], []
    peak, stopped = 0.0, "travel"
    t0 = time.perf_counter()
    last_print = t0
    while True:
        sim.advance(chunk)
        wf = sim.state.wall_force.numpy()
        f = float(wf[1][2])  # the grain pushes the plate up (+z)
        floor.append(-float(wf[0][2]))
        travel = speed * sim.time
        disp.append(travel)
        force.append(f)
        d = diagnostics(model, sim.state, sim.contacts)
        b = energy_budget(model, sim.state, sim.dt, sim.energy_reference, d)
        energy_rows.append([d[k] for k in _ENERGY_KEYS] + [b["work_gravity"], b["energy_balance_error"]])
        peak = max(peak, f)
        if d["broken_beams"] > 0 and f < rig["stop_fraction"] * peak:
            stopped = "drop"
            break
        if travel >= max_travel:
            break
        if log is not None and time.perf_counter() - last_print > 10.0:
            last_print = time.perf_counter()
            log(f"crush: travel {travel * 1e3:.4f} mm, load {f:.1f} N (peak {peak:.1f} N), broken {d['broken_beams']}, {sim.step_count} steps")
    wp.synchronize_device(model.device)
    disp = np.asarray(disp)
    force = np.asarray(force)
    k = int(np.argmax(force))
    intact = sim.state.beam_intact.numpy()
    e = np.asarray(energy_rows)
    names = _ENERGY_NAMES + ("gravity", "balance_error")
    return CrushResult(
        peak_force=float(force[k]),
        peak_displacement=float(disp[k]),
        strength=hiramatsu_oka_strength(float(force[k]), diameter),
        displacement=disp,
        force=force,
        broken_fraction=float(1.0 - intact.mean()),
        steps=sim.step_count,
        dt=sim.dt,
        wall_seconds=time.perf_counter() - t0,
        stopped=stopped,
        energy={n: e[:, c] for c, n in enumerate(names)},
        floor_force=np.asarray(floor),
    )


# --------------------------------------------------------------------------- strength inverse
_STRENGTH_KEYS = ("density", "young", "poisson", "tensile_strength", "shear_strength", "friction", "restitution", "contact_stiffness", "shear_stiffness_ratio", "beam_damping", "beam_young", "beam_poisson")


def strength_params(material: dict, diameter: float, mesh_size: float) -> dict:
    """What a strength calibration depends on: the material (its stiffness calibration included)
    and the sphere. The rig (default :data:`CRUSH_DEFAULTS`; the revision covers it) and the
    orientations used are stored with the result."""
    mat = {k: material.get(k) for k in _STRENGTH_KEYS}
    return {"material": mat, "diameter": float(diameter), "mesh_size": float(mesh_size)}


def _crush_peak(job) -> tuple[float, int, float]:
    """Worker of :func:`calibrate_strength`'s process pool: ``(peak_force N, steps, wall_seconds)``
    of one :func:`crush_sphere` given as ``(material, diameter, mesh_size, seed, device, rig)``."""
    material, diameter, mesh_size, seed, device, rig = job
    r = crush_sphere(material, diameter, mesh_size, seed=seed, device=device, **rig)
    return r.peak_force, r.steps, r.wall_seconds


def calibrate_strength(material: dict, diameter: float, mesh_size: float, orientations: int = 3, tol: float = 0.03, max_iterations: int = 4, device: str = "cpu", cache_dir=None, use_cache=True, log=None, start=None, jobs: int = 1, **rig) -> dict:
    """Beam tensile strength (Pa; the beam shear strength keeps the material's shear/tensile ratio)
    whose sphere of ``diameter`` (m) meshed at ``mesh_size`` crushes at the Hiramatsu-Oka force of
    ``material["tensile_strength"]``.

    Secant iteration on the mean peak force over ``orientations`` random orientations (seeds 0..n-1),
    started from the proportional guess (the peak is nearly linear in the beam strength at fixed
    stiffness), until the mean is within ``tol`` of the target. ``material`` should already hold the
    stiffness calibration (``beam_young``, ``beam_poisson``). Returns ``beam_tensile_strength``,
    ``beam_shear_strength``, ``target_force`` (N), ``peak_forces`` (N, per orientation, last
    iteration), ``mean_force``, ``scatter`` (std/mean), ``history`` [(beam strength, mean force)] and
    the rig. ``start``: the first beam strength tried (Pa; default the material's). ``jobs``: how
    many orientations crush at once, each in its own process (Warp's CPU device runs a process on
    one core, so on the CPU this divides the wall time by up to ``min(jobs, orientations)``; the
    results are the same as with ``jobs = 1``). Cached as JSON."""
    say = log or (lambda msg: None)
    if int(jobs) < 1:
        raise GranwarpError(f"jobs must be at least 1 (got {jobs})")
    params = strength_params(material, diameter, mesh_size)
    path, key = _cache_file("strength", params, cache_dir)
    if use_cache:
        cached = _lookup("strength", params, cache_dir)
        if cached is not None and cached.get("orientations", 0) >= orientations:
            return cached
    target = hiramatsu_oka_force(material["tensile_strength"], diameter)
    ratio = material["shear_strength"] / material["tensile_strength"]

    def mean_peak(strength):
        mat = dict(material, beam_tensile_strength=strength, beam_shear_strength=ratio * strength)
        runs = [(mat, diameter, mesh_size, seed, str(device), rig) for seed in range(orientations)]
        if int(jobs) > 1 and orientations > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            from .cli import _quiet_warp  # the children print no Warp banner or module-load lines

            with ProcessPoolExecutor(max_workers=min(int(jobs), orientations), mp_context=multiprocessing.get_context("spawn"), initializer=_quiet_warp) as pool:
                results = list(pool.map(_crush_peak, runs))
        else:
            results = map(_crush_peak, runs)
        peaks = []
        for seed, (peak, steps, wall) in enumerate(results):
            peaks.append(peak)
            say(f"calibrate: beam tensile strength {strength / 1e6:.4g} MPa, orientation {seed}: peak {peak:.1f} N "
                f"(target {target:.1f} N), {steps} steps, {wall:.0f} s")
        return float(np.mean(peaks)), peaks

    s0 = start or material.get("beam_tensile_strength") or material["tensile_strength"]
    f0, peaks = mean_peak(s0)
    history = [(s0, f0)]
    s1 = s0 * target / f0
    for _ in range(max_iterations):
        if abs(history[-1][1] / target - 1.0) < tol:
            break
        f1, peaks = mean_peak(s1)
        history.append((s1, f1))
        (sa, fa), (sb, fb) = history[-2], history[-1]
        s1 = sb + (target - fb) * (sb - sa) / (fb - fa) if fb != fa else sb * target / fb
        if not s1 > 0.0:
            s1 = sb * target / fb
    best_s, best_f = min(history, key=lambda p: abs(p[1] / target - 1.0))
    if best_s != history[-1][0]:  # report the scatter of the accepted strength
        best_f, peaks = mean_peak(best_s)
    result = {
        "beam_tensile_strength": float(best_s),
        "beam_shear_strength": float(ratio * best_s),
        "target_force": float(target),
        "mean_force": float(best_f),
        "peak_forces": [float(p) for p in peaks],
        "scatter": float(np.std(peaks) / np.mean(peaks)),
        "history": [[float(s), float(f)] for s, f in history],
        "orientations": int(orientations),
        "rig": {**CRUSH_DEFAULTS, **rig},
        "diameter": float(diameter),
        "mesh_size": float(mesh_size),
    }
    if abs(best_f / target - 1.0) >= tol:
        warnings.warn(f"strength calibration stopped {abs(best_f / target - 1.0):.1%} from the target after {len(history)} iterations", stacklevel=2)
    _write_json(path, key, result)
    return result


# --------------------------------------------------------------------------- config level
def _grain_diameter(cfg: dict) -> float:
    g = cfg["grains"]
    if g["shape"] != "sphere":
        raise ConfigError("the strength calibration crushes a sphere: it needs grains.shape = \"sphere\" (give the beam strengths by hand for mesh files)")
    return g["diameter"]


def calibrate_config(cfg: dict, strength: bool = True, orientations: int = 3, device: str | None = None, log=None, use_cache=True, jobs: int = 1, start=None, **rig) -> dict:
    """Run the stiffness (and strength) calibration for a resolved configuration; return the
    ``[material]`` table with ``beam_young``, ``beam_poisson``, ``beam_tensile_strength``,
    ``beam_shear_strength`` and ``calibrated = true`` filled in, plus a report dict under
    the key ``"report"`` (removed from the table before writing). ``jobs`` and ``start`` (Pa) go to
    :func:`calibrate_strength`."""
    mat = dict(cfg["material"])
    h = cfg["grains"]["mesh_size"]
    stiff = calibrate_stiffness(mat["young"], mat["poisson"], h, log=log, use_cache=use_cache)
    mat["beam_young"] = stiff["beam_young"]
    mat["beam_poisson"] = stiff["beam_poisson"]
    report = {"stiffness": stiff}
    if strength:
        mat["beam_tensile_strength"] = None
        mat["beam_shear_strength"] = None
        st = calibrate_strength(mat, _grain_diameter(cfg), h, orientations=orientations, device=device or cfg["simulation"]["device"], log=log, use_cache=use_cache, jobs=jobs, start=start, **rig)
        mat["beam_tensile_strength"] = st["beam_tensile_strength"]
        mat["beam_shear_strength"] = st["beam_shear_strength"]
        report["strength"] = st
    mat["calibrated"] = True
    return mat, report


def apply_calibration(material, cfg: dict) -> None:
    """Fill the beam parameters of ``material`` (a :class:`granwarp.builder.Material`) that are None
    from the calibration cache of ``cfg`` (``[material] calibrated = true``). Raises ConfigError when
    nothing is cached for this mesh and material."""
    h = cfg["grains"]["mesh_size"]
    hint = "run 'granwarp calibrate CONFIG' first (or give material.beam_young etc. explicitly)"
    if material.beam_young is None or material.beam_poisson is None:
        params = dict(stiffness_params(h, material.shear_coefficient), poisson=round(float(material.poisson), 6), tol=1.0e-3)
        found = _lookup("stiffness", params)
        if found is None:
            raise ConfigError(f"material.calibrated = true but no stiffness calibration is cached for mesh size {h:g} m and poisson {material.poisson:g}; {hint}")
        if material.beam_young is None:
            material.beam_young = material.young / found["young_ratio"]
        if material.beam_poisson is None:
            material.beam_poisson = found["beam_poisson"]
    if material.beam_tensile_strength is None or material.beam_shear_strength is None:
        m = dict(cfg["material"], beam_young=material.beam_young, beam_poisson=material.beam_poisson)
        found = _lookup("strength", strength_params(m, _grain_diameter(cfg), h))
        if found is None:
            raise ConfigError(f"material.calibrated = true but no strength calibration is cached for this material and a {cfg['grains']['diameter']:g} m sphere at mesh size {h:g} m; {hint}")
        if material.beam_tensile_strength is None:
            material.beam_tensile_strength = found["beam_tensile_strength"]
        if material.beam_shear_strength is None:
            material.beam_shear_strength = found["beam_shear_strength"]
