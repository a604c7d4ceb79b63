"""Random tetrahedron pairs for the overlap and contact tests: overlapping at random, deep, vertex to
vertex, edge to edge, nested, identical and separated (numpy float64, vertices (n, 4, 3))."""

import numpy as np

EDGES = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
FACES = np.array([(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)])  # face j is opposite vertex j


def random_rotation(rng, n):
    """n random rotation matrices (n, 3, 3) from QR of Gaussian matrices."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[..., None, :]
    q[..., :, 0] *= np.sign(np.linalg.det(q))[..., None]
    return q


def rotvec_matrix(w):
    """Rotation matrices (n, 3, 3) of rotation vectors w (n, 3) (Rodrigues)."""
    w = np.atleast_2d(w)
    th = np.linalg.norm(w, axis=1)
    k = w / np.where(th > 0, th, 1.0)[:, None]
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def matrix_rotvec(R):
    """Rotation vectors (n, 3) of rotation matrices (n, 3, 3) with angles < pi."""
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)
    th = np.arccos(c)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.where(th > 1e-8, th / (2 * np.sin(np.maximum(th, 1e-8))), 0.5)
    return v * s[:, None]


def tet_volume(v):
    v = np.asarray(v, float)
    return np.abs(np.einsum("...i,...i", np.cross(v[..., 1, :] - v[..., 0, :], v[..., 2, :] - v[..., 0, :]),
                            v[..., 3, :] - v[..., 0, :])) / 6  # fmt: skip


def longest_edge(A, B):
    ea = np.linalg.norm(A[:, EDGES[:, 1]] - A[:, EDGES[:, 0]], axis=-1).max(axis=1)
    eb = np.linalg.norm(B[:, EDGES[:, 1]] - B[:, EDGES[:, 0]], axis=-1).max(axis=1)
    return np.maximum(ea, eb)


def random_tets(rng, n):
    """n well-shaped random tets (edges ~1) centred at the origin: distorted regular tets."""
    reg = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(8.0)
    out = np.empty((0, 4, 3))
    while out.shape[0] < n:
        m = n + 16
        v = np.einsum("nij,kj->nki", random_rotation(rng, m) * rng.uniform(0.7, 1.3, (m, 1, 3)), reg)
        v = np.einsum("nij,nkj->nki", random_rotation(rng, m), v + rng.normal(scale=0.08, size=(m, 4, 3)))
        lmax = longest_edge(v, v)
        out = np.concatenate([out, v[tet_volume(v) > 0.03 * lmax**3]])
    out = out[:n]
    return out - out.mean(axis=1, keepdims=True)


def place(rng, A, B, far=False):
    """Rotate each pair by a common random rotation; with ``far``, also scale it to ~5 mm and move it
    up to 0.1 m from the origin (float32 world coordinates as in a run)."""
    n = A.shape[0]
    R = random_rotation(rng, n)
    A = np.einsum("nij,nkj->nki", R, A)
    B = np.einsum("nij,nkj->nki", R, B)
    if far:
        off = rng.uniform(-0.1, 0.1, (n, 1, 3))
        A, B = 5e-3 * A + off, 5e-3 * B + off
    return A, B


def random_pairs(rng, n, reach):
    """B = a random tet moved by up to ``reach`` in a random direction from A's centre."""
    A, B = random_tets(rng, n), random_tets(rng, n)
    d = rng.normal(size=(n, 3))
    d *= (rng.uniform(0, reach, n) / np.linalg.norm(d, axis=1))[:, None]
    return A, B + d[:, None, :]


def apex_tets(rng, n):
    """Tets with vertex 0 at the origin as their unique highest point (the others 0.6-1 below)."""
    phi = np.linspace(0, 2 * np.pi, 4)[:3] + rng.uniform(-0.4, 0.4, (n, 3)) + rng.uniform(0, 2 * np.pi, (n, 1))
    rad = rng.uniform(0.4, 0.7, (n, 3))
    v = np.zeros((n, 4, 3))
    v[:, 1:, 0], v[:, 1:, 1], v[:, 1:, 2] = rad * np.cos(phi), rad * np.sin(phi), -rng.uniform(0.6, 1.0, (n, 3))
    return v


def ridge_tets(rng, n):
    """Tets whose edge 0-1 runs along x at z = 0 on top, the other two vertices on either side below."""
    v = np.zeros((n, 4, 3))
    v[:, 0, 0], v[:, 1, 0] = -rng.uniform(0.4, 0.6, n), rng.uniform(0.4, 0.6, n)
    v[:, 2] = np.c_[rng.uniform(-0.3, 0.3, n), -rng.uniform(0.4, 0.6, n), -rng.uniform(0.6, 1.0, n)]
    v[:, 3] = np.c_[rng.uniform(-0.3, 0.3, n), rng.uniform(0.4, 0.6, n), -rng.uniform(0.6, 1.0, n)]
    return v


def flip_z(v):
    """Mirror in z and swap two vertices (keeps a right-handed vertex order)."""
    w = v * np.array([1.0, 1.0, -1.0])
    return w[:, [1, 0, 2, 3]]


def vertex_vertex_pairs(rng, n, depth):
    """A's apex up at the origin, B's apex down at z = -depth (B above A): the tips overlap."""
    A = apex_tets(rng, n)
    B = flip_z(apex_tets(rng, n)) - np.array([0.0, 0.0, 1.0]) * np.asarray(depth).reshape(-1, 1, 1)
    return A, B


def edge_edge_pairs(rng, n, depth):
    """A's top edge along x, B's bottom edge turned by 0.3..pi-0.3 about z, ``depth`` below it."""
    A = ridge_tets(rng, n)
    B = flip_z(ridge_tets(rng, n))
    B = np.einsum("nij,nkj->nki", rotvec_matrix(np.c_[np.zeros((n, 2)), rng.uniform(0.3, np.pi - 0.3, n)]), B)
    return A, B - np.array([0.0, 0.0, 1.0]) * np.asarray(depth).reshape(-1, 1, 1)


def nested_pairs(rng, n):
    """B a randomly turned copy of A shrunk to 0.25 about A's centre, kept where it lies inside A
    (at least 1e-3 from A's faces)."""
    A, B = np.empty((0, 4, 3)), np.empty((0, 4, 3))
    while A.shape[0] < n:
        a = random_tets(rng, n)
        b = 0.25 * np.einsum("nij,nkj->nki", random_rotation(rng, n), a)
        inside = [np.all(halfspaces(x)[:, :3] @ y.T + halfspaces(x)[:, 3:] < -1e-3) for x, y in zip(a, b)]
        A, B = np.concatenate([A, a[inside]]), np.concatenate([B, b[inside]])
    return A[:n], B[:n]


def identical_pairs(rng, n):
    A = random_tets(rng, n)
    return A, A.copy()


def separated_pairs(rng, n):
    """A and B on either side of a random plane with a gap of 1e-3..0.3 (not only face planes)."""
    A, B = random_tets(rng, n), random_tets(rng, n)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    gap = rng.uniform(1e-3, 0.3, n)
    A = A - (np.einsum("nki,ni->nk", A, nrm).max(1) + gap / 2)[:, None, None] * nrm[:, None, :]
    B = B - (np.einsum("nki,ni->nk", B, nrm).min(1) - gap / 2)[:, None, None] * nrm[:, None, :]
    return A, B


def halfspaces(v):
    """Face half-spaces of a tet as scipy rows [n, -h] (n . x - h <= 0, n outward unit)."""
    rows = []
    for j, (i0, i1, i2) in enumerate(FACES):
        n = np.cross(v[i1] - v[i0], v[i2] - v[i0])
        n = -n if np.dot(n, v[j] - v[i0]) > 0 else n
        n = n / np.linalg.norm(n)
        rows.append(np.r_[n, -np.dot(n, v[i0])])
    return np.array(rows)
