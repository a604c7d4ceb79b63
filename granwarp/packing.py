"""Containers and packings: the container's wall planes, and grains deposited under gravity.

Two containers, both open at the top, inside the bounds ``lower``/``upper`` (m): a box, and a
cylinder about the vertical axis through the middle of the bounds (their x and y extents equal: the
diameter ``D``). The cylinder's wall is a regular prism of ``facets`` planes whose section has the
circle's area (apothem ``R sqrt(pi / (N tan(pi / N)))``, ``R = D / 2``: 0.16% inside the circle at
the 32 facets of the default, the corners 0.32% outside), so that a bed of a given mass stands as
high as in the cylinder.

A deposit drops rigid spheres into the container (Liu et al. (2019), section 4.1.1): they start on a loose
lattice above the base with a random jitter and fall under gravity until their kinetic energy is
below ``settle_energy`` times the bed's weight times the mean diameter. The result is reproducible
from the seed (same device, same Warp version).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .errors import ConfigError
from .geometry import boundary_faces, neighbour_pairs
from .kernels.deposit import launch_deposit_step
from .material import restitution_damping_ratio

#: names of the container walls, in the order :func:`box_walls` returns them
BOX_WALL_NAMES = ("base", "wall_x_min", "wall_x_max", "wall_y_min", "wall_y_max")
#: container shapes (``container.kind``)
CONTAINER_KINDS = ("box", "cylinder")


def cylinder_apothem(radius: float, facets: int) -> float:
    """Distance (m) from the axis to each side plane of the ``facets``-sided prism whose section has
    the area of the circle of ``radius`` m."""
    n = int(facets)
    return float(radius) * math.sqrt(math.pi / (n * math.tan(math.pi / n)))


def container_names(kind: str, facets: int = 32) -> tuple:
    """Names of the container's walls in the order :func:`container_walls` returns them: the base
    first, then the sides (``wall_000``, ``wall_001``, ... for a cylinder)."""
    if kind == "box":
        return BOX_WALL_NAMES
    return ("base",) + tuple(f"wall_{k:03d}" for k in range(int(facets)))


def container_walls(kind: str, lower, upper, facets: int = 32):
    """The planes of the container ``kind`` in the bounds ``lower``/``upper`` (m): a list of
    ``(name, point, normal)`` with unit normals pointing inside, the base first (the plane
    ``z = lower[2]``). A cylinder's side ``k`` faces the axis from the angle ``2 pi k / facets``."""
    if kind == "box":
        return box_walls(lower, upper)
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    center = 0.5 * (lo + hi)
    a = cylinder_apothem(0.5 * (hi[0] - lo[0]), facets)
    walls = [("base", lo.copy(), np.array([0.0, 0.0, 1.0]))]
    for k, name in enumerate(container_names(kind, facets)[1:]):
        t = 2.0 * math.pi * k / int(facets)
        out = np.array([math.cos(t), math.sin(t), 0.0])
        walls.append((name, np.array([center[0], center[1], lo[2]]) + a * out, -out))
    return walls


def container_area(kind: str, lower, upper, facets: int = 32) -> float:
    """Area (m^2) of the container's horizontal section (a cylinder's: the circle's, which its
    prism keeps)."""
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    if kind == "box":
        return float((hi[0] - lo[0]) * (hi[1] - lo[1]))
    return float(math.pi * (0.5 * (hi[0] - lo[0])) ** 2)


def box_walls(lower, upper):
    """The five planes of an open-topped box with inner bounds ``lower``/``upper`` (m).

    Returns a list of ``(name, point, normal)`` with unit normals pointing into the box; the base is
    first (the plane ``z = lower[2]``), then the sides at x min, x max, y min, y max."""
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    return [
        ("base", lo.copy(), np.array([0.0, 0.0, 1.0])),
        ("wall_x_min", lo.copy(), np.array([1.0, 0.0, 0.0])),
        ("wall_x_max", hi.copy(), np.array([-1.0, 0.0, 0.0])),
        ("wall_y_min", lo.copy(), np.array([0.0, 1.0, 0.0])),
        ("wall_y_max", hi.copy(), np.array([0.0, -1.0, 0.0])),
    ]


def assign_diameters(diameters, count: int, rng: np.random.Generator) -> np.ndarray:
    """Per-grain diameters (count,) m: a list of ``count`` values is taken as given; a shorter list
    (or one value) is repeated in equal shares and shuffled by ``rng``."""
    d = np.atleast_1d(np.asarray(diameters, dtype=np.float64))
    if len(d) == count:
        return d.copy()
    out = np.resize(d, count)
    rng.shuffle(out)
    return out


#: how ``deposit_spheres`` lets the grains fall (``packing.order``)
DEPOSIT_ORDERS = ("lattice", "sequential")


def initial_lattice(diameters, lower, upper, rng: np.random.Generator) -> np.ndarray:
    """Loose starting centers (count, 3): a lattice of cells as wide as the largest grain filling
    the box floor, rising layer by layer (above the box top if needed), with a random jitter that
    keeps every grain inside its cell."""
    d = np.asarray(diameters, dtype=np.float64)
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    dmax = float(d.max())
    size = hi - lo
    nx = max(1, int(math.floor(size[0] / dmax * (1.0 + 1e-9))))
    ny = max(1, int(math.floor(size[1] / dmax * (1.0 + 1e-9))))
    sx, sy, sz = size[0] / nx, size[1] / ny, 1.15 * dmax
    k = np.arange(len(d))
    ix, iy, iz = k % nx, (k // nx) % ny, k // (nx * ny)
    centers = np.stack([lo[0] + (ix + 0.5) * sx, lo[1] + (iy + 0.5) * sy, lo[2] + 0.5 * dmax + iz * sz + 0.01 * dmax], axis=1)
    room = 0.5 * (np.array([sx, sy, sz])[None, :] - d[:, None])
    jitter = (2.0 * rng.random((len(d), 3)) - 1.0) * np.maximum(room, 0.0) * 0.9
    return centers + jitter


def deposit_spheres(
    diameters,
    lower,
    upper,
    density: float,
    gravity=(0.0, 0.0, -9.81),
    seed: int = 0,
    friction: float = 0.3,
    restitution: float = 0.3,
    settle_energy: float = 1.0e-4,
    max_time: float = 5.0,
    device="cpu",
    order: str = "lattice",
    kind: str = "box",
    facets: int = 32,
):
    """Drop rigid spheres of ``diameters`` (count,) m into the container ``kind`` (``"box"`` or
    ``"cylinder"`` of ``facets`` sides, :func:`container_walls`) in the bounds ``lower``/``upper`` (m).
    In a cylinder the lattice fills the square inscribed in its section and the drop points are
    drawn evenly over the disc a grain fits in.

    ``order``: ``"lattice"`` lets all of them fall at once from a loose lattice
    (:func:`initial_lattice`); ``"sequential"`` drops them one by one, as Liu et al. (2019) added
    their grains: sphere ``k`` waits at a random point of the box's section (its own radius from
    the sides) above the bed's height at a loose packing fraction of 0.5 (plus a diameter and a
    half), untouched, and falls at ``k`` times the release interval ``1.5 sqrt(2 d_max / g)`` (s: the
    time to fall 2.25 largest diameters, so that a sphere has cleared the next one's drop point);
    ``info["release_interval"]`` gives it (0 for the lattice).

    The contact stiffness is chosen so that the weight of the bed's column, shared evenly, would
    squeeze a bottom grain by 1e-3 of its diameter; force chains concentrate the load, and deep beds
    press their most loaded grains 2-3 times deeper (2.3e-3 d into the base for 700 grains of 4 cm:
    the deepest wall penetration is returned as ``info["max_wall_overlap"]``, m, the deepest overlap of two
    spheres as ``info["max_grain_overlap"]``). The step is 0.2 sqrt(m / k) of the lightest
    grain (a 31st of its contact period). Returns ``(centers (count, 3) m, info)`` with ``info`` holding the simulated
    time (s), steps and the final kinetic energy ratio. Raises ConfigError when the spheres have not
    settled within ``max_time`` of simulated time.
    """
    rng = np.random.default_rng(seed)
    d = np.asarray(diameters, dtype=np.float64)
    count = len(d)
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    if order not in DEPOSIT_ORDERS:
        raise ConfigError(f"packing.order must be one of {', '.join(DEPOSIT_ORDERS)} (got {order!r})")
    r = 0.5 * d
    m = density * (4.0 / 3.0) * np.pi * r**3
    g = float(np.linalg.norm(gravity))
    if g == 0.0:
        raise ConfigError("[packing] deposits under gravity: simulation.gravity must not be zero")
    area = container_area(kind, lo, hi, facets)
    center = 0.5 * (lo + hi)
    apothem = cylinder_apothem(0.5 * (hi[0] - lo[0]), facets) if kind == "cylinder" else 0.0
    bed_height = max(float(d.max()), float(np.sum(np.pi / 6.0 * d**3)) / (0.55 * area))
    kn = 1.0e3 * float(m.max()) * g * bed_height / float(d.min()) ** 2
    dt = 0.2 * math.sqrt(float(m.min()) / kn)
    release = np.zeros(count, dtype=np.int32)
    interval = 0.0
    if order == "lattice":
        if kind == "cylinder":
            # the square inscribed in the prism's inner circle
            half = np.array([apothem, apothem, 0.0]) / math.sqrt(2.0)
            x0 = initial_lattice(d, np.append(center[:2], lo[2]) - half, np.append(center[:2], hi[2]) + half, rng)
        else:
            x0 = initial_lattice(d, lo, hi, rng)
    else:
        if np.any(hi[:2] - lo[:2] < d[:, None]) or (kind == "cylinder" and 2.0 * apothem < d.max()):
            raise ConfigError("packing.diameters: a grain is wider than the container's section")
        loose = max(float(d.max()), float(np.sum(np.pi / 6.0 * d**3)) / (0.5 * area))
        z_wait = lo[2] + loose + 1.5 * float(d.max())
        x0 = np.empty((count, 3))
        if kind == "cylinder":
            # evenly over the disc of radius apothem - r about the axis
            rho = (apothem - r) * np.sqrt(rng.random(count))
            phi = 2.0 * math.pi * rng.random(count)
            x0[:, 0] = center[0] + rho * np.cos(phi)
            x0[:, 1] = center[1] + rho * np.sin(phi)
        else:
            x0[:, :2] = lo[:2] + r[:, None] + rng.random((count, 2)) * (hi[:2] - lo[:2] - d[:, None])
        x0[:, 2] = z_wait
        interval = 1.5 * math.sqrt(2.0 * float(d.max()) / g)
        release = np.round(np.arange(count) * interval / dt).astype(np.int32)
    dev = wp.get_device(device)
    f32 = np.float32
    spheres = {
        "release_step": wp.array(release, dtype=wp.int32, device=dev),
        "x": wp.array(x0.astype(f32), dtype=wp.vec3, device=dev),
        "v": wp.zeros(count, dtype=wp.vec3, device=dev),
        "w": wp.zeros(count, dtype=wp.vec3, device=dev),
        "force": wp.zeros(count, dtype=wp.vec3, device=dev),
        "torque": wp.zeros(count, dtype=wp.vec3, device=dev),
        "radius": wp.array(r.astype(f32), dtype=float, device=dev),
        "mass": wp.array(m.astype(f32), dtype=float, device=dev),
    }
    planes = container_walls(kind, lo, hi, facets)
    walls = {
        "point": wp.array(np.array([p for _, p, _ in planes], f32), dtype=wp.vec3, device=dev),
        "normal": wp.array(np.array([n for _, _, n in planes], f32), dtype=wp.vec3, device=dev),
    }
    params = {
        "max_radius": float(r.max()),
        "kn": float(kn),
        "damping_ratio": restitution_damping_ratio(restitution),
        "friction": float(friction),
        "local_damping": 0.3,
        "gravity": wp.vec3(*[float(c) for c in gravity]),
    }
    cell = float(d.max())
    dims = np.clip(np.ceil((np.ptp(x0, axis=0) + 4 * cell) / cell), 8, 128).astype(int)
    grid = wp.HashGrid(int(dims[0]), int(dims[1]), int(dims[2]), device=dev)
    check = 200
    steps = 0
    max_steps = int(math.ceil(max_time / dt))
    # the fall itself takes at least sqrt(2 h / g); do not test for rest before the grains have landed
    # (the last one released, in a sequential deposit)
    fall = float(np.ptp(x0[:, 2]) if order == "lattice" else x0[0, 2] - lo[2]) + float(d.max())
    min_steps = int(release[-1]) + int(math.sqrt(2.0 * fall / g) / dt)
    ratio = float("inf")
    scale = float(np.sum(m)) * g * float(d.mean())  # J: the bed's weight times a grain size
    while steps < max_steps:
        for k in range(check):
            grid.build(spheres["x"], cell)
            launch_deposit_step(grid, spheres, walls, params, dt, steps + k)
        steps += check
        if steps >= min_steps:
            v = spheres["v"].numpy().astype(np.float64)
            w = spheres["w"].numpy().astype(np.float64)
            ke = 0.5 * np.sum(m * (v**2).sum(axis=1)) + 0.5 * np.sum(0.4 * m * r**2 * (w**2).sum(axis=1))
            ratio = ke / scale
            if ratio < settle_energy:
                break
    else:
        raise ConfigError(
            f"the deposit did not settle within packing.max_time = {max_time:g} s (kinetic energy {ratio:.2g} of "
            f"weight x grain size, threshold {settle_energy:g}); raise packing.max_time or packing.settle_energy"
        )
    centers = spheres["x"].numpy().astype(np.float64)
    if not np.all(np.isfinite(centers)):
        raise ConfigError("the deposit blew up (non-finite positions); check the container and packing.diameters")
    # deepest penetration of a sphere into the base or a side wall (m): what the deposit's spring left
    pressed = np.stack([r - (centers - p) @ n for _, p, n in planes], axis=1)
    # and the deepest overlap of two spheres (m)
    i, j = neighbour_pairs(centers, r)
    overlap = r[i] + r[j] - np.linalg.norm(centers[i] - centers[j], axis=1)
    info = {"time": steps * dt, "steps": steps, "kinetic_ratio": ratio, "contact_stiffness": kn, "dt": dt, "release_interval": interval,
            "max_wall_overlap": float(max(0.0, pressed.max())), "max_grain_overlap": float(max(0.0, overlap.max(initial=0.0)))}
    return centers, info


def _vertical_gap_down(points_top, tris_bottom):
    """Smallest vertical drop (m) of ``points_top`` (P, 3) onto the triangles ``tris_bottom``
    (T, 3, 3) below them (inf where no vertical ray from a point hits a triangle under it)."""
    if len(points_top) == 0 or len(tris_bottom) == 0:
        return np.inf
    a, b, c = tris_bottom[:, 0], tris_bottom[:, 1], tris_bottom[:, 2]
    e1 = (b - a)[:, :2]
    e2 = (c - a)[:, :2]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # (T,)
    ok = np.abs(det) > 1e-18
    rel = points_top[:, None, :2] - a[None, :, :2]  # (P, T, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (rel[..., 0] * e2[None, :, 1] - rel[..., 1] * e2[None, :, 0]) / det[None, :]
        v = (e1[None, :, 0] * rel[..., 1] - e1[None, :, 1] * rel[..., 0]) / det[None, :]
    inside = ok[None, :] & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0)
    z = a[None, :, 2] + u * (b - a)[None, :, 2] + v * (c - a)[None, :, 2]
    gap = points_top[:, None, 2] - z
    gap = np.where(inside & (gap >= -1e-12), gap, np.inf)
    return float(gap.min())


def _vertical_gap_edges(edges_top, edges_bottom):
    """Smallest vertical drop (m) of the segments ``edges_top`` (E, 2, 3) onto ``edges_bottom``
    (F, 2, 3) where their projections on the xy plane cross (inf where none do)."""
    if len(edges_top) == 0 or len(edges_bottom) == 0:
        return np.inf
    p, r = edges_top[:, None, 0, :], (edges_top[:, 1] - edges_top[:, 0])[:, None, :]
    q, s = edges_bottom[None, :, 0, :], (edges_bottom[:, 1] - edges_bottom[:, 0])[None, :, :]
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / denom
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
    ok = (np.abs(denom) > 1e-18) & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)
    gap = (p[..., 2] + t * r[..., 2]) - (q[..., 2] + u * s[..., 2])
    gap = np.where(ok & (gap >= -1e-12), gap, np.inf)
    return float(gap.min()) if gap.size else np.inf


def _boundary_edges(faces):
    """Unique edges (E, 2) of triangles (F, 3)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def settle_grains(points, tets, tet_grain, floor_z: float):
    """Lower each grain rigidly along -z until it rests on the floor plane ``z = floor_z`` or on a
    grain below it (grains taken from the lowest up, every other grain an obstacle at its current place,
    so no two grains end up overlapping; a grain already touching or overlapping stays).

    Meshed spheres are inscribed polyhedra, so grains placed at their nominal centres have gaps of
    up to ``r (1 - cos(h / 2r))`` at each contact; a pressure plate would first have to close those
    gaps dynamically. ``points`` (P, 3) m is returned as a new array; the vertical contact search
    casts rays from one grain's vertices onto the other's boundary triangles and back.
    """
    points = np.array(points, dtype=np.float64)
    tets = np.asarray(tets)
    grain_of_point = np.full(len(points), -1, dtype=np.int64)
    grain_of_point[tets.reshape(-1)] = np.repeat(np.asarray(tet_grain), 4)
    faces = boundary_faces(tets)
    face_grain = grain_of_point[faces[:, 0]]
    count = int(grain_of_point.max()) + 1
    point_ids = [np.flatnonzero(grain_of_point == g) for g in range(count)]
    face_ids = [np.flatnonzero(face_grain == g) for g in range(count)]
    edge_ids = [_boundary_edges(faces[f]) for f in face_ids]
    lo_all = np.array([points[ids].min(axis=0) for ids in point_ids])
    hi_all = np.array([points[ids].max(axis=0) for ids in point_ids])
    for g in np.argsort(lo_all[:, 2], kind="stable"):
        pg = points[point_ids[g]]
        drop = pg[:, 2].min() - floor_z
        # every other grain whose xy box overlaps this one's (any height: a small grain may rest on
        # the shoulder of a larger one), placed or not: one whose lowest point is higher may still lie
        # under this grain's shoulder, and lowering through it would leave the two overlapping (it
        # moves only down later, away from what rests on it); grains wholly above this one's top are no obstacle
        near = np.all(lo_all[:, :2] <= hi_all[g, :2], axis=1) & np.all(hi_all[:, :2] >= lo_all[g, :2], axis=1)
        near &= lo_all[:, 2] < hi_all[g, 2]
        near[g] = False
        tris_g = points[faces[face_ids[g]]]
        edges_g = points[edge_ids[g]]
        lo_g = lo_all[g, 2]
        # the highest neighbours first; every gap to h is at least lo_g - hi_h, so the candidates
        # that cannot beat the drop found so far are skipped (exact pruning: same result, fewer pairs)
        for h in sorted(np.flatnonzero(near), key=lambda k: -hi_all[k, 2]):
            hi_h = hi_all[h, 2]
            if lo_g - hi_h >= drop:
                break
            ph = points[point_ids[h]]
            tris_h = points[faces[face_ids[h]]]
            edges_h = points[edge_ids[h]]
            # a feature of g at height z can only drop less than `drop` onto h if z - hi_h < drop,
            # a feature of h at height z only catch g if lo_g - z < drop, and either must lie over
            # the other grain's xy box
            def over(x, k):  # (n, 3) points or (n, m, 3) features: xy box of x meets grain k's
                x_lo = x[..., :2] if x.ndim == 2 else x[..., :2].min(axis=1)
                x_hi = x[..., :2] if x.ndim == 2 else x[..., :2].max(axis=1)
                return np.all(x_hi >= lo_all[k, :2], axis=1) & np.all(x_lo <= hi_all[k, :2], axis=1)

            down = _vertical_gap_down(
                pg[(pg[:, 2] < hi_h + drop) & over(pg, h)], tris_h[(tris_h[:, :, 2].max(axis=1) > lo_g - drop) & over(tris_h, g)]
            )
            # points of h below g's triangles: the same gap seen from underneath (mirror z)
            mirror = np.array([1.0, 1.0, -1.0])
            up = _vertical_gap_down(
                ph[(ph[:, 2] > lo_g - drop) & over(ph, g)] * mirror,
                tris_g[(tris_g[:, :, 2].min(axis=1) < hi_h + drop) & over(tris_g, h)] * mirror,
            )
            edges = _vertical_gap_edges(
                edges_g[(edges_g[:, :, 2].min(axis=1) < hi_h + drop) & over(edges_g, h)],
                edges_h[(edges_h[:, :, 2].max(axis=1) > lo_g - drop) & over(edges_h, g)],
            )
            drop = min(drop, down, up, edges)
        if np.isfinite(drop) and drop > 0.0:
            points[point_ids[g], 2] -= drop
            lo_all[g, 2] -= drop
            hi_all[g, 2] -= drop
    return points
