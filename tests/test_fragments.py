"""Tests for granwarp.fragments: connected components, fragment measures and sieving."""

from __future__ import annotations

import itertools
import json
import os
from collections import deque

import numpy as np
import pytest

from granwarp.errors import ConfigError
from granwarp.fragments import (
    DEFAULT_APERTURES_MM,
    SIEVE_RULES,
    connected_components,
    find_fragments,
    grain_layers,
    passes_sieve,
    sieve,
    sieve_summary,
    t10,
)
from granwarp.reports import plot_sieve, write_fragments_csv, write_sieve_csv

# ----------------------------------------------------------------------------------
# Test geometry helpers
# ----------------------------------------------------------------------------------


def box_mesh(nx, ny, nz, size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)):
    """Structured box of tets: each grid cell split into 6 Kuhn tets (conforming).

    Returns points (P, 3) and tets (T, 4) node indices.
    """
    gx, gy, gz = (np.linspace(0.0, s, n + 1) for s, n in zip(size, (nx, ny, nz)))
    X, Y, Z = np.meshgrid(gx, gy, gz, indexing="ij")
    points = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1) + np.asarray(origin)

    def node(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    I, J, K = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    I, J, K = I.ravel(), J.ravel(), K.ravel()
    tets = []
    for perm in itertools.permutations(range(3)):
        step = np.zeros(3, dtype=int)
        corners = [node(I, J, K)]
        for axis in perm:
            step[axis] = 1
            corners.append(node(I + step[0], J + step[1], K + step[2]))
        tets.append(np.stack(corners, axis=1))
    return points, np.concatenate(tets, axis=0)


def box_mesh5(nx, ny, nz, size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)):
    """Structured box of tets: each cell split into 5 tets, orientation alternating by cell parity.

    With even nx, ny, nz every vertex pattern is mirror-symmetric, so even the plain
    vertex covariance has its axes along the box edges.
    """
    points, _ = box_mesh(nx, ny, nz, size, origin)
    I, J, K = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    I, J, K = I.ravel(), J.ravel(), K.ravel()
    offsets = np.array(list(itertools.product((0, 1), repeat=3)))  # local corners
    even = offsets.sum(axis=1) % 2 == 0

    def split(center_set):
        centre = offsets[center_set]
        tets = [centre]
        for o in offsets[~center_set]:  # corner tet: a corner and its 3 edge neighbours
            nb = centre[np.abs(centre - o).sum(axis=1) == 1]
            tets.append(np.vstack([o, nb]))
        return np.stack(tets)  # (5, 4, 3)

    cells = np.stack([I, J, K], axis=1)
    out = []
    for parity, local in ((0, split(even)), (1, split(~even))):
        sel = cells[(I + J + K) % 2 == parity]
        g = sel[:, None, None, :] + local[None]  # (C, 5, 4, 3)
        out.append(((g[..., 0] * (ny + 1) + g[..., 1]) * (nz + 1) + g[..., 2]).reshape(-1, 4))
    return points, np.concatenate(out)


def face_pairs(tets):
    """Pairs (B, 2) of tets sharing a face, found by sorting the tets' faces."""
    faces = np.sort(tets[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]], axis=2).reshape(-1, 3)
    owner = np.repeat(np.arange(tets.shape[0]), 4)
    order = np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))
    f, o = faces[order], owner[order]
    same = np.all(f[1:] == f[:-1], axis=1)
    return np.stack([o[:-1][same], o[1:][same]], axis=1)


def tet_volumes(vertices):
    """Unsigned volumes of tets given as (T, 4, 3) vertex coordinates."""
    a, b, c, d = (vertices[:, i] for i in range(4))
    return np.abs(np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)) / 6.0


def grain_from_mesh(points, tets, density=2650.0):
    """Block vertices, volumes, masses and beams of one grain made of ``tets``."""
    verts = points[tets]
    vol = tet_volumes(verts)
    return verts, vol, density * vol, face_pairs(tets)


def sphere_mesh(diameter=1.0, size=0.15):
    """A gmsh tet mesh of a sphere centred at the origin: points (P, 3), tets (T, 4)."""
    gmsh = pytest.importorskip("gmsh")
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("sphere")
        gmsh.model.occ.addSphere(0.0, 0.0, 0.0, diameter / 2.0)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.model.mesh.generate(3)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, elem_nodes = gmsh.model.mesh.getElementsByType(4)
    finally:
        gmsh.finalize()
    index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(tags.shape[0])
    return coords.reshape(-1, 3), index[elem_nodes.astype(np.int64).reshape(-1, 4)]


def several_grains(count=6, n=3, seed=0):
    """``count`` small cubic grains stacked in a column (each its own grain), no inter-grain beams."""
    rng = np.random.default_rng(seed)
    verts, vols, masses, grains, beams, centers = [], [], [], [], [], []
    offset = 0
    for g in range(count):
        side = 0.01 * (1.0 + 0.5 * rng.random())
        origin = np.array([0.0, 0.0, 0.02 * g])
        p, t = box_mesh(n, n, n, (side, side, side), origin)
        v, vol, m, b = grain_from_mesh(p, t, density=2000.0 + 1000.0 * rng.random())
        verts.append(v)
        vols.append(vol)
        masses.append(m)
        grains.append(np.full(t.shape[0], g))
        beams.append(b + offset)
        centers.append(origin + side / 2.0)
        offset += t.shape[0]
    return (
        np.concatenate(verts), np.concatenate(vols), np.concatenate(masses),
        np.concatenate(grains), np.concatenate(beams), np.array(centers),
    )


def bfs_components(n, edges):
    """Reference labels by breadth-first search, ordered by smallest member."""
    adj = [[] for _ in range(n)]
    for u, v in edges:
        adj[u].append(v)
        adj[v].append(u)
    labels = np.full(n, -1, dtype=np.int64)
    next_label = 0
    for s in range(n):
        if labels[s] >= 0:
            continue
        labels[s] = next_label
        queue = deque([s])
        while queue:
            u = queue.popleft()
            for v in adj[u]:
                if labels[v] < 0:
                    labels[v] = next_label
                    queue.append(v)
        next_label += 1
    return labels


# ----------------------------------------------------------------------------------
# connected_components
# ----------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_connected_components_matches_bfs(seed):
    """Check that the labels equal a BFS reference on random graphs of a few thousand nodes."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2000, 5000))
    e = int(n * rng.uniform(0.3, 1.5))  # around the percolation threshold: many components
    edges = rng.integers(0, n, size=(e, 2))
    mask = rng.random(e) < 0.8
    labels = connected_components(n, edges, mask)
    expected = bfs_components(n, edges[mask])
    np.testing.assert_array_equal(labels, expected)
    assert labels.dtype == np.int64


def test_connected_components_shuffled_chain_and_mask():
    """Check that a shuffled chain is one component and that masking one edge splits it in two."""
    rng = np.random.default_rng(5)
    n = 3000
    perm = rng.permutation(n)
    edges = np.stack([perm[:-1], perm[1:]], axis=1)
    assert np.all(connected_components(n, edges) == 0)
    mask = np.ones(n - 1, dtype=bool)
    mask[1234] = False
    labels = connected_components(n, edges, mask)
    np.testing.assert_array_equal(labels, bfs_components(n, edges[mask]))
    assert labels.max() == 1


def test_connected_components_edge_cases():
    """Check isolated nodes, empty graphs, self loops, duplicate edges and bad endpoints."""
    np.testing.assert_array_equal(connected_components(4, np.zeros((0, 2), int)), [0, 1, 2, 3])
    assert connected_components(0, []).shape == (0,)
    edges = np.array([[2, 2], [3, 1], [1, 3], [3, 1]])
    np.testing.assert_array_equal(connected_components(5, edges), [0, 1, 2, 1, 3])
    np.testing.assert_array_equal(connected_components(5, edges, [1, 0, 0, 0]), [0, 1, 2, 3, 4])
    with pytest.raises(ValueError):
        connected_components(3, [[0, 3]])
    with pytest.raises(ValueError):
        connected_components(3, [[0, 1]], [True, False])


def test_connected_components_million_nodes():
    """Check that a 10^6-node shuffled chain and a 10^6-node random graph finish quickly."""
    rng = np.random.default_rng(7)
    n = 1_000_000
    perm = rng.permutation(n)
    labels = connected_components(n, np.stack([perm[:-1], perm[1:]], axis=1))
    assert labels.max() == 0
    edges = rng.integers(0, n, size=(2 * n, 2))
    mask = rng.random(2 * n) < 0.5
    labels = connected_components(n, edges, mask)
    # Every active edge joins two nodes of the same component; labels are contiguous.
    assert np.all(labels[edges[mask, 0]] == labels[edges[mask, 1]])
    assert labels.min() == 0
    assert np.unique(labels).shape[0] == labels.max() + 1
    first = np.full(labels.max() + 1, n)
    np.minimum.at(first, labels, np.arange(n))
    assert np.all(np.diff(first) > 0)  # ordered by smallest member


# ----------------------------------------------------------------------------------
# find_fragments
# ----------------------------------------------------------------------------------


@pytest.mark.parametrize("p_intact", [0.0, 0.2, 0.5, 0.8, 1.0])
def test_fragment_volumes_add_up(p_intact):
    """Check that fragment volumes, masses and block counts add up to the blocks' totals."""
    rng = np.random.default_rng(int(p_intact * 10))
    verts, vol, mass, grain, beams, centers = several_grains(count=4, n=4, seed=1)
    intact = rng.random(beams.shape[0]) < p_intact
    fr = find_fragments(verts, vol, mass, grain, grain_layers(centers, 2), beams, intact)
    np.testing.assert_allclose(fr.volume.sum(), vol.sum(), rtol=1e-9)
    np.testing.assert_allclose(fr.mass.sum(), mass.sum(), rtol=1e-9)
    assert fr.block_count.sum() == vol.shape[0]
    np.testing.assert_array_equal(np.bincount(fr.fragment_block), fr.block_count)
    np.testing.assert_allclose(np.bincount(fr.fragment_block, weights=vol), fr.volume, rtol=1e-12)
    assert np.all(fr.grain_count == 1)  # no beams across grains
    np.testing.assert_array_equal(fr.grain, grain[_first_block(fr.fragment_block)])
    assert np.all(fr.dimensions[:, 0] >= fr.dimensions[:, 1])
    assert np.all(fr.dimensions[:, 1] >= fr.dimensions[:, 2])
    assert np.all(fr.dimensions[:, 2] > 0)


def _first_block(labels):
    """Index of the first block of every fragment."""
    first = np.full(labels.max() + 1, labels.shape[0])
    np.minimum.at(first, labels, np.arange(labels.shape[0]))
    return first


def test_intact_grain_is_one_fragment_and_broken_grain_is_its_blocks():
    """Check that an intact grain is one fragment and a fully broken grain is one fragment per block."""
    p, t = box_mesh(4, 3, 2, (0.04, 0.03, 0.02), origin=(1.0, 2.0, 3.0))
    verts, vol, mass, beams = grain_from_mesh(p, t)
    n = t.shape[0]
    whole = find_fragments(verts, vol, mass, np.zeros(n, int), [0], beams, np.ones(len(beams), bool))
    assert whole.count == 1
    assert whole.block_count[0] == n
    np.testing.assert_allclose(whole.volume[0], 0.04 * 0.03 * 0.02, rtol=1e-9)
    np.testing.assert_allclose(whole.centroid[0], [1.02, 2.015, 3.01], rtol=1e-12)
    assert whole.grain[0] == 0 and whole.grain_count[0] == 1 and whole.layer[0] == 0

    broken = find_fragments(verts, vol, mass, np.zeros(n, int), [0], beams, np.zeros(len(beams), int))
    assert broken.count == n
    np.testing.assert_array_equal(broken.block_count, np.ones(n))
    np.testing.assert_array_equal(broken.fragment_block, np.arange(n))
    np.testing.assert_allclose(broken.volume, vol, rtol=1e-12)
    np.testing.assert_allclose(broken.centroid, verts.mean(axis=1), rtol=1e-12)
    # A single Kuhn tet of a cell (dx, dy, dz): its extents are bounded by the cell diagonal.
    assert np.all(broken.dimensions[:, 0] <= np.sqrt(0.01**2 * 3) * (1 + 1e-9))
    assert np.all(broken.dimensions[:, 2] > 0)


def test_parent_grain_by_mass_and_layers():
    """Check that a fragment spanning grains takes the heavier grain, counts both, and its layer."""
    verts, vol, mass, grain, beams, centers = several_grains(count=3, n=2, seed=2)
    layer_of_grain = np.array([0, 1, 2])
    # Join grain 0 and grain 2 by one extra beam; make grain 2 heavier.
    mass = mass.copy()
    mass[grain == 2] *= 10.0
    b0 = np.flatnonzero(grain == 0)[0]
    b2 = np.flatnonzero(grain == 2)[0]
    beams = np.vstack([beams, [b0, b2]])
    fr = find_fragments(verts, vol, mass, grain, layer_of_grain, beams, np.ones(len(beams), bool))
    assert fr.count == 2
    np.testing.assert_array_equal(fr.grain, [2, 1])
    np.testing.assert_array_equal(fr.grain_count, [2, 1])
    np.testing.assert_array_equal(fr.layer, [2, 1])
    in0 = (grain == 0) | (grain == 2)
    expected = (verts.mean(axis=1)[in0] * mass[in0, None]).sum(axis=0) / mass[in0].sum()
    np.testing.assert_allclose(fr.centroid[0], expected, rtol=1e-12)


def test_sphere_cut_by_a_plane_gives_two_caps():
    """Check that cutting the beams across z = c splits a meshed sphere into two spherical caps.

    The cut follows tet faces: a tet whose centroid lies above the plane is counted in
    the upper cap even though part of it lies below, and conversely. Only tets that
    straddle the plane contribute, and they fill a slab of area ~ pi (R^2 - c^2) and
    thickness ~ the mesh size h, with errors of either sign, so the volume error is
    bounded by about A_cut * h / 2. On top of it comes the faceting of the sphere
    surface (the mesh volume is below 4/3 pi R^3), bounded by the total deficit.
    Once the caps are scaled by V_mesh / V_sphere (which removes most of the faceting
    error) the signed errors of the straddling tets largely cancel: in practice the
    error is a few times below A_cut * h / 10, which is required too.

    Near the rim of the cut a tet on one side may touch its own side only through an
    edge and form a fragment of its own; c = 0.1 is clear of that for this mesh.
    """
    radius, size, c = 0.5, 0.15, 0.1
    points, tets = sphere_mesh(2 * radius, size)
    verts, vol, mass, beams = grain_from_mesh(points, tets)
    zc = verts.mean(axis=1)[:, 2]
    above = zc > c
    intact = above[beams[:, 0]] == above[beams[:, 1]]
    assert (~intact).sum() > 0
    fr = find_fragments(verts, vol, mass, np.zeros(len(vol), int), [0], beams, intact)
    assert fr.count == 2

    def cap(h):
        return np.pi * h * h * (3 * radius - h) / 3.0

    upper = fr.fragment_block[np.argmax(zc)]
    v_up, v_down = fr.volume[upper], fr.volume[1 - upper]
    np.testing.assert_array_equal(fr.fragment_block == upper, above)
    deficit = 4.0 / 3.0 * np.pi * radius**3 - vol.sum()
    assert 0 < deficit < 0.05 * vol.sum()
    tol = np.pi * (radius**2 - c**2) * size / 2.0 + deficit
    assert abs(v_up - cap(radius - c)) < tol
    assert abs(v_down - cap(radius + c)) < tol
    scale = vol.sum() / (4.0 / 3.0 * np.pi * radius**3)
    tight = np.pi * (radius**2 - c**2) * size / 10.0
    assert abs(v_up - scale * cap(radius - c)) < tight
    assert abs(v_down - scale * cap(radius + c)) < tight
    # The cap centroids lie on the correct sides, near the axis.
    assert fr.centroid[upper, 2] > c > fr.centroid[1 - upper, 2]
    np.testing.assert_allclose(fr.centroid[:, :2], 0.0, atol=size / 2)


@pytest.mark.parametrize(
    "mesh,axes", [("kuhn6", "volume"), ("alt5", "volume"), ("alt5", "vertices")]
)
@pytest.mark.parametrize("rotate", [False, True])
def test_box_principal_dimensions_and_sieve_rule(mesh, axes, rotate):
    """Check that a box a x b x c has dimensions (a, b, c) sorted and passes exactly at I."""
    a, b, c = 0.012, 0.030, 0.007  # I = 0.012
    p, t = box_mesh(3, 5, 2, (a, b, c)) if mesh == "kuhn6" else box_mesh5(4, 6, 2, (a, b, c))
    if rotate:
        q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
        p = p @ q.T + np.array([2.0, -1.0, 0.5])
    verts, vol, mass, beams = grain_from_mesh(p, t)
    np.testing.assert_allclose(vol.sum(), a * b * c, rtol=1e-12)
    assert beams.shape[0] == (4 * t.shape[0] - _boundary_faces(t)) // 2
    fr = find_fragments(verts, vol, mass, np.zeros(len(vol), int), [0], beams,
                        np.ones(len(beams), bool), axes=axes)
    assert fr.count == 1
    np.testing.assert_allclose(fr.dimensions[0], [b, a, c], rtol=1e-9)
    L, I, S = fr.dimensions[0]
    assert passes_sieve(fr.dimensions, I)[0]
    assert not passes_sieve(fr.dimensions, I * (1 - 1e-6))[0]
    assert passes_sieve(fr.dimensions, S, rule="smallest")[0]
    assert not passes_sieve(fr.dimensions, S * (1 - 1e-6), rule="smallest")[0]
    assert passes_sieve(fr.dimensions, L, rule="largest")[0]
    assert not passes_sieve(fr.dimensions, L * (1 - 1e-6), rule="largest")[0]
    res = sieve(fr, [I * (1 - 1e-6), I], layers=1)
    np.testing.assert_allclose(res.percent_passing, [0.0, 100.0])


def _boundary_faces(tets):
    """Number of tet faces that belong to one tet only."""
    faces = np.sort(tets[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]], axis=2).reshape(-1, 3)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() <= 2  # conforming mesh
    return int((counts == 1).sum())


def test_vertex_covariance_leans_on_kuhn_diagonal():
    """Check that axes='vertices' on a Kuhn-split box tilts towards the cell diagonal while 'volume' does not."""
    p, t = box_mesh(3, 5, 2, (0.012, 0.030, 0.007))
    verts, vol, mass, beams = grain_from_mesh(p, t)
    args = (verts, vol, mass, np.zeros(len(vol), int), [0], beams, np.ones(len(beams), bool))
    exact = find_fragments(*args).dimensions[0]
    tilted = find_fragments(*args, axes="vertices").dimensions[0]
    np.testing.assert_allclose(exact, [0.030, 0.012, 0.007], rtol=1e-9)
    assert tilted[1] > 0.012 * 1.01
    with pytest.raises(ConfigError):
        find_fragments(*args, axes="inertia")


def test_sieve_rule_registry():
    """Check that the rules are selectable by name, default to 'intermediate', and reject unknown names."""
    assert set(SIEVE_RULES) == {"intermediate", "smallest", "largest"}
    dims = np.array([[3.0, 2.0, 1.0], [5.0, 1.5, 0.5]])
    np.testing.assert_array_equal(passes_sieve(dims, 2.0), [True, True])
    np.testing.assert_array_equal(passes_sieve(dims, 1.8), [False, True])
    np.testing.assert_array_equal(passes_sieve(dims, 1.0, "smallest"), [True, True])
    np.testing.assert_array_equal(passes_sieve(dims, 4.0, "largest"), [True, False])
    with pytest.raises(ConfigError):
        passes_sieve(dims, 1.0, "median")
    np.testing.assert_allclose(DEFAULT_APERTURES_MM, [1, 1.7, 2.5, 3.1, 5, 7.1, 10, 16, 20, 25, 35.5, 40, 45])


# ----------------------------------------------------------------------------------
# Sieving
# ----------------------------------------------------------------------------------


def _broken_column(seed=0, p_intact=0.6, count=6):
    rng = np.random.default_rng(seed)
    verts, vol, mass, grain, beams, centers = several_grains(count=count, n=4, seed=seed)
    layer_of_grain = grain_layers(centers, 3)
    intact = rng.random(beams.shape[0]) < p_intact
    return find_fragments(verts, vol, mass, grain, layer_of_grain, beams, intact)


def test_passing_curve_is_monotone_and_reaches_100():
    """Check that percent passing never decreases with aperture and is 100% above the largest fragment."""
    fr = _broken_column(seed=4)
    assert fr.count > 10
    largest = fr.dimensions[:, 0].max()
    apertures = np.concatenate([np.geomspace(1e-4, 0.02, 60), [largest * 1.001]])
    for rule in SIEVE_RULES:
        res = sieve(fr, apertures, layers=3, rule=rule)
        assert np.all(np.diff(res.percent_passing) >= 0)
        assert np.all(np.diff(res.percent_passing_layer, axis=1) >= 0)
        assert res.percent_passing[0] == 0.0
        assert res.percent_passing[-1] == pytest.approx(100.0)
        np.testing.assert_allclose(res.percent_passing_layer[:, -1], 100.0)
    res = sieve(fr, None, layers=3)
    np.testing.assert_allclose(res.aperture_mm, DEFAULT_APERTURES_MM)
    assert np.all(np.diff(res.percent_passing) >= 0)


def test_layer_curves_weighted_by_layer_mass_give_overall():
    """Check that per-layer curves weighted by layer mass reproduce the overall curve."""
    fr = _broken_column(seed=6, p_intact=0.5)
    res = sieve(fr, np.geomspace(5e-4, 0.02, 25), layers=3)
    assert res.percent_passing_layer.shape == (3, 25)
    assert np.all(res.layer_mass > 0)
    np.testing.assert_allclose(res.layer_mass.sum(), fr.mass.sum(), rtol=1e-12)
    weighted = (res.layer_mass[:, None] * res.percent_passing_layer).sum(axis=0) / res.layer_mass.sum()
    np.testing.assert_allclose(weighted, res.percent_passing, rtol=1e-12, atol=1e-12)
    assert res.fragment_count == fr.count
    assert res.largest_fraction == pytest.approx(fr.mass.max() / fr.mass.sum())


def test_t10_and_empty_layer():
    """Check t10 against a direct mass sum and that a layer without fragments reads NaN."""
    fr = _broken_column(seed=8, p_intact=0.3)
    d0 = 0.05
    expected = 100.0 * fr.mass[fr.dimensions[:, 1] <= d0 / 10].sum() / fr.mass.sum()
    assert t10(fr, d0) == pytest.approx(expected)
    res = sieve(fr, [0.001, 0.005], layers=4, d0=d0)
    assert res.t10 == pytest.approx(expected)
    assert np.all(np.isnan(res.percent_passing_layer[3]))
    with pytest.raises(ValueError):
        sieve(fr, [0.001], layers=2)  # fragments in layer 2 do not fit 2 layers
    with pytest.raises(ConfigError):
        sieve(fr, [0.001], layers=0)


def test_grain_layers_bands():
    """Check equal height bands between the lowest and highest center, and one band when flat."""
    centers = np.zeros((7, 3))
    centers[:, 2] = [0.0, 0.1, 0.33, 0.34, 0.66, 0.67, 1.0]
    np.testing.assert_array_equal(grain_layers(centers, 3), [0, 0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(grain_layers(centers, 1), np.zeros(7))
    np.testing.assert_array_equal(grain_layers(centers[:, [2, 0, 1]], 2, axis=0), [0, 0, 0, 0, 1, 1, 1])
    flat = np.ones((5, 3))
    np.testing.assert_array_equal(grain_layers(flat, 3), np.zeros(5))
    assert grain_layers(np.zeros((0, 3)), 3).shape == (0,)
    with pytest.raises(ConfigError):
        grain_layers(centers, 0)
    with pytest.raises(ConfigError):
        grain_layers(centers, 2.5)


# ----------------------------------------------------------------------------------
# Writers
# ----------------------------------------------------------------------------------


def test_writers(tmp_path):
    """Check fragments.csv, sieve.csv, sieve.png and the summary dict, written without leftovers."""
    fr = _broken_column(seed=9, p_intact=0.5)
    res = sieve(fr, DEFAULT_APERTURES_MM / 1000.0, layers=3, d0=0.015)

    write_fragments_csv(tmp_path / "fragments.csv", fr)
    table = np.genfromtxt(tmp_path / "fragments.csv", delimiter=",", names=True)
    assert table.dtype.names == (
        "id", "block_count", "volume", "mass", "centroid_x", "centroid_y", "centroid_z",
        "L", "I", "S", "grain", "grain_count", "layer",
    )
    assert table.shape == (fr.count,)
    np.testing.assert_array_equal(table["block_count"], fr.block_count)
    np.testing.assert_allclose(table["mass"], fr.mass, rtol=1e-9)
    np.testing.assert_allclose(table["I"], fr.dimensions[:, 1], rtol=1e-9)
    np.testing.assert_array_equal(table["layer"], fr.layer)

    write_sieve_csv(tmp_path / "sieve.csv", res)
    s = np.genfromtxt(tmp_path / "sieve.csv", delimiter=",", names=True)
    assert s.dtype.names == (
        "aperture_mm", "percent_passing",
        "percent_passing_layer_0", "percent_passing_layer_1", "percent_passing_layer_2",
    )
    np.testing.assert_allclose(s["aperture_mm"], DEFAULT_APERTURES_MM)
    np.testing.assert_allclose(s["percent_passing"], res.percent_passing, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(s["percent_passing_layer_0"], res.percent_passing_layer[0], rtol=1e-7, atol=1e-9)

    plot_sieve(tmp_path / "sieve.png", res)
    with open(tmp_path / "sieve.png", "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"

    summary = sieve_summary(res, fr)
    json.dumps(summary)
    assert summary["fragment_count"] == fr.count
    assert summary["largest_fragment_fraction"] == pytest.approx(res.largest_fraction)
    assert summary["t10"] == pytest.approx(t10(fr, 0.015))
    assert summary["percent_passing_1.7mm"] == pytest.approx(res.percent_passing[1])
    assert summary["percent_passing_35.5mm"] == pytest.approx(res.percent_passing[10])
    assert summary["percent_passing_1mm"] == pytest.approx(res.percent_passing[0])
    assert sieve_summary(sieve(fr, [0.001], layers=3))["t10"] is None
    assert sieve_summary(res, fr, d0=0.02)["t10"] == pytest.approx(t10(fr, 0.02))

    assert sorted(os.listdir(tmp_path)) == ["fragments.csv", "sieve.csv", "sieve.png"]
