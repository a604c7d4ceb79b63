"""Checks of a scene before it runs: the model's size before anything is meshed, and where the meshed,
oriented grains start.

Block budget
    :func:`check_block_budget` estimates the number of blocks (tets) from the configuration alone
    (:func:`estimate_blocks`: no gmsh call, no deposit) and refuses a run above
    ``simulation.max_blocks`` (``"auto"``: what the free memory holds, :func:`default_max_blocks`).

Starting overlaps
    :func:`check_scene` refuses a scene whose grains, as meshed, oriented (and settled, with
    ``grains.settle``), start deeper than a tolerance in a wall or in each other. The tolerance
    (:func:`overlap_tolerances`) is the larger of ``OVERLAP_TOLERANCE`` = 2e-3 of the largest grain
    size (twice the largest vertex radius: the diameter for spheres) and ``OVERLAP_MESH_TOLERANCE`` =
    2% of the mesh size (the median edge of the grains' surfaces: ``grains.mesh_size`` for spheres):
    the round-off of centres given by hand, and spheres placed by their nominal radii, whose meshes
    are faceted by up to ``r (1 - cos(h / 2r))``. With a ``[packing]`` deposit it is at least 1.01
    times what the deposit's spring left pressed into the walls (``max_wall_overlap``) and into the
    grains (``max_grain_overlap``), which reaches 2-3e-3 d at the bottom of a deep bed.

    Walls are half-spaces: a wall's depth is the distance of a grain's deepest vertex behind its
    plane, exact (a grain entirely behind a wall counts its whole depth). Grain pairs come from the
    grains' bounding spheres (a hash grid: no loop over pairs of grains; 1000 grains in a fraction of
    a second). A pair's depth is the larger of the overlap of the balls inside the two meshes
    (``rho_a + rho_b - |c_a - c_b|``, ``rho`` the centroid's distance from the surface) and the
    deepest distance of one grain's surface vertex inside the other's surface (winding number and
    point-triangle distance, vectorized over the candidate pairs and their vertices). A vertex leads
    once an overlap is deeper than about a facet's depth ``r (1 - cos(h / 2r))``; an edge crossing an
    edge with no vertex inside is not seen.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import warp as wp

from .errors import ConfigError
from .geometry import boundary_faces, neighbour_pairs, quat_to_matrix
from .mesh import load_mesh

#: starting overlaps (m) below this fraction of the largest grain size are accepted
OVERLAP_TOLERANCE = 2.0e-3
#: ... or below this fraction of the mesh size (the median surface edge of the grains)
OVERLAP_MESH_TOLERANCE = 0.02

#: tets of a gmsh sphere (the recipe of :func:`granwarp.mesh.mesh_sphere`) over the volume of a sphere in
#: regular tets of edge ``mesh_size``: ``a + b / x`` with ``x = diameter / mesh_size``. Least squares on the
#: gmsh 4.15.2 counts of a 0.04 m sphere at x = 6, 8, 10, 12, 16, 20, 24, 32, 48, 64, 80 (672, 1456, 2674,
#: 4487, 10615, 20155, 33662, 80250, 261644, 613412, 1198499 tets; other diameters at the same x agree
#: to 3%): within 2.4% of every one of them, 14% low at x = 4 (256 tets)
SPHERE_TET_FILL = (0.51, 1.06)

#: bytes of host memory per block of a run on the cpu device (the peak RSS of a Simulation of 1.7e5
#: blocks, model and contacts included: 2.6 kB/block with the fixed part, 1.6 kB/block marginal),
#: with room for the build's temporaries and the outputs
HOST_BYTES_PER_BLOCK = 4000

#: bytes of GPU memory per block (1,500-3,500 B/block measured on the H100, see docs/performance.md)
DEVICE_BYTES_PER_BLOCK = 3500


# --------------------------------------------------------------------------- block budget


def estimate_sphere_tets(diameter: float, mesh_size: float) -> float:
    """Expected tet count of a gmsh sphere of ``diameter`` at ``mesh_size`` (m), see :data:`SPHERE_TET_FILL`."""
    x = diameter / mesh_size
    a, b = SPHERE_TET_FILL
    regular = mesh_size**3 / (6.0 * math.sqrt(2.0))
    return (a + b / x) * (math.pi / 6.0 * diameter**3) / regular


def estimate_blocks(cfg: dict) -> tuple[int, str]:
    """Blocks (tets) a resolved configuration will have, before anything is meshed or deposited:
    spheres by :func:`estimate_sphere_tets` times their count per diameter, a ``grains.mesh_file`` by
    its own tet count times the grains. Returns ``(blocks, how)`` with ``how`` naming the keys."""
    g, pk = cfg.grains, cfg.packing
    if g.shape != "sphere":
        per = load_mesh(g.mesh_file).tet_count
        n = len(g.centers)
        return per * n, f"{n} grains of {per} tets (grains.mesh_file)"
    if pk is None:
        diameters = np.full(len(g.centers), g.diameter)
    else:
        d = pk.diameters if pk.diameters is not None else g.diameter
        diameters = np.resize(np.atleast_1d(np.asarray(d, dtype=np.float64)), pk.count)
    values, counts = np.unique(diameters, return_counts=True)
    per = [estimate_sphere_tets(float(d), g.mesh_size) for d in values]
    total = round(float(sum(n * t for n, t in zip(counts, per))))
    parts = ", ".join(f"{n} x {t:.4g} tets of d = {d:g} m" for n, t, d in zip(counts, per, values))
    return total, f"grains.mesh_size = {g.mesh_size:g} m: {parts}"


def _available_host_memory() -> int | None:
    """Bytes of host memory available to a new allocation (Linux MemAvailable, else free pages), or None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


#: the budget when no memory figure can be read: 2e7 blocks (70 GB of GPU memory, 80 GB of host memory)
FALLBACK_MAX_BLOCKS = 20_000_000


def default_max_blocks(device: str) -> tuple[int, str]:
    """``simulation.max_blocks = "auto"``: the blocks the free memory holds, ``(blocks, how)``: the
    available host memory over :data:`HOST_BYTES_PER_BLOCK`, and on a CUDA device also its free
    memory over :data:`DEVICE_BYTES_PER_BLOCK` (the smaller wins); :data:`FALLBACK_MAX_BLOCKS` when
    neither can be read."""
    limits = []
    host = _available_host_memory()
    if host is not None:
        limits.append((host // HOST_BYTES_PER_BLOCK, f"{host / 1e9:.3g} GB of available host memory at {HOST_BYTES_PER_BLOCK} B/block"))
    cuda = {d.alias: d for d in wp.get_cuda_devices()} if str(device).startswith("cuda") else {}
    if cuda:  # an unknown device is left to the Simulation to report
        dev = cuda.get(device, cuda.get("cuda:0") if device == "cuda" else None)
        if dev is not None:
            free = int(dev.free_memory)
            limits.append((free // DEVICE_BYTES_PER_BLOCK, f"{free / 1e9:.3g} GB free on {dev.alias} at {DEVICE_BYTES_PER_BLOCK} B/block"))
    if not limits:
        return FALLBACK_MAX_BLOCKS, "the default: no memory figure readable"
    blocks, how = min(limits)
    return int(blocks), f"auto: {how}"


def check_block_budget(cfg: dict) -> int:
    """Refuse (:class:`ConfigError`, one line) a configuration whose estimated block count exceeds
    ``simulation.max_blocks``; returns the estimate. Takes milliseconds: nothing is meshed."""
    blocks, how = estimate_blocks(cfg)
    ens = getattr(cfg, "ensemble", None)
    if ens is not None:
        worlds = len(ens.worlds(cfg.simulation.seed))
        blocks, how = blocks * worlds, f"{how}, times {worlds} worlds"
    limit = cfg.simulation.max_blocks
    if limit == "auto":
        limit, why = default_max_blocks(cfg.simulation.device)
    else:
        why = "set"
    if blocks > limit:
        fix = "use a coarser grains.mesh_file" if cfg.grains.shape != "sphere" else "raise grains.mesh_size"
        raise ConfigError(
            f"the model would have about {blocks:.3g} blocks ({how}), more than simulation.max_blocks = {limit:.3g} "
            f"({why}); {fix}, use fewer grains, or raise simulation.max_blocks"
        )
    return blocks


# --------------------------------------------------------------------------- geometry


def _chunks(total: int, width: int, budget: int = 1_000_000):
    """Slices of ``range(total)`` with about ``budget / width`` rows each."""
    step = max(1, budget // max(1, width))
    return [slice(s, min(total, s + step)) for s in range(0, total, step)]


def winding_number(points, tris) -> np.ndarray:
    """Winding number (Q,) of a closed triangle surface ``tris`` (F, 3, 3), outward oriented, about
    ``points`` (Q, 3): 1 inside, 0 outside (Van Oosterom and Strackee's solid angles)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(p))
    for s in _chunks(len(p), len(tris)):
        a, b, c = (tris[None, :, k, :] - p[s, None, :] for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        num = np.einsum("qfi,qfi->qf", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("qfi,qfi->qf", a, b) * lc + np.einsum("qfi,qfi->qf", a, c) * lb
        den += np.einsum("qfi,qfi->qf", b, c) * la
        out[s] = 2.0 * np.arctan2(num, den).sum(axis=1) / (4.0 * math.pi)
    return out


def point_triangle_distance(points, tris) -> np.ndarray:
    """Smallest distance (Q,) m of ``points`` (Q, 3) from the triangles ``tris`` (F, 3, 3)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    ab, ac = b - a, c - a
    normal = np.cross(ab, ac)
    unit = normal / np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    d00, d01, d11 = (ab * ab).sum(1), (ab * ac).sum(1), (ac * ac).sum(1)
    den = np.where(d00 * d11 - d01 * d01 > 0.0, d00 * d11 - d01 * d01, np.inf)

    def segment(q, x, y):  # (q, F) distance of points q from the segments x-y
        e = y - x
        t = np.clip(np.einsum("qfi,fi->qf", q[:, None, :] - x[None], e) / np.maximum((e * e).sum(1), 1e-300), 0.0, 1.0)
        return np.linalg.norm(q[:, None, :] - x[None] - t[..., None] * e[None], axis=2)

    out = np.empty(len(p))
    for s in _chunks(len(p), len(tris)):
        q = p[s]
        ap = q[:, None, :] - a[None]
        d1, d2 = np.einsum("qfi,fi->qf", ap, ab), np.einsum("qfi,fi->qf", ap, ac)
        v = (d11 * d1 - d01 * d2) / den
        w = (d00 * d2 - d01 * d1) / den
        face = (v >= 0.0) & (w >= 0.0) & (v + w <= 1.0)
        plane = np.abs(np.einsum("qfi,fi->qf", ap, unit))
        edges = np.minimum(np.minimum(segment(q, a, b), segment(q, b, c)), segment(q, c, a))
        out[s] = np.where(face, plane, edges).min(axis=1)
    return out


@dataclass
class GrainShape:
    """What the overlap check needs of one template mesh (centred at its volume centroid): its
    ``outer`` radius (the farthest vertex, m), ``inner`` radius (the ball about the centroid inside
    the surface, m; 0 when the centroid lies outside), boundary triangles ``tris`` (F, 3, 3),
    ``surface`` vertices (S, 3) and ``edge``, the median edge of the surface (m: the mesh size)."""

    outer: float
    inner: float
    tris: np.ndarray
    surface: np.ndarray
    edge: float

    @classmethod
    def of(cls, mesh) -> GrainShape:
        """The shape of a :class:`granwarp.mesh.TetMesh` (centred here, like :func:`granwarp.mesh.instance_grains`)."""
        base = mesh.centered()
        faces = boundary_faces(base.tets)
        tris = base.points[faces]
        origin = np.zeros((1, 3))
        inside = winding_number(origin, tris)[0] > 0.5
        inner = float(point_triangle_distance(origin, tris)[0]) if inside else 0.0
        edge = float(np.median(np.linalg.norm(tris - np.roll(tris, 1, axis=1), axis=2)))
        return cls(base.bounding_radius, inner, tris, base.points[np.unique(faces)], edge)


def _depth_inside(src: GrainShape, dst: GrainShape, a, b, positions, rotations) -> np.ndarray:
    """Deepest distance (K,) m of a surface vertex of grain ``a[k]`` (shape ``src``) inside grain ``b[k]``
    (shape ``dst``), 0 where none lies inside: the vertices are taken into ``b``'s frame, those within its
    outer radius are tested by winding number and measured to its surface."""
    depth = np.zeros(len(a))
    if len(a) == 0:
        return depth
    rb_t = np.transpose(rotations[b], (0, 2, 1))
    relative = np.einsum("kij,kjl->kil", rb_t, rotations[a])
    shift = np.einsum("kij,kj->ki", rb_t, positions[a] - positions[b])
    for s in _chunks(len(a), len(src.surface), 200_000):
        q = np.einsum("kij,sj->ksi", relative[s], src.surface) + shift[s, None, :]
        k, v = np.nonzero(np.einsum("ksi,ksi->ks", q, q) < dst.outer**2)
        if len(k) == 0:
            continue
        points = q[k, v]
        inside = winding_number(points, dst.tris) > 0.5
        if inside.any():
            np.maximum.at(depth, np.arange(len(a))[s][k[inside]], point_triangle_distance(points[inside], dst.tris))
    return depth


def grain_overlaps(positions, grain_shape, shapes, quats, tol: float):
    """Grain pairs overlapping by more than ``tol`` (m): ``(i, j, depth)`` arrays (depth in m), for
    grains at ``positions`` (G, 3) (their volume centroids) with orientations ``quats`` (G, 4), grain
    ``g`` an instance of ``shapes[grain_shape[g]]`` (:class:`GrainShape`). See the module docstring."""
    positions = np.asarray(positions, dtype=np.float64)
    grain_shape = np.asarray(grain_shape, dtype=np.int64)
    outer = np.array([s.outer for s in shapes])[grain_shape]
    inner = np.array([s.inner for s in shapes])[grain_shape]
    i, j = neighbour_pairs(positions, outer, reach=-tol)
    depth = inner[i] + inner[j] - np.linalg.norm(positions[i] - positions[j], axis=1)
    rotations = quat_to_matrix(np.asarray(quats, dtype=np.float64))
    for si, sa in enumerate(shapes):
        for sj, sb in enumerate(shapes):
            sel = np.flatnonzero((grain_shape[i] == si) & (grain_shape[j] == sj))
            if len(sel):
                a, b = i[sel], j[sel]
                seen = np.maximum(_depth_inside(sa, sb, a, b, positions, rotations), _depth_inside(sb, sa, b, a, positions, rotations))
                depth[sel] = np.maximum(depth[sel], seen)
    over = depth > tol
    return i[over], j[over], depth[over]


def wall_overlaps(points, point_grain, walls, tol: float):
    """Walls that grains start deeper than ``tol`` (m) behind: a list of ``(depth, name, grain, grains)``
    with the deepest vertex's distance behind the plane (m), its grain and how many grains cross the
    tolerance, for ``walls`` of ``(name, point, normal)`` (the normal points into the domain)."""
    found = []
    for name, point, normal in walls:
        n = np.asarray(normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        signed = points @ n - float(np.dot(point, n))
        k = int(np.argmin(signed))
        if -signed[k] > tol:
            found.append((float(-signed[k]), name, int(point_grain[k]), len(np.unique(point_grain[signed < -tol]))))
    return found


# --------------------------------------------------------------------------- the scene


def overlap_tolerances(grain_size: float, deposit: dict | None = None, mesh_size: float = 0.0) -> tuple[float, float]:
    """Accepted starting depths (m) ``(into walls, between grains)``: the larger of
    :data:`OVERLAP_TOLERANCE` times ``grain_size`` (m, the largest grain) and
    :data:`OVERLAP_MESH_TOLERANCE` times ``mesh_size`` (m), and with a deposit (its ``info``) at least
    1.01 times its deepest ``max_wall_overlap`` and ``max_grain_overlap``."""
    base = max(OVERLAP_TOLERANCE * float(grain_size), OVERLAP_MESH_TOLERANCE * float(mesh_size))
    if deposit is None:
        return base, base
    return max(base, 1.01 * float(deposit.get("max_wall_overlap", 0.0))), max(base, 1.01 * float(deposit.get("max_grain_overlap", 0.0)))


def check_scene(points, tets, tet_grain, layout: dict, walls, named: bool = True, container=()):
    """Refuse (:class:`ConfigError`, one line naming the grains or the wall and the depth in m) a scene
    whose meshed grains start deeper than the tolerance (:func:`overlap_tolerances`) in a wall or in
    each other. ``walls``: ``(name, point, normal)`` of every wall, the container's and the plate
    included; ``layout``: what :func:`granwarp.scene.build_grains` returns (``positions``,
    ``quats``, ``shapes``, ``grain_shape``, ``deposit``); ``named``: the grains are
    ``grains.centers`` (the message names the entries); ``container``: the names of the container's
    walls (the message says to move the grain inside it)."""
    shapes = layout["shapes"]
    grain_shape = np.asarray(layout["grain_shape"])
    outer = np.array([s.outer for s in shapes])
    wall_tol, grain_tol = overlap_tolerances(2.0 * float(outer.max()), layout["deposit"], max(s.edge for s in shapes))

    def label(g):
        return f"grain {g} (grains.centers[{g}])" if named else f"grain {g}"

    point_grain = np.zeros(len(points), dtype=np.int64)
    point_grain[np.asarray(tets).reshape(-1)] = np.repeat(np.asarray(tet_grain), 4)
    found = wall_overlaps(points, point_grain, walls, wall_tol)
    if found:
        depth, name, g, n = max(found, key=lambda f: f[0])
        more = f" (and {n - 1} more grains)" if n > 1 else ""
        reach = outer[grain_shape[g]]
        if name in container:
            raise ConfigError(
                f"{label(g)} reaches {depth:.3g} m outside the container through wall '{name}' (tolerance {wall_tol:.2g} m)"
                f"{more}: move it inside container.lower/upper (its farthest vertex is {reach:.3g} m from its centre)"
            )
        raise ConfigError(
            f"{label(g)} starts {depth:.3g} m deep in wall '{name}' (tolerance {wall_tol:.2g} m){more}: a wall is a "
            f"half-space; keep its plane at least {reach:.3g} m (the grain's farthest vertex) from the grain's centre"
        )
    i, j, depth = grain_overlaps(layout["positions"], grain_shape, shapes, layout["quats"], grain_tol)
    if len(depth):
        k = int(np.argmax(depth))
        a, b = int(i[k]), int(j[k])
        more = f" (and {len(depth) - 1} more pairs)" if len(depth) > 1 else ""
        gap = float(np.linalg.norm(layout["positions"][a] - layout["positions"][b]))
        clear = outer[grain_shape[a]] + outer[grain_shape[b]]
        names = f"grains {a} and {b}" + (f" (grains.centers[{a}] and [{b}])" if named else "")
        raise ConfigError(
            f"{names} overlap by {depth[k]:.3g} m (tolerance {grain_tol:.2g} m){more}: their centres are {gap:.3g} m apart; "
            f"move them apart ({clear:.3g} m, the sum of their farthest vertices, always clears)"
        )
