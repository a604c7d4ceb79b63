"""Stiffness calibration of the beams: a static virtual compression of a meshed cube.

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import geometry
from ..builder import beam_local_stiffness
from ..errors import GranwarpError
from ..mesh import TetMesh, mesh_box
from .cache import (
    DEFAULT_SIDE_CELLS,
    cache_file,
    lookup,
    stiffness_params,
    write_result,
)


# --------------------------------------------------------------------------- specimen mesh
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
    area, length, frame = geometry.beam_geometry(points, centroid, face_tets, face_vertices)
    return Lattice(centroid, face_tets, length, area, frame, geometry.tet_volume(verts))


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
    def dot(a, c):  # einsum, not BLAS: BLAS threads thrash on a few-core CPU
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


# --------------------------------------------------------------------------- stiffness inverse
#: the beam Poisson parameter searched: from nearly Euler-Bernoulli beams (G = 5 E) to soft shear
BEAM_POISSON_RANGE = (-0.9, 10.0)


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
    path, key = cache_file("stiffness", params, cache_dir)
    cached = lookup("stiffness", params, cache_dir) if use_cache else None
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
        write_result(path, key, cached)
    result = dict(cached)
    result["beam_young"] = float(young) / cached["young_ratio"]
    result["target_young"] = float(young)
    result["target_poisson"] = float(poisson)
    return result

