"""Tests for the overlap-volume contact core (granwarp.kernels.overlap).

The kernel clips the faces of two tetrahedra (float32) and returns the overlap volume, its centroid
and the derivatives of the volume with respect to the rigid motion of B.  It is checked against:

1. a float64 oracle that shares no code with it: scipy's ``HalfspaceIntersection`` of the 8 face
   half-spaces (interior point from a Chebyshev-centre linear program) and the ``ConvexHull`` of the
   intersection's vertices (volume, centroid by a fan of tets).  These tests are skipped where scipy
   is not installed;
2. finite differences of the volume under translations and rotations of B (float64 oracle with a
   small step, and the float32 kernel itself with a larger one): the force and torque must be the
   volume's gradient;
3. the work of the force and torque around closed loops of B's pose (zero for a gradient; the
   common-plane law ``A d`` is compared).

Tolerances, relative to the pair size L (longest edge; the random tets have edges ~1, a third of them
is scaled to 5 mm and placed up to 0.1 m from the origin).  The oracle gets the kernel's float32
inputs.  The kernel works relative to the pair's midpoint; its vertices and clip points carry ~1e-7 L
of rounding, so the volume is off by ~1e-7 L times the overlap's surface: measured 1.7e-8 L^3
(asserted VOL_ATOL = 1e-7 L^3, about eps32 L^3); the first moment V (g - g_ref) 2.4e-9 L^4 beyond the
rounding of the centroid's world coordinates (asserted 2e-8 L^4 beyond 4 eps32 |g|); dV/dx 4e-8 L^2
and dV/dtheta 7e-9 L^3 against float64 central differences (asserted 1e-6); against central
differences of the float32 kernel itself (h = 1e-3 L, noise ~1e-8 L^3 / h and kinks of V'' within
a step) 9e-5 (asserted 5e-4).  Printed with ``pytest -s``.
"""

import numpy as np
import pytest
from helpers import DEVICES
from tet_pairs import (
    edge_edge_pairs,
    halfspaces,
    identical_pairs,
    longest_edge,
    matrix_rotvec,
    nested_pairs,
    place,
    random_pairs,
    random_rotation,
    random_tets,
    rotvec_matrix,
    separated_pairs,
    tet_volume,
    vertex_vertex_pairs,
)

from granwarp.contact import common_plane
from granwarp.kernels.overlap import halfspace_overlap, tet_overlap

try:
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection
except ImportError:  # the float64 oracle is optional: its tests are skipped
    linprog = None

needs_scipy = pytest.mark.skipif(linprog is None, reason="scipy not installed (float64 oracle)")


VOL_ATOL = 1e-7  # L^3
MOMENT_ATOL = 2e-8  # L^4: |V (g - g_ref)|, plus the float32 rounding of the world centroid, 4 eps32 |g|
GRAD_ATOL = 1e-6  # L^2: |dV/dx - oracle central difference|, h = 1e-5 L
TORQUE_ATOL = 1e-6  # L^3: |dV/dtheta - oracle central difference|
FD32_ATOL = 5e-4  # L^2 and L^3: against central differences of the float32 kernel, h = 1e-3 L
EPS32 = float(np.finfo(np.float32).eps)


# --------------------------------------------------------------------------------------
# float64 geometry helpers (independent of the kernel)
# --------------------------------------------------------------------------------------


def as32(v):
    return np.asarray(v, np.float32).astype(np.float64)


def oracle(hs):
    """Volume and centroid of the polytope {x : hs[:, :3] x + hs[:, 3] <= 0} in float64 (scipy)."""
    a, b = hs[:, :3], -hs[:, 3]
    scale = np.abs(b).max() + 1.0
    res = linprog(np.r_[0, 0, 0, -1.0], A_ub=np.c_[a, np.linalg.norm(a, axis=1)], b_ub=b,
                  bounds=[(None, None)] * 3 + [(0, None)])  # fmt: skip
    if res.status != 0 or res.x[3] <= 1e-9 * scale:
        return 0.0, np.zeros(3)
    pts = HalfspaceIntersection(hs, res.x[:3]).intersections
    hull = ConvexHull(pts)
    c0 = pts.mean(0)
    p = pts[hull.simplices] - c0
    v6 = np.abs(np.einsum("ni,ni->n", p[:, 0], np.cross(p[:, 1], p[:, 2]))) / 6
    return v6.sum(), c0 + (v6[:, None] * p.sum(1) / 4).sum(0) / v6.sum()


def oracle_tets(A, B):
    out = [oracle(np.vstack([halfspaces(a), halfspaces(b)])) for a, b in zip(A, B)]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def moved(B, c, shift=None, rot=None):
    """B (n, 4, 3) turned by the rotation vectors ``rot`` (n, 3) about the points c (n, 3), then shifted."""
    out = B
    if rot is not None:
        out = c[:, None, :] + np.einsum("nij,nkj->nki", rotvec_matrix(rot), B - c[:, None, :])
    if shift is not None:
        out = out + shift[:, None, :]
    return out


def kernel_fd(A, B, h, device):
    """Central differences of the float32 kernel's volume with steps h (n,): dV/dx_B and dV/dtheta_B
    (rotation about B's centre; angle steps h / L)."""
    n = A.shape[0]
    cb = B.mean(1)
    L = longest_edge(A, B)
    steps = []
    for kind, size in (("shift", h), ("rot", h / L)):
        for k in range(3):
            for sgn in (1.0, -1.0):
                d = np.zeros((n, 3))
                d[:, k] = sgn * size
                steps.append(moved(B, cb, **{kind: d}))
    vol = tet_overlap(np.tile(A, (12, 1, 1)), as32(np.concatenate(steps)), device=device)["volume"].reshape(12, n)
    g = (vol[0::2] - vol[1::2]) / 2
    return g[:3].T / h[:, None], g[3:].T / (h / L)[:, None]


# --------------------------------------------------------------------------------------
# the test sets
# --------------------------------------------------------------------------------------


def overlap_set(seed=0):
    """> 500 overlapping or near pairs: random (reach 0.9 L: shallow to deep), deep (reach 0.2 L),
    vertex-vertex and edge-edge (depth 0.01..0.3), nested and identical; a third of them scaled to
    5 mm at up to 0.1 m from the origin.  Returns A, B (float32-rounded, float64) and the kind labels."""
    rng = np.random.default_rng(seed)
    parts = [
        ("random", random_pairs(rng, 240, 0.9)),
        ("deep", random_pairs(rng, 80, 0.2)),
        ("vertex", vertex_vertex_pairs(rng, 100, rng.uniform(0.01, 0.3, 100))),
        ("edge", edge_edge_pairs(rng, 100, rng.uniform(0.01, 0.3, 100))),
        ("nested", nested_pairs(rng, 20)),
        ("identical", identical_pairs(rng, 20)),
    ]
    As, Bs, kinds = [], [], []
    for kind, (A, B) in parts:
        far = np.arange(A.shape[0]) % 3 == 0
        Af, Bf = place(rng, A[far], B[far], far=True)
        An, Bn = place(rng, A[~far], B[~far])
        As += [Af, An]
        Bs += [Bf, Bn]
        kinds += [kind] * A.shape[0]
    return as32(np.concatenate(As)), as32(np.concatenate(Bs)), np.array(kinds)


# --------------------------------------------------------------------------------------
# tet - tet
# --------------------------------------------------------------------------------------


@needs_scipy
@pytest.mark.parametrize("device", DEVICES)
def test_volume_and_centroid_match_float64_oracle(device):
    """Match the float64 half-space intersection in volume and centroid over 560 pairs."""
    A, B, kinds = overlap_set()
    L = longest_edge(A, B)
    r = tet_overlap(A, B, device=device)
    V_ref, g_ref = oracle_tets(A, B)
    assert (V_ref > 0).sum() >= 500
    dv = np.abs(r["volume"] - V_ref) / L**3
    dg = np.linalg.norm(r["centroid"] - g_ref, axis=1)
    world = 4 * EPS32 * np.linalg.norm(g_ref, axis=1)  # rounding of the centroid's world coordinates
    dm = np.maximum(dg - world, 0) * V_ref / L**4
    on = V_ref > 1e-3 * L**3
    print(f"\nvolume: max |dV| {dv.max():.1e} L^3, max relative {np.max(dv[on] * L[on]**3 / V_ref[on]):.1e} "
          f"(V > 1e-3 L^3); first moment beyond world rounding: max {dm.max():.1e} L^4; centroid max "
          f"{np.max(dg[on] / L[on]):.1e} L (V > 1e-3 L^3, world rounding included)")  # fmt: skip
    assert dv.max() < VOL_ATOL
    assert dm.max() < MOMENT_ATOL
    # the kinds where the common-plane area is 0 still get a volume
    for kind in ("vertex", "edge"):
        assert np.all(r["volume"][kinds == kind] > 0)


@pytest.mark.parametrize("device", DEVICES)
def test_nested_and_identical_tets_have_full_volume_and_no_force(device):
    """Give the inner tet's volume and centroid, and no force, for nested and identical tets."""
    rng = np.random.default_rng(1)
    A, B = nested_pairs(rng, 40)
    Ai = random_tets(rng, 40)
    A, B = np.concatenate([A, Ai]), np.concatenate([B, Ai])
    A, B = place(rng, A, B, far=True)
    A, B = as32(A), as32(B)
    L = longest_edge(A, B)
    r = tet_overlap(A, B, device=device)
    np.testing.assert_allclose(r["volume"] / L**3, tet_volume(B) / L**3, atol=VOL_ATOL)
    assert np.all(np.linalg.norm(r["centroid"] - B.mean(1), axis=1) < 1e-5 * L)
    # the volume does not change under small motions: the gradient is zero (up to round-off)
    assert np.all(np.linalg.norm(r["force_b"], axis=1) < 1e-5 * L**2)
    assert np.all(np.linalg.norm(r["torque_b"], axis=1) < 1e-5 * L**3)


@needs_scipy
@pytest.mark.parametrize("device", DEVICES)
def test_force_and_torque_are_volume_gradient_float64(device):
    """Match float64 central differences of the oracle volume under translations and rotations of B."""
    rng = np.random.default_rng(2)
    A, B, kinds = overlap_set(seed=3)
    pick = np.concatenate([np.flatnonzero(kinds == k)[:m] for k, m in (("random", 40), ("deep", 10),
                                                                      ("vertex", 15), ("edge", 15))])  # fmt: skip
    pick = pick[tet_overlap(A[pick], B[pick], device=device)["volume"][:] > 0]  # overlapping ones
    A, B = A[pick], B[pick]
    # unit scale (the oracle's step h = 1e-5 needs no world offset)
    A, B = A - A.mean(1, keepdims=True), B - A.mean(1, keepdims=True)
    A, B = place(rng, A / longest_edge(A, B)[:, None, None], B / longest_edge(A, B)[:, None, None])
    A, B = as32(A), as32(B)
    n, h = A.shape[0], 1e-5
    r = tet_overlap(A, B, device=device)
    cb = B.mean(1)
    grad_x, grad_t = np.zeros((n, 3)), np.zeros((n, 3))
    for k in range(3):
        d = np.zeros((n, 3))
        d[:, k] = h
        grad_x[:, k] = (oracle_tets(A, moved(B, cb, shift=d))[0] - oracle_tets(A, moved(B, cb, shift=-d))[0]) / (2 * h)
        grad_t[:, k] = (oracle_tets(A, moved(B, cb, rot=d))[0] - oracle_tets(A, moved(B, cb, rot=-d))[0]) / (2 * h)
    ex = np.linalg.norm(r["force_b"] + grad_x, axis=1)  # F_B = -dV/dx_B (k = 1)
    et = np.linalg.norm(r["torque_b"] + grad_t, axis=1)
    print(f"\nforce vs -dV/dx: max {ex.max():.2e} L^2 (|F| {np.linalg.norm(grad_x, axis=1).min():.2e}"
          f"..{np.linalg.norm(grad_x, axis=1).max():.2e}); torque vs -dV/dtheta: max {et.max():.2e} L^3")  # fmt: skip
    assert ex.max() < GRAD_ATOL
    assert et.max() < TORQUE_ATOL
    # the torque on A about its centre is the rotation gradient of A: angular momentum balance
    F = r["force_b"]
    bal = r["torque_a"] + r["torque_b"] + np.cross(A.mean(1), -F) + np.cross(cb, F)
    assert np.abs(bal).max() < 1e-5


@pytest.mark.parametrize("device", DEVICES)
def test_force_and_torque_are_volume_gradient_float32(device):
    """Match central differences of the kernel's own volume (h = 1e-3 L) over 540 pairs."""
    A, B, kinds = overlap_set(seed=4)
    # identical tets sit at the volume's maximum, where it has a kink and no gradient
    A, B = A[kinds != "identical"], B[kinds != "identical"]
    L = longest_edge(A, B)
    r = tet_overlap(A, B, device=device)
    gx, gt = kernel_fd(A, B, 1e-3 * L, device)
    ex = np.linalg.norm(r["force_b"] + gx, axis=1) / L**2
    et = np.linalg.norm(r["torque_b"] + gt, axis=1) / L**3
    print(f"\nfloat32 differences: force {np.median(ex):.1e} median, {ex.max():.1e} max L^2; torque "
          f"{np.median(et):.1e} median, {et.max():.1e} max L^3")  # fmt: skip
    assert ex.max() < FD32_ATOL
    assert et.max() < FD32_ATOL


def vertex_depths(A, B):
    """float64 depth inside the other tet of each of the 8 vertices (n, 8) (B's four in A, then A's
    in B): the smooth minimum ``(sum_j h_j^-4)^(-1/4)`` of its distances ``h_j`` to the other's face
    planes where all are positive (inside), else the nearest plane's signed distance (<= 0)."""
    depth = np.zeros((A.shape[0], 8))
    for k, (a, b) in enumerate(zip(A, B)):
        for half, (outer, inner) in enumerate(((a, b), (b, a))):
            hs = halfspaces(outer)
            h = -(inner @ hs[:, :3].T + hs[:, 3])  # (vertex, plane) distances, positive inside
            inside = h.min(axis=1) > 0
            soft = np.sum(np.where(inside[:, None], h, 1.0) ** -4.0, axis=1) ** -0.25
            depth[k, 4 * half : 4 * half + 4] = np.where(inside, soft, h.min(axis=1))
    return depth


def contraharmonic(depth):
    """float64 ``sum d^3 / sum d^2`` over the positive entries of each row of ``depth`` (0 where none)."""
    d = np.maximum(depth, 0.0)
    s2 = (d**2).sum(axis=1)
    return np.where(s2 > 0, (d**3).sum(axis=1) / np.where(s2 > 0, s2, 1.0), 0.0)


def vertex_depth(A, B):
    """float64 vertex depth (n,) of the pairs: the contraharmonic mean of the depths of the vertices
    inside the other tet (0 where none is inside)."""
    return contraharmonic(vertex_depths(A, B))


@pytest.mark.parametrize("device", DEVICES)
def test_vertex_depth_and_its_gradient(device):
    """Match the vertex depth with a float64 oracle over the overlap set, and its gradient
    (``depth_gradient``, ``depth_moment``) with central differences of that depth under translations
    and rotations of B, pairs with several vertices inside at nearly equal depths included."""
    A, B, kinds = overlap_set(seed=6)
    L = longest_edge(A, B)
    r = tet_overlap(A, B, device=device)
    ref = vertex_depth(A, B)
    on = r["volume"] > 0
    # beyond the float32 rounding of the pair's world position (the kernel works about their midpoint)
    world = 8 * EPS32 * np.abs(np.concatenate([A, B], axis=1)).max(axis=(1, 2))
    err = (np.abs(r["depth"] - ref)[on] - world[on]) / L[on]
    print(f"\nvertex depth: {np.count_nonzero(ref[on] > 0)} of {on.sum()} overlaps have one inside; depth error max {err.max():.1e} L")
    assert err.max() < 1e-6
    assert np.all(r["depth"][~on] == 0.0)
    # the gradient has no kink where two vertices are equally deep or a vertex equally near two faces
    # (the deepest vertex's depth has one there): where a vertex is inside by 1% of L or more
    depth = vertex_depths(A, B)
    clear = on & (ref > 1e-2 * L)
    top = np.sort(depth, axis=1)
    ties = clear & (top[:, -2] > 0.0) & (top[:, -1] - top[:, -2] < 5e-2 * L)
    assert clear.sum() > 40 and ties.sum() > 0
    A, B, L, r = A[clear], B[clear], L[clear], {k: v[clear] for k, v in r.items()}
    n, h = A.shape[0], 1e-5 * L
    cb = B.mean(1)
    for k in range(3):
        d = np.zeros((n, 3))
        d[:, k] = h
        gx = (vertex_depth(A, moved(B, cb, shift=d)) - vertex_depth(A, moved(B, cb, shift=-d))) / (2 * h)
        t = d / L[:, None]
        gt = (vertex_depth(A, moved(B, cb, rot=t)) - vertex_depth(A, moved(B, cb, rot=-t))) / (2 * h / L)
        # d depth = -depth_gradient . delta_x and -(depth_moment + (centroid - c_B) x depth_gradient) . delta_theta
        assert np.abs(gx + r["depth_gradient"][:, k]).max() < 1e-4
        moment = r["depth_moment"] + np.cross(r["centroid"] - cb, r["depth_gradient"])
        assert (np.abs(gt + moment[:, k]) / L).max() < 1e-4
    # walls: the vertices behind the plane, their pushes along the wall's normal
    T, P, N = wall_set(13)
    w = halfspace_overlap(T, P, N, device=device)
    nn = N / np.linalg.norm(N, axis=1)[:, None]
    behind = np.einsum("ni,ni->n", P, nn)[:, None] - np.einsum("nki,ni->nk", T, nn)
    hit = w["volume"] > 0
    assert hit.sum() > 0.5 * len(T)
    np.testing.assert_allclose(w["depth"][hit], contraharmonic(behind)[hit], atol=1e-6 * longest_edge(T, T).max() + 8 * EPS32 * 0.2)
    # d depth / d(plane offset) = sum of the weights
    h = 1e-6
    up = contraharmonic(behind + h)
    down = contraharmonic(behind - h)
    weight = (up - down) / (2 * h)
    ok = hit & (np.min(np.abs(behind), axis=1) > 1e-4)
    np.testing.assert_allclose(w["depth_gradient"][ok], weight[ok, None] * nn[ok], atol=1e-4)


@pytest.mark.parametrize("device", DEVICES)
def test_every_overlap_gets_a_force_where_common_plane_area_may_be_zero(device):
    """Push every overlapping, non-nested pair apart, vertex-vertex and edge-edge overlaps included."""
    A, B, kinds = overlap_set(seed=5)
    r = tet_overlap(A, B, device=device)
    L = longest_edge(A, B)
    active = ~np.isin(kinds, ["nested", "identical"]) & (r["volume"] > 0)
    assert active.sum() > 400
    F = r["force_b"][active]
    assert np.all(np.linalg.norm(F, axis=1) > 1e-6 * L[active] ** 2)
    # moving B a little along the force separates the pair: the volume drops by the step times the area
    h = 1e-4 * L[active]
    V1 = tet_overlap(A[active], as32(B[active] + (h[:, None] * r["normal"][active])[:, None, :]), device=device)
    drop = (r["volume"][active] - V1["volume"]) / (h * r["area"][active])
    assert np.all(np.abs(drop - 1) < 0.05)
    # shallow overlaps push B away from A along the centroid line (deep ones need not)
    dc = B.mean(1) - A.mean(1)
    shallow = r["volume"][active] < 1e-2 * L[active] ** 3
    assert np.all(np.einsum("ni,ni->n", F, dc[active])[shallow] > 0)
    for kind in ("vertex", "edge"):
        assert np.all(r["area"][kinds == kind] > 0)
    _, _, _, area_cp = common_plane(A, B, device=device)
    print(f"\ncommon-plane area 0 in {(area_cp[active] == 0).sum()} of {active.sum()} overlapping pairs")


@pytest.mark.parametrize("device", DEVICES)
def test_separated_pairs_give_exact_zeros(device):
    """Return exactly zero volume, force and torque for pairs separated by any plane."""
    rng = np.random.default_rng(6)
    A, B = separated_pairs(rng, 200)
    Av, Bv = vertex_vertex_pairs(rng, 50, -rng.uniform(1e-3, 0.1, 50))
    Ae, Be = edge_edge_pairs(rng, 50, -rng.uniform(1e-3, 0.1, 50))
    A, B = np.concatenate([A, Av, Ae]), np.concatenate([B, Bv, Be])
    A, B = place(rng, A, B, far=True)
    r = tet_overlap(as32(A), as32(B), device=device)
    for key in ("volume", "area", "twist", "normal", "torque", "force_b", "torque_a", "torque_b"):
        assert np.all(r[key] == 0.0), key


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("delta", [0.0, 1e-3, 0.05])
def test_face_sharing_tets(device, delta):
    """Give zero for two tets touching on a shared face, and the slab volume when pushed together."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.9, 0.0], [0.4, 0.3, -0.8]])
    w = np.array([v[0], v[2], v[1], [0.35, 0.4, 0.7]]) - np.array([0.0, 0.0, delta])
    R = random_rotation(np.random.default_rng(7), 1)[0]
    scale, off = 5e-3, np.array([0.05, -0.03, 0.08])  # a 5 mm pair in world coordinates
    A, B = as32(scale * v @ R.T + off)[None], as32(scale * w @ R.T + off)[None]
    r = tet_overlap(A, B, device=device)
    if delta == 0.0:
        for key in ("volume", "area", "force_b", "torque_b"):
            assert np.all(r[key] == 0.0), key
        return
    # both tets' sections below / above the shared triangle lie inside it: V <= area * delta, and
    # for a small push V ~ area * delta with the force along the face normal, of the face's area
    face = 0.5 * np.linalg.norm(np.cross(v[1] - v[0], v[2] - v[0]))
    V = r["volume"][0] / scale**3
    assert 0 < V <= face * delta * (1 + 1e-4)
    np.testing.assert_allclose(r["normal"][0], R @ [0.0, 0.0, 1.0], atol=0.02)  # A below, B above
    if delta <= 1e-3:
        assert abs(V / (face * delta) - 1) < 0.01
        assert abs(r["area"][0] / (face * scale**2) - 1) < 0.01


@pytest.mark.parametrize("device", DEVICES)
def test_torque_point_form_and_twist(device):
    """Reproduce the torque by point and twist, zero twist at a wall, non-zero twist for crossed edges."""
    rng = np.random.default_rng(8)
    A, B = edge_edge_pairs(rng, 100, rng.uniform(0.05, 0.3, 100))
    A, B = place(rng, A, B)
    r = tet_overlap(as32(A), as32(B), device=device)
    S = r["area"][:, None] * r["normal"]
    rebuilt = np.cross(r["point"] - r["centroid"], S) + r["twist"][:, None] * r["normal"]
    assert np.abs(rebuilt - r["torque"]).max() < 1e-6
    # crossed edges lose overlap when turned about the normal: a couple no contact point gives
    assert np.median(np.abs(r["twist"])) > 1e-4
    w = halfspace_overlap(as32(A), np.zeros(3), np.array([0.3, -0.2, 1.0]), device=device)
    on = w["area"] > 0
    assert on.sum() > 50 and np.abs(w["twist"][on]).max() < 1e-6


def loop_pose(s, amp_x, amp_t, e):
    """A closed loop of B's pose at parameters s in [0, 1]: displacement (n, 3) and rotation vector
    (n, 3), built from the orthonormal directions ``e`` with amplitudes ``amp_x``, ``amp_t``."""
    ph = 2 * np.pi * np.asarray(s)[:, None]
    x = amp_x[0] * np.sin(ph) * e[0] + amp_x[1] * (1 - np.cos(ph)) * e[1] + amp_x[2] * np.sin(2 * ph) * e[2]
    t = amp_t[0] * np.sin(ph) * e[1] + amp_t[1] * np.sin(2 * ph) * e[2] + amp_t[2] * (1 - np.cos(ph)) * e[0]
    return x, t


@pytest.mark.parametrize("device", DEVICES)
def test_loop_work_vanishes_unlike_common_plane(device):
    """Do no net work around closed loops of B's pose (translation and rotation), unlike kn A d."""
    rng = np.random.default_rng(9)
    nloop, nstep = 6, 400
    A, B = place(rng, *random_pairs(rng, nloop, 0.45))
    s = np.arange(nstep + 1) / nstep
    sm = (np.arange(nstep) + 0.5) / nstep  # midpoints: the force of each step
    ratios, ratios_cp = [], []
    for i in range(nloop):
        e = random_rotation(rng, 1)[0]
        amp_x, amp_t = rng.uniform(0.05, 0.12, 3), rng.uniform(0.1, 0.3, 3)
        x, th = loop_pose(s, amp_x, amp_t, e)
        R = rotvec_matrix(th)
        dx = np.diff(x, axis=0)
        dth = matrix_rotvec(R[1:] @ R[:-1].transpose(0, 2, 1))  # world-frame rotation increments
        xm, tm = loop_pose(sm, amp_x, amp_t, e)
        c = B[i].mean(0)
        Bm = as32(c + xm[:, None, :] + np.einsum("nij,kj->nki", rotvec_matrix(tm), B[i] - c))
        Am = as32(np.repeat(A[i][None], nstep, axis=0))
        r = tet_overlap(Am, Bm, device=device)
        assert np.all(r["volume"] > 0), "the loop must stay in contact"
        w = np.einsum("ni,ni->n", r["force_b"], dx) + np.einsum("ni,ni->n", r["torque_b"], dth)
        ratios.append(abs(w.sum()) / np.abs(w).sum())
        n_cp, d_cp, p_cp, a_cp = common_plane(Am, Bm, device=device)
        f_cp = (a_cp * np.maximum(d_cp, 0))[:, None] * n_cp
        t_cp = np.cross(p_cp - Bm.mean(1), f_cp)
        w_cp = np.einsum("ni,ni->n", f_cp, dx) + np.einsum("ni,ni->n", t_cp, dth)
        ratios_cp.append(abs(w_cp.sum()) / np.abs(w_cp).sum())
    print(f"\nloop work / work of the legs: volume law max {max(ratios):.1e}, common plane "
          f"{np.median(ratios_cp):.1e} median, {max(ratios_cp):.1e} max")  # fmt: skip
    assert max(ratios) < 1e-3
    assert np.median(ratios_cp) > 10 * max(ratios)


def collide(A, B, d, law, k, v0, dt, t_end, device):
    """Velocity Verlet (float64) of unit-mass tets B thrown at fixed tets A along -d, rotation locked:
    returns the final kinetic energies, the largest |E - E0| / E0 on the way (E with the potential k V
    for the volume law, kinetic alone for the common plane), and which pairs have separated."""
    n = A.shape[0]

    def force(x):
        Bx = as32(B + x[:, None, :])
        if law == "volume":
            r = tet_overlap(A, Bx, device=device)
            return k * r["force_b"], k * r["volume"]
        nrm, depth, _, area = common_plane(A, Bx, device=device)
        return k * (area * np.maximum(depth, 0))[:, None] * nrm, np.zeros(n)

    x, v = np.zeros((n, 3)), -v0 * d
    e0 = 0.5 * (v**2).sum(1)
    F, W = force(x)
    dev = np.zeros(n)
    for _ in range(round(t_end / dt)):
        v += 0.5 * dt * F
        x += dt * v
        F, W = force(x)
        v += 0.5 * dt * F
        dev = np.maximum(dev, np.abs(0.5 * (v**2).sum(1) + W - e0) / e0)
    return 0.5 * (v**2).sum(1) / e0, dev, np.all(F == 0, axis=1)


@pytest.mark.parametrize("device", DEVICES)
def test_collision_conserves_energy_unlike_common_plane(device):
    """Bounce tets off each other with W = k V in velocity Verlet and get the kinetic energy back."""
    rng = np.random.default_rng(13)
    A, B = random_tets(rng, 16), random_tets(rng, 16)
    d = rng.normal(size=(16, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    gap = np.einsum("nki,ni->nk", A, d).max(1) - np.einsum("nki,ni->nk", B, d).min(1) + 5e-3
    A, B = as32(A), as32(B + gap[:, None, None] * d[:, None, :])  # B 5e-3 beyond A along d
    ke, dev, out = collide(A, B, d, "volume", 20.0, 0.1, 0.01, 6.0, device)
    ke_cp, _, out_cp = collide(A, B, d, "common_plane", 20.0, 0.1, 0.01, 6.0, device)
    print(f"\nvolume law: |KE_end / KE_0 - 1| max {np.abs(ke - 1).max():.1e}, |E - E0| / E0 on the way max "
          f"{dev.max():.1e}; common plane: |KE_end / KE_0 - 1| median {np.median(np.abs(ke_cp - 1)[out_cp]):.1e} "
          f"({out_cp.sum()} of 16 separated)")  # fmt: skip
    assert np.all(out)
    assert np.abs(ke - 1).max() < 1e-4  # measured 2.4e-6 (dt = 0.01), 5.7e-7 (dt = 0.005)
    assert dev.max() < 2e-3  # measured 3.0e-4: the O(dt^2) oscillation of Verlet in the contact
    assert out_cp.sum() >= 2 and np.median(np.abs(ke_cp - 1)[out_cp]) > 100 * np.abs(ke - 1).max()


@pytest.mark.parametrize("device", DEVICES)
def test_degenerate_inputs_stay_finite(device):
    """Return finite numbers and zero volume for flat and collapsed tets."""
    rng = np.random.default_rng(10)
    A = random_tets(rng, 6)
    B = A.copy()
    B[0, 3] = B[0, :3].mean(0)  # flat
    B[1, 1] = B[1, 0]  # two coincident vertices
    B[2] = B[2, 0]  # a point
    B[3, 3] = 0.5 * (B[3, 0] + B[3, 1])  # a vertex on an edge
    B[4] = 0.0
    B[5] = A[5] * np.array([1.0, 1.0, 0.0])  # flattened onto a plane
    r = tet_overlap(A, B, device=device)
    for key, val in r.items():
        assert np.all(np.isfinite(val)), key
    assert np.all(r["volume"] < 1e-6)


# --------------------------------------------------------------------------------------
# tet - wall
# --------------------------------------------------------------------------------------


def wall_set(seed):
    """Random tets against random walls, penetration 0.01..0.9 of the tet's height (some far)."""
    rng = np.random.default_rng(seed)
    n = 200
    T = random_tets(rng, n)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    proj = np.einsum("nki,ni->nk", T, nrm)
    pen = rng.uniform(0.01, 0.9, n) * (proj.max(1) - proj.min(1))
    point = (proj.min(1) + pen)[:, None] * nrm
    far = np.arange(n) % 3 == 0
    off = rng.uniform(-0.1, 0.1, (n, 3))
    T[far] = 5e-3 * T[far] + off[far, None, :]
    point[far] = 5e-3 * point[far] + off[far]
    return as32(T), as32(point), as32(nrm)


@needs_scipy
@pytest.mark.parametrize("device", DEVICES)
def test_wall_overlap_matches_oracle_and_gradient(device):
    """Match the oracle volume and centroid and differences of it for a tet cut by a wall."""
    T, P, N = wall_set(11)
    L = longest_edge(T, T)
    w = halfspace_overlap(T, P, N, device=device)
    ref = [oracle(np.vstack([halfspaces(t), np.r_[n, -np.dot(n, p)]])) for t, p, n in zip(T, P, N)]
    V_ref = np.array([x[0] for x in ref])
    g_ref = np.array([x[1] for x in ref])
    assert np.all(np.abs(w["volume"] - V_ref) < VOL_ATOL * L**3)
    world = 4 * EPS32 * np.linalg.norm(g_ref, axis=1)
    assert np.all(np.maximum(np.linalg.norm(w["centroid"] - g_ref, axis=1) - world, 0) * V_ref < MOMENT_ATOL * L**4)
    # the force is the section area along the wall normal; the volume grows by it per unit depth
    np.testing.assert_allclose(w["normal"], N / np.linalg.norm(N, axis=1)[:, None], atol=1e-6)
    h = 1e-5 * L

    def vol(p):
        return np.array([oracle(np.vstack([halfspaces(t), np.r_[n, -np.dot(n, q)]]))[0] for t, q, n in zip(T, p, N)])

    fd = (vol(P + h[:, None] * N) - vol(P - h[:, None] * N)) / (2 * h)
    print(f"\nwall: section area vs d V / d depth: max {np.max(np.abs(fd - w['area']) / L**2):.1e} L^2")
    assert np.all(np.abs(fd - w["area"]) < GRAD_ATOL * L**2)


@pytest.mark.parametrize("device", DEVICES)
def test_wall_torque_is_rotation_gradient(device):
    """Match differences of the wall overlap volume under rotations of the tet about its centre."""
    T, P, N = wall_set(12)
    L = longest_edge(T, T)
    w = halfspace_overlap(T, P, N, device=device)
    c = T.mean(1)
    n = T.shape[0]
    for k in range(3):
        d = np.zeros((n, 3))
        d[:, k] = 1e-3
        Vp = halfspace_overlap(moved(T, c, rot=d), P, N, device=device)["volume"]
        Vm = halfspace_overlap(moved(T, c, rot=-d), P, N, device=device)["volume"]
        assert np.all(np.abs(w["torque"][:, k] + (Vp - Vm) / 2e-3) < FD32_ATOL * L**3)
    # the force acts through the section: torque = (x - c) x F for a point on the central axis
    assert np.allclose(np.cross(w["point"] - c, w["force"]), w["torque"], atol=1e-6 * L.max() ** 3)


@pytest.mark.parametrize("device", DEVICES)
def test_wall_separated_and_flat_contact(device):
    """Give exact zeros off the wall and the face area for a face pushed flat into it."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.9, 0.0], [0.3, 0.3, 0.8]])
    T = np.stack([v + [0, 0, 1e-3], v + [0, 0, 0.0], v - [0, 0, 1e-3], v - [0, 0, 0.1]])
    w = halfspace_overlap(as32(T), np.zeros(3), np.array([0.0, 0.0, 1.0]), device=device)
    assert w["volume"][0] == 0.0 and w["area"][0] == 0.0 and np.all(w["force"][0] == 0.0)
    assert w["volume"][1] == 0.0 and np.all(w["force"][1] == 0.0)
    # a pyramid of base `face` and height H = 0.8 dipped by h: frustum volume, section at the wall
    face, H, h = 0.5 * 0.9, 0.8, 1e-3
    assert abs(w["volume"][2] / (face * (h - h**2 / H + h**3 / (3 * H**2))) - 1) < 1e-5
    assert abs(w["area"][2] / (face * (1 - h / H) ** 2) - 1) < 1e-6
    np.testing.assert_allclose(w["force"][2], [0, 0, w["area"][2]], atol=1e-7)
    # section area ~ (1 - u / H)^2 at the height u = z + h above the dipped face
    i0, i1 = h - h**2 / H + h**3 / (3 * H**2), h**2 / 2 - 2 * h**3 / (3 * H) + h**4 / (4 * H**2)
    assert abs(w["centroid"][2][2] - (i1 / i0 - h)) < 1e-4 * h
