"""Vectorized geometry of tetrahedra and tetrahedral meshes (numpy, float64).

Every function works on whole arrays at once; none loops over tets in Python, so
meshes of 10^6 tets take on the order of a second.

Conventions
-----------
* ``v`` is an ``(n, 4, 3)`` array of tet vertex coordinates.
* ``tets`` is a ``(T, 4)`` integer array of vertex ids into a ``(P, 3)`` point array.
* A tet is *positively oriented* when ``det[v1 - v0, v2 - v0, v3 - v0] > 0``.
* The faces of tet ``(a, b, c, d)`` are the vertex triples opposite each vertex,
  ordered outward: ``(b, c, d)``, ``(a, d, c)``, ``(a, b, d)``, ``(a, c, b)``.
"""

from __future__ import annotations

import numpy as np

from .errors import MeshError

__all__ = [
    "block_world_vertices",
    "boundary_faces",
    "interior_faces",
    "orient_tets",
    "quat_to_matrix",
    "tet_centroid",
    "tet_inertia",
    "tet_second_moment",
    "tet_volume",
    "triangle_area",
    "vertex_sharing_pairs",
]

# Local vertex ids of the 4 faces of a tet; face k is opposite vertex k, ordered so
# that (p1 - p0) x (p2 - p0) points out of a positively oriented tet.
_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)

# Degenerate tets: |vol| below this fraction of the typical (median) tet volume.
DEGENERATE_REL_VOLUME = 1e-12


def _as_tet_vertices(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 3 or v.shape[1:] != (4, 3):
        raise ValueError(f"tet vertices must have shape (n, 4, 3), got {v.shape}")
    return v


def _as_tets(tets) -> np.ndarray:
    tets = np.asarray(tets)
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise ValueError(f"tets must have shape (T, 4), got {tets.shape}")
    if tets.size and not np.issubdtype(tets.dtype, np.integer):
        raise ValueError(f"tets must be integer vertex ids, got dtype {tets.dtype}")
    return tets.astype(np.int64, copy=False)


def tet_volume(v) -> np.ndarray:
    """Signed volumes ``det[v1-v0, v2-v0, v3-v0] / 6`` of tets ``v`` (n, 4, 3) -> (n,).

    Positive for positively oriented tets, negative for inverted ones.
    """
    v = _as_tet_vertices(v)
    e1 = v[:, 1] - v[:, 0]
    e2 = v[:, 2] - v[:, 0]
    e3 = v[:, 3] - v[:, 0]
    return np.einsum("ij,ij->i", e1, np.cross(e2, e3)) / 6.0


def tet_centroid(v) -> np.ndarray:
    """Centroids (mean of the 4 vertices) of tets ``v`` (n, 4, 3) -> (n, 3)."""
    return _as_tet_vertices(v).mean(axis=1)


def tet_second_moment(v) -> np.ndarray:
    """Second-moment (covariance) tensors ``C = \\int (x-c)(x-c)^T dV`` about each centroid.

    Exact closed form for a solid tetrahedron with vertices ``d_i`` relative to
    its centroid ``c`` (so that ``sum_i d_i = 0``)::

        C = |V| / 20 * (sum_i d_i d_i^T + (sum_i d_i)(sum_i d_i)^T) = |V| / 20 * sum_i d_i d_i^T

    (the affine image of the unit simplex, whose moments are
    ``\\int u_i u_j du = (1 + delta_ij) / 120``). Units m^5; shape (n, 3, 3).
    Uses ``|V|`` so inverted tets give the same (physical) tensor.
    """
    v = _as_tet_vertices(v)
    c = v.mean(axis=1, keepdims=True)
    d = v - c
    s = d.sum(axis=1)  # ~0 up to rounding; kept so the formula is exact as written
    cov = np.einsum("nki,nkj->nij", d, d) + np.einsum("ni,nj->nij", s, s)
    vol = np.abs(tet_volume(v))
    return cov * (vol / 20.0)[:, None, None]


def tet_inertia(v, density) -> np.ndarray:
    """Exact inertia tensors (kg m^2) of solid tets about their own centroids, (n, 3, 3).

    ``density`` is a scalar or an (n,) array in kg/m^3. Computed with the
    covariance form (see :func:`tet_second_moment`): with ``C`` the second-moment
    tensor about the centroid, ``I = density * (trace(C) * Id - C)``. This is
    equivalent to Tonon (2004), "Explicit exact formulas for the 3-D tetrahedron
    inertia tensor in terms of its vertex coordinates".
    """
    cov = tet_second_moment(v)
    rho = np.asarray(density, dtype=np.float64)
    if rho.ndim not in (0, 1) or (rho.ndim == 1 and rho.shape[0] != cov.shape[0]):
        raise ValueError(f"density must be a scalar or shape ({cov.shape[0]},), got {rho.shape}")
    tr = np.trace(cov, axis1=1, axis2=2)
    inertia = tr[:, None, None] * np.eye(3) - cov
    return inertia * np.reshape(rho, (-1, 1, 1))


def orient_tets(points, tets) -> np.ndarray:
    """Return a copy of ``tets`` (T, 4) with every tet positively oriented.

    Tets with negative volume get their vertices 1 and 2 swapped. Raises
    :class:`~granwarp.errors.MeshError` when any tet is degenerate, i.e. when
    ``|vol| < 1e-12 * typical`` where *typical* is the median ``|vol|`` (or, if
    that is zero, the cube of the points' bounding-box diagonal).
    """
    points = np.asarray(points, dtype=np.float64)
    tets = _as_tets(tets).copy()
    if tets.shape[0] == 0:
        return tets
    if tets.min() < 0 or tets.max() >= points.shape[0]:
        raise MeshError(
            f"mesh tets reference vertex ids outside 0..{points.shape[0] - 1} "
            f"(got {tets.min()}..{tets.max()})"
        )
    vol = tet_volume(points[tets])
    absvol = np.abs(vol)
    typical = float(np.median(absvol))
    if typical <= 0.0:
        extent = np.ptp(points[tets.reshape(-1)], axis=0)
        typical = float(np.dot(extent, extent)) ** 1.5
    bad = absvol < DEGENERATE_REL_VOLUME * typical
    nbad = int(np.count_nonzero(bad))
    if nbad:
        raise MeshError(
            f"mesh has {nbad} degenerate tet(s) out of {tets.shape[0]} "
            f"(volume below {DEGENERATE_REL_VOLUME:g} x the typical tet volume {typical:.3g})"
        )
    neg = vol < 0
    tets[neg, 1], tets[neg, 2] = tets[neg, 2], tets[neg, 1].copy()
    return tets


def _sorted_faces(tets: np.ndarray):
    """All 4T faces, grouped by their (sorted) vertex ids.

    Returns ``(oriented, keyfaces, owner, starts, sizes)``: the outward-oriented
    faces and their ascending vertex ids, both permuted into lexicographic order of
    the ascending ids (owner tet as tie-break), the owner tet of each row, and the
    start row and size of each group of identical faces.
    """
    T = tets.shape[0]
    if T and tets.min() < 0:
        raise ValueError(f"tets must hold non-negative vertex ids, got {tets.min()}")
    oriented = tets[:, _FACES].reshape(-1, 3)
    keyfaces = np.sort(oriented, axis=1)
    owner = np.repeat(np.arange(T, dtype=np.int64), 4)
    nv = int(tets.max()) + 1 if T else 0
    if nv <= (1 << 21):
        # Pack the three ids into one int64; a stable sort keeps owners ascending.
        packed = (keyfaces[:, 0] << 42) | (keyfaces[:, 1] << 21) | keyfaces[:, 2]
        order = np.argsort(packed, kind="stable")
    else:
        order = np.lexsort((owner, keyfaces[:, 2], keyfaces[:, 1], keyfaces[:, 0]))
    oriented = oriented[order]
    keyfaces = keyfaces[order]
    owner = owner[order]
    new = np.ones(keyfaces.shape[0], dtype=bool)
    if keyfaces.shape[0] > 1:
        new[1:] = np.any(keyfaces[1:] != keyfaces[:-1], axis=1)
    starts = np.flatnonzero(new)
    sizes = np.diff(np.append(starts, keyfaces.shape[0]))
    return oriented, keyfaces, owner, starts, sizes


def interior_faces(tets):
    """Faces shared by exactly two tets.

    Returns ``(face_tets (F, 2) int64, face_vertices (F, 3) int64)``: for each
    interior face the two tet indices (smaller first) and its three vertex ids
    (ascending). Faces are ordered lexicographically by vertex ids. Faces shared
    by more than two tets (non-manifold meshes) are ignored.
    """
    tets = _as_tets(tets)
    if tets.shape[0] == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64)
    _, faces, owner, starts, sizes = _sorted_faces(tets)
    s = starts[sizes == 2]
    # owner is the secondary sort key, so owner[s] < owner[s + 1].
    face_tets = np.stack([owner[s], owner[s + 1]], axis=1)
    return face_tets, faces[s].copy()


def boundary_faces(tets) -> np.ndarray:
    """Faces belonging to exactly one tet, (F, 3) int64 vertex ids.

    Each face keeps its owning tet's outward orientation: ``(p1 - p0) x (p2 - p0)``
    points out of the mesh when ``tets`` is positively oriented.
    """
    tets = _as_tets(tets)
    if tets.shape[0] == 0:
        return np.zeros((0, 3), np.int64)
    oriented, _, _, starts, sizes = _sorted_faces(tets)
    return oriented[starts[sizes == 1]].copy()


def triangle_area(p0, p1, p2) -> np.ndarray:
    """Areas of triangles with corners ``p0, p1, p2`` (each (n, 3)) -> (n,)."""
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    p2 = np.asarray(p2, dtype=np.float64)
    return 0.5 * np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=-1)


def beam_geometry(points, centroid, face_tets, face_vertices):
    """Section and rest frame of the beams glued across shared faces (float64).

    ``points`` (P,3) m, ``centroid`` (N,3) m of the tets, ``face_tets`` (B,2) the tets (i, j) of each
    shared face, ``face_vertices`` (B,3) its points. Returns ``area`` (B,) m^2 (the shared face),
    ``length`` (B,) m (centroid i to centroid j) and ``frame`` (B,3,3), rows e1 (the axis, i to j),
    e2, e3: e2 is perpendicular to e1 and to x (to y where e1 is near x). The one construction of the
    beam frame, used by the builder and the calibration lattice alike."""
    area = triangle_area(points[face_vertices[:, 0]], points[face_vertices[:, 1]], points[face_vertices[:, 2]])
    chord = centroid[face_tets[:, 1]] - centroid[face_tets[:, 0]]
    length = np.linalg.norm(chord, axis=1)
    e1 = chord / length[:, None]
    helper = np.where(np.abs(e1[:, [0]]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e2 = np.cross(e1, helper)
    e2 /= np.linalg.norm(e2, axis=1)[:, None]
    e3 = np.cross(e1, e2)
    return area, length, np.stack([e1, e2, e3], axis=1)


def vertex_sharing_pairs(tets, tet_grain) -> np.ndarray:
    """Pairs of tets of the same grain sharing at least one vertex.

    Returns a (K, 2) int64 array of unique pairs ``(i, j)`` with ``i < j``, sorted
    lexicographically. Vectorized through the vertex -> tet incidence: the 4T
    (vertex, tet) entries are grouped by vertex and every pair within a group is
    emitted, then duplicates are removed. Memory is about
    ``sum_v deg(v)^2 / 2`` int64 pairs (roughly 40 per tet for gmsh meshes).
    """
    tets = _as_tets(tets)
    tet_grain = np.asarray(tet_grain).astype(np.int64, copy=False)
    T = tets.shape[0]
    if tet_grain.shape != (T,):
        raise ValueError(f"tet_grain must have shape ({T},), got {tet_grain.shape}")
    if T == 0:
        return np.zeros((0, 2), np.int64)
    vert = tets.reshape(-1)
    owner = np.repeat(np.arange(T, dtype=np.int64), 4)
    order = np.argsort(vert, kind="stable")  # owners stay ascending within a vertex
    vert = vert[order]
    owner = owner[order]
    n = vert.shape[0]
    new = np.ones(n, dtype=bool)
    new[1:] = vert[1:] != vert[:-1]
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], n)
    group = np.cumsum(new) - 1
    end_of = ends[group]  # exclusive end of each entry's group
    pos = np.arange(n, dtype=np.int64)
    count = end_of - pos - 1  # partners after this entry within the group
    total = int(count.sum())
    if total == 0:
        return np.zeros((0, 2), np.int64)
    a = np.repeat(pos, count)
    first = np.cumsum(count) - count
    b = a + 1 + (np.arange(total, dtype=np.int64) - np.repeat(first, count))
    i = owner[a]
    j = owner[b]
    keep = (tet_grain[i] == tet_grain[j]) & (i != j)
    i = i[keep]
    j = j[keep]
    # owner is sorted within each vertex group, so i <= j already.
    # Sort + adjacent-difference dedupe: much faster than np.unique (hash-based in numpy 2.x).
    key = i * np.int64(T) + j
    key.sort()
    if key.shape[0] > 1:
        key = key[np.concatenate(([True], key[1:] != key[:-1]))]
    return np.stack([key // T, key % T], axis=1)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices of (x, y, z, w) quaternions: (..., 4) -> (..., 3, 3).

    Same convention as ``warp.quat_to_matrix`` (``R @ v`` rotates ``v``). Non-unit
    quaternions are normalized; a zero quaternion raises ValueError.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    n2 = np.einsum("...i,...i->...", q, q)
    if np.any(n2 == 0.0):
        raise ValueError("cannot turn a zero quaternion into a rotation")
    s = 2.0 / n2
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    r = np.empty(q.shape[:-1] + (3, 3), dtype=np.float64)
    r[..., 0, 0] = 1.0 - (yy + zz)
    r[..., 0, 1] = xy - wz
    r[..., 0, 2] = xz + wy
    r[..., 1, 0] = xy + wz
    r[..., 1, 1] = 1.0 - (xx + zz)
    r[..., 1, 2] = yz - wx
    r[..., 2, 0] = xz - wy
    r[..., 2, 1] = yz + wx
    r[..., 2, 2] = 1.0 - (xx + yy)
    return r


def block_world_vertices(rest_position, rest_vertices, u, q) -> np.ndarray:
    """(N, 4, 3) float64 world vertices of rigid tet blocks.

    ``rest_position`` (N, 3) m: the blocks' rest centroids; ``rest_vertices`` (N, 4, 3) m: their vertices
    about the centroid at rest; ``u`` (N, 3) m: the centroids' displacements; ``q`` (N, 4): the blocks'
    (x, y, z, w) orientations (:func:`quat_to_matrix`). Vertex k of block n is
    ``rest_position[n] + u[n] + R(q[n]) @ rest_vertices[n, k]``.
    """
    R = quat_to_matrix(np.asarray(q).astype(np.float64))
    x = np.asarray(rest_position, dtype=np.float64) + np.asarray(u).astype(np.float64)
    return x[:, None, :] + np.einsum("nij,nkj->nki", R, rest_vertices)


def neighbour_pairs(centers, radii, reach: float = 0.0):
    """Pairs ``(i, j)`` (two int64 arrays, ``i < j``) of spheres whose centres are closer than
    ``radii[i] + radii[j] + reach`` (m; ``reach`` may be negative). A hash grid of cells as wide as the
    largest reach: O(G) work for spheres of similar size, no Python loop over grains or pairs."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    empty = np.zeros(0, dtype=np.int64)
    count = len(c)
    if count < 2:
        return empty, empty
    cell = 2.0 * float(r.max()) + reach
    if not cell > 0.0:
        return empty, empty
    low = c.min(axis=0)
    cell = max(cell, float(np.ptp(c, axis=0).max()) / 1.0e5)  # keeps the packed cell keys in int64
    key = np.floor((c - low) / cell).astype(np.int64) + 1
    dims = key.max(axis=0) + 2
    flat = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
    order = np.argsort(flat, kind="stable")
    keys = flat[order]
    ids = np.arange(count, dtype=np.int64)
    first, second = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                near = flat + (dx * dims[1] + dy) * dims[2] + dz
                lo = np.searchsorted(keys, near, side="left")
                n = np.searchsorted(keys, near, side="right") - lo
                if not n.any():
                    continue
                i = np.repeat(ids, n)
                j = order[np.repeat(lo - np.cumsum(n) + n, n) + np.arange(int(n.sum()))]
                keep = i < j
                first.append(i[keep])
                second.append(j[keep])
    if not first:
        return empty, empty
    i, j = np.concatenate(first), np.concatenate(second)
    close = np.linalg.norm(c[i] - c[j], axis=1) < r[i] + r[j] + reach
    return i[close], j[close]
