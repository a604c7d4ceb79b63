"""Fragments of broken grains and their sieve analysis (Liu et al. (2019), Algorithm 6).

A grain is meshed into tetrahedral rigid blocks glued by beams (one beam per pair of
tets that share a face). When beams break, a grain falls apart into *fragments*: the
connected components of the graph whose nodes are blocks and whose edges are the
intact beams. This module

* labels the fragments (:func:`connected_components`, vectorized label propagation
  with pointer jumping),
* measures them (:func:`find_fragments` -> :class:`Fragments`: block count, volume,
  mass, mass-weighted centroid, parent grain, initial layer and principal dimensions
  L >= I >= S),
* sieves them like a laboratory sieve analysis (:func:`sieve` -> :class:`SieveResult`:
  cumulative percent passing by mass, overall and per initial layer, with the sieve
  rule chosen by name from :data:`SIEVE_RULES`),
* summarises them for ``summary.json`` (:func:`sieve_summary`); :mod:`granwarp.reports` writes
  ``fragments.csv``, ``sieve.csv`` and ``sieve.png``.

Everything is vectorized numpy: there is no Python loop over blocks, beams or
fragments, so 10^6 blocks and 2*10^6 beams take seconds.

Units are SI throughout (m, m^3, kg) except the sieve apertures reported in mm, as a
laboratory would.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import ConfigError

__all__ = [
    "DEFAULT_APERTURES_MM",
    "PRINCIPAL_AXES",
    "SIEVE_RULES",
    "Fragments",
    "SieveResult",
    "connected_components",
    "find_fragments",
    "fragment_labels",
    "grain_layers",
    "bed_layers",
    "passes_sieve",
    "sieve",
    "t10",
    "sieve_summary",
]

#: The sieve series of Liu et al. (2019), in mm (square apertures).
DEFAULT_APERTURES_MM = np.array(
    [1.0, 1.7, 2.5, 3.1, 5.0, 7.1, 10.0, 16.0, 20.0, 25.0, 35.5, 40.0, 45.0]
)


# ----------------------------------------------------------------------------------
# Connected components
# ----------------------------------------------------------------------------------


def connected_components(node_count, edges, edge_mask=None) -> np.ndarray:
    """Label the connected components of an undirected graph.

    Parameters
    ----------
    node_count:
        Number of nodes N (nodes are ``0..N-1``).
    edges:
        (E, 2) integer array of node pairs.
    edge_mask:
        (E,) bool (or 0/1) array: only edges where it is true connect nodes. ``None``
        means every edge is active.

    Returns
    -------
    labels:
        (N,) int64 array with values in ``0..K-1``, where K is the number of
        components; labels are contiguous and ordered by the smallest node of each
        component (the component holding node 0 is label 0, and so on). An isolated
        node is a component of its own.

    Algorithm
    ---------
    A forest of parent pointers, ``parent[i] <= i``, starts with every node its own
    root. Each round

    1. *hooks* (min-label propagation): for every remaining edge whose two endpoints
       have different roots ``ru != rv``, the larger root is pointed at the smaller one,
       ``np.minimum.at(parent, max(ru, rv), min(ru, rv))`` (a root that receives
       several hooks keeps the smallest);
    2. *pointer jumps*: ``parent = parent[parent]`` until nothing changes, so every
       node points straight at its root again (O(log depth) jumps);
    3. drops the edges whose endpoints now share a root.

    It stops when no edge joins two different roots. Because pointers only ever
    decrease, there are no cycles and each root is the smallest node of its component.
    In every round each root that has a smaller-rooted neighbour is hooked, so only
    the local minima of the contracted graph survive as roots; the number of rounds
    is O(log N) on the graphs met in practice (a 10^6-node shuffled chain or random
    graph takes a few rounds, well under a second), each round costing
    O(N + E_remaining) with the already-joined edges dropped.
    """
    n = int(node_count)
    if n < 0:
        raise ValueError(f"connected_components: node_count must be >= 0, got {n}")
    edges = np.asarray(edges)
    if edges.size == 0:
        edges = np.zeros((0, 2), dtype=np.int64)
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"connected_components: edges must be (E, 2), got {edges.shape}")
    edges = edges.astype(np.int64, copy=False)
    if edge_mask is not None:
        edge_mask = np.asarray(edge_mask).astype(bool, copy=False).reshape(-1)
        if edge_mask.shape[0] != edges.shape[0]:
            raise ValueError(
                f"connected_components: edge_mask has {edge_mask.shape[0]} entries "
                f"for {edges.shape[0]} edges"
            )
        edges = edges[edge_mask]
    if edges.size and (edges.min() < 0 or edges.max() >= n):
        raise ValueError(
            f"connected_components: edge endpoints must lie in 0..{n - 1}, "
            f"got {edges.min()}..{edges.max()}"
        )

    parent = np.arange(n, dtype=np.int64)
    u = edges[:, 0]
    v = edges[:, 1]
    while u.size:
        ru = parent[u]
        rv = parent[v]
        keep = ru != rv
        if not keep.all():
            u, v, ru, rv = u[keep], v[keep], ru[keep], rv[keep]
        if u.size == 0:
            break
        np.minimum.at(parent, np.maximum(ru, rv), np.minimum(ru, rv))
        while True:  # pointer jumping: O(log depth) passes
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand

    is_root = parent == np.arange(n, dtype=np.int64)
    rank = np.cumsum(is_root, dtype=np.int64) - 1
    return rank[parent]


# ----------------------------------------------------------------------------------
# Fragments
# ----------------------------------------------------------------------------------


@dataclass
class Fragments:
    """The fragments of a set of grains, one row per fragment (K rows).

    Attributes
    ----------
    fragment_block: (N,) int64, fragment label of every block (0..K-1, ordered by the
        smallest block index of each fragment).
    block_count: (K,) int64, number of blocks.
    volume: (K,) float64, m^3.
    mass: (K,) float64, kg.
    centroid: (K, 3) float64, mass-weighted centroid of the block centroids, m (the
        volume-weighted one where a fragment has zero mass).
    grain: (K,) int64, the parent grain holding most of the fragment's mass (ties: the
        smallest grain index).
    grain_count: (K,) int64, number of distinct parent grains (> 1 only if beams join
        grains).
    layer: (K,) int64, initial layer of the parent grain (0 = bottom).
    dimensions: (K, 3) float64, principal dimensions L >= I >= S, m: extents of the
        fragment's block vertices along its principal axes (see
        :func:`_principal_dimensions`).
    """

    fragment_block: np.ndarray
    block_count: np.ndarray
    volume: np.ndarray
    mass: np.ndarray
    centroid: np.ndarray
    grain: np.ndarray
    grain_count: np.ndarray
    layer: np.ndarray
    dimensions: np.ndarray

    @property
    def count(self) -> int:
        """Number of fragments K."""
        return int(self.block_count.shape[0])

    def __len__(self) -> int:
        return self.count


#: How the principal axes of a fragment are found (``find_fragments(..., axes=...)``).
PRINCIPAL_AXES = ("volume", "vertices")


def _principal_dimensions(block_vertices, labels, origin, k, axes="volume"):
    """Principal dimensions (K, 3), sorted L >= I >= S, of the fragments.

    The principal axes are the eigenvectors of a (K, 3, 3) covariance accumulated with
    ``np.add.at`` over the blocks:

    * ``axes="volume"`` (default): the second moment of the fragment's *solid*, exact
      for a union of tets: a tet of volume V and vertices d_i has
      ``int x x^T dV = V/20 (sum_i d_i d_i^T + (sum_i d_i)(sum_i d_i)^T)``. It does not
      depend on how the fragment is meshed (a box cut into Kuhn tets has its axes
      along its edges). For a single tet it has the same axes as its 4 vertices.
    * ``axes="vertices"``: the plain covariance of all 4 vertices of every block (a
      vertex counts once per block it belongs to, so the axes lean towards directions
      that the mesh favours, e.g. the common diagonal of Kuhn tets).

    Vertices are shifted by their fragment's ``origin`` (K, 3) before the sums are
    accumulated, so the covariance does not suffer cancellation far from the world
    origin. One batched ``eigh`` gives the axes; all 4 vertices of every block are
    projected on them and the extents (max - min) are taken per fragment with
    ``np.maximum.at`` / ``np.minimum.at``. The extents are then sorted (they need not
    follow the eigenvalue order). Where eigenvalues are degenerate (e.g. a cube) the
    axes are any orthonormal basis of the eigenspace and the extents depend on that
    choice (a cube may read up to sqrt(2) times its side).
    """
    d = block_vertices - origin[labels][:, None, :]  # (N, 4, 3)
    s = d.sum(axis=1)  # (N, 3)
    outer = np.einsum("nvi,nvj->nij", d, d)  # (N, 3, 3)
    if axes == "volume":
        e1, e2, e3 = d[:, 1] - d[:, 0], d[:, 2] - d[:, 0], d[:, 3] - d[:, 0]
        w = np.abs(np.einsum("ni,ni->n", np.cross(e1, e2), e3)) / 6.0  # tet volumes
        m1 = s * (w / 4.0)[:, None]
        m2 = (outer + s[:, :, None] * s[:, None, :]) * (w / 20.0)[:, None, None]
    elif axes == "vertices":
        w = np.full(d.shape[0], float(d.shape[1]))
        m1, m2 = s, outer
    else:
        raise ConfigError(f"fragment principal axes must be one of {list(PRINCIPAL_AXES)}, got {axes!r}")
    wsum = np.bincount(labels, weights=w, minlength=k)
    wsum = np.where(wsum > 0, wsum, 1.0)  # all-degenerate fragment: covariance 0, axes xyz
    s1 = np.zeros((k, 3))
    np.add.at(s1, labels, m1)
    s2 = np.zeros((k, 3, 3))
    np.add.at(s2, labels, m2)
    mean = s1 / wsum[:, None]
    cov = s2 / wsum[:, None, None] - mean[:, :, None] * mean[:, None, :]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    _, vec = np.linalg.eigh(cov)  # columns are the principal axes
    proj = np.einsum("nvj,njk->nvk", d, vec[labels])  # (N, 4, 3)
    hi = np.full((k, 3), -np.inf)
    lo = np.full((k, 3), np.inf)
    np.maximum.at(hi, labels, proj.max(axis=1))
    np.minimum.at(lo, labels, proj.min(axis=1))
    extents = hi - lo
    return -np.sort(-extents, axis=1)


def find_fragments(
    block_vertices,
    block_volume,
    block_mass,
    block_grain,
    grain_layer,
    beam_blocks,
    beam_intact,
    axes: str = "volume",
) -> Fragments:
    """Find and measure the fragments: connected components of blocks over intact beams.

    Parameters
    ----------
    block_vertices: (N, 4, 3) world coordinates of every block's tet vertices, m.
    block_volume: (N,) block volumes, m^3.
    block_mass: (N,) block masses, kg.
    block_grain: (N,) int, parent grain of every block (0..G-1).
    grain_layer: (G,) int, initial layer of every grain (see :func:`grain_layers`).
    beam_blocks: (B, 2) int, the two blocks each beam glues.
    beam_intact: (B,) bool or 0/1, whether each beam still holds.
    axes: how the principal axes are found, ``"volume"`` (second moment of the solid,
        default) or ``"vertices"`` (covariance of the blocks' vertices); see
        :func:`_principal_dimensions`. The extents always use all 4 vertices of every
        block.

    Returns
    -------
    :class:`Fragments`, one row per fragment (single-block fragments included).
    """
    verts = np.asarray(block_vertices, dtype=np.float64)
    if verts.ndim != 3 or verts.shape[1:] != (4, 3):
        raise ValueError(f"find_fragments: block_vertices must be (N, 4, 3), got {verts.shape}")
    n = verts.shape[0]
    volume = np.asarray(block_volume, dtype=np.float64).reshape(-1)
    mass = np.asarray(block_mass, dtype=np.float64).reshape(-1)
    grain_of_block = np.asarray(block_grain).astype(np.int64, copy=False).reshape(-1)
    layer_of_grain = np.asarray(grain_layer).astype(np.int64, copy=False).reshape(-1)
    for name, arr in (("block_volume", volume), ("block_mass", mass), ("block_grain", grain_of_block)):
        if arr.shape[0] != n:
            raise ValueError(f"find_fragments: {name} has {arr.shape[0]} entries for {n} blocks")
    g = layer_of_grain.shape[0]
    if n and (grain_of_block.min() < 0 or grain_of_block.max() >= g):
        raise ValueError(
            f"find_fragments: block_grain must lie in 0..{g - 1} (grain_layer has {g} entries)"
        )
    beam_blocks = np.asarray(beam_blocks)
    if beam_blocks.size == 0:
        beam_blocks = np.zeros((0, 2), dtype=np.int64)
    intact = np.asarray(beam_intact).astype(bool, copy=False).reshape(-1)
    if intact.shape[0] != beam_blocks.shape[0]:
        raise ValueError(
            f"find_fragments: beam_intact has {intact.shape[0]} entries for {beam_blocks.shape[0]} beams"
        )

    if axes not in PRINCIPAL_AXES:
        raise ConfigError(f"fragment principal axes must be one of {list(PRINCIPAL_AXES)}, got {axes!r}")
    labels = connected_components(n, beam_blocks, intact)
    k = int(labels.max()) + 1 if n else 0

    block_count = np.bincount(labels, minlength=k).astype(np.int64)
    frag_volume = np.bincount(labels, weights=volume, minlength=k)
    frag_mass = np.bincount(labels, weights=mass, minlength=k)

    # Mass-weighted centroid of the block centroids (volume-weighted where mass is 0).
    block_centroid = verts.mean(axis=1)
    has_mass = frag_mass > 0
    weight = np.where(has_mass[labels], mass, volume)
    wsum = np.where(has_mass, frag_mass, frag_volume)
    wsum = np.where(wsum > 0, wsum, 1.0)
    centroid = np.zeros((k, 3))
    np.add.at(centroid, labels, block_centroid * weight[:, None])
    centroid /= wsum[:, None]
    no_weight = ~(has_mass | (frag_volume > 0))
    if no_weight.any():  # degenerate blocks: plain mean of block centroids
        plain = np.zeros((k, 3))
        np.add.at(plain, labels, block_centroid)
        centroid[no_weight] = plain[no_weight] / block_count[no_weight, None]

    # Parent grain with most mass, and the number of distinct parent grains.
    if k:
        key = labels * max(g, 1) + grain_of_block
        pair_key, pair_inv = np.unique(key, return_inverse=True)
        pair_mass = np.bincount(pair_inv.reshape(-1), weights=mass, minlength=pair_key.shape[0])
        pair_frag = pair_key // max(g, 1)
        pair_grain = pair_key % max(g, 1)
        grain_count = np.bincount(pair_frag, minlength=k).astype(np.int64)
        order = np.lexsort((pair_grain, -pair_mass, pair_frag))
        first = np.ones(order.shape[0], dtype=bool)
        first[1:] = pair_frag[order][1:] != pair_frag[order][:-1]
        frag_grain = pair_grain[order][first].astype(np.int64)
    else:
        grain_count = np.zeros(0, dtype=np.int64)
        frag_grain = np.zeros(0, dtype=np.int64)
    frag_layer = layer_of_grain[frag_grain] if k else np.zeros(0, dtype=np.int64)

    dimensions = _principal_dimensions(verts, labels, centroid, k, axes) if k else np.zeros((0, 3))

    return Fragments(
        fragment_block=labels,
        block_count=block_count,
        volume=frag_volume,
        mass=frag_mass,
        centroid=centroid,
        grain=frag_grain,
        grain_count=grain_count,
        layer=frag_layer,
        dimensions=dimensions,
    )


# ----------------------------------------------------------------------------------
# Layers
# ----------------------------------------------------------------------------------


def fragment_labels(block_count, beam_blocks, beam_intact) -> np.ndarray:
    """(N,) int64 fragment label of every block: connected components over the intact beams.

    Labels are 0..K-1, ordered by the smallest block index of each fragment (the same
    labels as the ``fragment_block`` of :func:`granwarp.fragments.find_fragments` and the
    ``id`` column of ``fragments.csv``). Vectorized; cheap enough for every frame.
    """
    return connected_components(int(block_count), np.asarray(beam_blocks).reshape(-1, 2), beam_intact)


def grain_layers(grain_centers, layers: int = 3, axis: int = 2) -> np.ndarray:
    """Group grains into ``layers`` equal bands by the height of their initial center.

    The bands split ``[h_min, h_max]`` (lowest and highest center along ``axis``) into
    ``layers`` equal intervals; layer 0 is the bottom band, ``layers - 1`` the top one
    (the highest center belongs to the top band). If all centers lie at the same height
    (within 1e-12 of the largest coordinate magnitude), or there is a single grain,
    every grain is in layer 0.

    Returns a (G,) int64 array.
    """
    try:
        nlayers = int(layers)
    except (TypeError, ValueError):
        raise ConfigError(f"sieve layers must be a positive integer, got {layers!r}") from None
    if nlayers < 1 or nlayers != layers:
        raise ConfigError(f"sieve layers must be a positive integer, got {layers!r}")
    centers = np.asarray(grain_centers, dtype=np.float64)
    if centers.ndim != 2:
        raise ValueError(f"grain_layers: grain_centers must be (G, dim), got {centers.shape}")
    if not 0 <= axis < centers.shape[1]:
        raise ValueError(f"grain_layers: axis must be in 0..{centers.shape[1] - 1}, got {axis}")
    g = centers.shape[0]
    if g == 0:
        return np.zeros(0, dtype=np.int64)
    h = centers[:, axis]
    lo, hi = float(h.min()), float(h.max())
    span = hi - lo
    if span <= 1e-12 * max(abs(lo), abs(hi), 1e-300):
        return np.zeros(g, dtype=np.int64)
    band = np.floor((h - lo) / span * nlayers).astype(np.int64)
    return np.clip(band, 0, nlayers - 1)


def bed_layers(heights, lower: float, upper: float, layers: int = 3) -> np.ndarray:
    """Group fragments into ``layers`` equal bands of the bed's height as it lies, the way a
    laboratory takes a crushed bed apart: the bands split ``[lower, upper]`` (m: the bed's lowest
    and highest point after loading) into equal intervals, layer 0 at the bottom, and each fragment
    goes to the band of its centroid's height ``heights`` (K,) m (clipped into the bed). The fines
    that sifted down are counted where they lie, not with the grain they came from
    (:func:`grain_layers`). A bed of zero height puts every fragment in layer 0.

    Returns a (K,) int64 array."""
    nlayers = int(layers)
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    span = float(upper) - float(lower)
    if h.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    if not span > 1e-12 * max(abs(float(lower)), abs(float(upper)), 1e-300):
        return np.zeros(h.shape[0], dtype=np.int64)
    band = np.floor((h - float(lower)) / span * nlayers).astype(np.int64)
    return np.clip(band, 0, nlayers - 1)


# ----------------------------------------------------------------------------------
# Sieving
# ----------------------------------------------------------------------------------


def _rule_intermediate(dimensions, aperture):
    """Pass a square aperture a when the intermediate dimension I <= a (default)."""
    return dimensions[:, 1] <= aperture


def _rule_smallest(dimensions, aperture):
    """Pass a square aperture a when the smallest dimension S <= a."""
    return dimensions[:, 2] <= aperture


def _rule_largest(dimensions, aperture):
    """Pass a square aperture a when the largest dimension L <= a."""
    return dimensions[:, 0] <= aperture


#: Sieve rules by name: ``rule(dimensions (K, 3) sorted L >= I >= S, aperture) -> (K,) bool``.
SIEVE_RULES: dict[str, Callable[[np.ndarray, float], np.ndarray]] = {
    "intermediate": _rule_intermediate,
    "smallest": _rule_smallest,
    "largest": _rule_largest,
}


def _get_rule(rule):
    if callable(rule):
        return rule
    try:
        return SIEVE_RULES[rule]
    except (KeyError, TypeError):
        raise ConfigError(
            f"sieve rule must be one of {sorted(SIEVE_RULES)}, got {rule!r}"
        ) from None


def passes_sieve(dimensions, aperture, rule="intermediate") -> np.ndarray:
    """Whether each fragment passes a square aperture (same unit as ``dimensions``).

    The default rule: a fragment passes when its intermediate dimension I <= aperture.
    ``rule`` is a name in :data:`SIEVE_RULES` (or a callable with the same signature).
    Returns a (K,) bool array.
    """
    dims = np.asarray(dimensions, dtype=np.float64).reshape(-1, 3)
    return np.asarray(_get_rule(rule)(dims, float(aperture)), dtype=bool)


@dataclass
class SieveResult:
    """A sieve analysis: cumulative percent passing by mass.

    Attributes
    ----------
    aperture_mm: (A,) apertures, mm.
    percent_passing: (A,) percent of the total fragment mass passing each aperture.
    percent_passing_layer: (layers, A), bottom layer first: percent of *that layer's*
        mass passing (NaN for a layer without mass).
    layer_mass: (layers,) fragment mass per initial layer, kg.
    total_mass: total fragment mass, kg.
    fragment_count: number of fragments.
    largest_fraction: largest fragment's mass / total mass (NaN if no mass).
    rule: name of the sieve rule.
    t10: percent of the mass passing d0/10 (NaN when ``d0`` was not given).
    d0: initial grain size used for t10, m (NaN when not given).
    """

    aperture_mm: np.ndarray
    percent_passing: np.ndarray
    percent_passing_layer: np.ndarray
    layer_mass: np.ndarray
    total_mass: float
    fragment_count: int
    largest_fraction: float
    rule: str
    t10: float = float("nan")
    d0: float = float("nan")


def _passing_mass(fragments: Fragments, apertures_m, rule, layers):
    """Mass passing each aperture (A,), and per layer (layers, A)."""
    rule_fn = _get_rule(rule)
    dims = np.asarray(fragments.dimensions, dtype=np.float64).reshape(-1, 3)
    mass = np.asarray(fragments.mass, dtype=np.float64)
    layer = np.asarray(fragments.layer, dtype=np.int64)
    apertures = np.asarray(apertures_m, dtype=np.float64).reshape(-1)
    overall = np.zeros(apertures.shape[0])
    per_layer = np.zeros((layers, apertures.shape[0]))
    for j, a in enumerate(apertures):  # loop over apertures only (a dozen)
        p = np.asarray(rule_fn(dims, a), dtype=bool)
        overall[j] = mass[p].sum()
        per_layer[:, j] = np.bincount(layer[p], weights=mass[p], minlength=layers)[:layers]
    return overall, per_layer


def t10(fragments: Fragments, d0, rule="intermediate") -> float:
    """Percent of the total fragment mass passing an aperture d0/10 (d0: grain size, m).

    NaN when the fragments have no mass.
    """
    total = float(np.sum(fragments.mass))
    if not total > 0:
        return float("nan")
    overall, _ = _passing_mass(fragments, [float(d0) / 10.0], rule, 1)
    return float(100.0 * overall[0] / total)


def sieve(fragments: Fragments, apertures_m=None, layers: int = 1, rule="intermediate", d0=None) -> SieveResult:
    """Sieve the fragments: cumulative percent passing by mass for each aperture.

    Parameters
    ----------
    fragments: from :func:`find_fragments`.
    apertures_m: apertures in m (default :data:`DEFAULT_APERTURES_MM` / 1000); sorted
        ascending in the result.
    layers: number of initial layers (fragment ``layer`` values must be < layers).
    rule: a name in :data:`SIEVE_RULES` (default ``"intermediate"``: I <= a passes).
    d0: initial grain size in m, for t10 (optional).
    """
    try:
        nlayers = int(layers)
    except (TypeError, ValueError):
        raise ConfigError(f"sieve layers must be a positive integer, got {layers!r}") from None
    if nlayers < 1 or nlayers != layers:
        raise ConfigError(f"sieve layers must be a positive integer, got {layers!r}")
    rule_name = rule if isinstance(rule, str) else getattr(rule, "__name__", "custom")
    _get_rule(rule)
    if apertures_m is None:
        apertures_m = DEFAULT_APERTURES_MM / 1000.0
    apertures = np.sort(np.asarray(apertures_m, dtype=np.float64).reshape(-1))
    if apertures.size and not (np.all(np.isfinite(apertures)) and apertures[0] > 0):
        raise ConfigError(f"sieve apertures must be positive finite lengths in m, got {apertures.tolist()}")
    layer = np.asarray(fragments.layer, dtype=np.int64)
    if layer.size and (layer.min() < 0 or layer.max() >= nlayers):
        raise ValueError(
            f"sieve: fragment layers span {layer.min()}..{layer.max()}, outside 0..{nlayers - 1}"
        )

    mass = np.asarray(fragments.mass, dtype=np.float64)
    total = float(mass.sum())
    layer_mass = np.bincount(layer, weights=mass, minlength=nlayers)[:nlayers]
    overall, per_layer = _passing_mass(fragments, apertures, rule, nlayers)
    with np.errstate(invalid="ignore", divide="ignore"):
        pct = 100.0 * overall / total if total > 0 else np.full_like(overall, np.nan)
        pct_layer = np.where(layer_mass[:, None] > 0, 100.0 * per_layer / layer_mass[:, None], np.nan)
    largest = float(mass.max() / total) if total > 0 and mass.size else float("nan")
    t10_value = t10(fragments, d0, rule) if d0 is not None else float("nan")
    return SieveResult(
        aperture_mm=apertures * 1000.0,
        percent_passing=pct,
        percent_passing_layer=pct_layer,
        layer_mass=layer_mass,
        total_mass=total,
        fragment_count=fragments.count,
        largest_fraction=largest,
        rule=str(rule_name),
        t10=float(t10_value),
        d0=float(d0) if d0 is not None else float("nan"),
    )


def _json_float(x):
    x = float(x)
    return x if np.isfinite(x) else None


def sieve_summary(result: SieveResult, fragments: Fragments | None = None, d0=None) -> dict:
    """A JSON-ready dict for ``summary.json``.

    Keys: ``fragment_count``, ``largest_fragment_fraction``, ``t10`` (percent passing
    d0/10; from ``fragments`` and ``d0`` when both are given, else the result's own,
    ``None`` when unknown), ``sieve_rule`` and ``percent_passing_<a>mm`` for every
    aperture (``<a>`` formatted with ``%g``, e.g. ``percent_passing_1.7mm``). NaN is
    written as ``None``.
    """
    if fragments is not None and d0 is not None:
        t10_value = t10(fragments, d0, result.rule if result.rule in SIEVE_RULES else "intermediate")
    else:
        t10_value = result.t10
    out = {
        "fragment_count": int(result.fragment_count),
        "largest_fragment_fraction": _json_float(result.largest_fraction),
        "t10": _json_float(t10_value),
        "sieve_rule": result.rule,
    }
    for a, p in zip(np.asarray(result.aperture_mm), np.asarray(result.percent_passing)):
        out[f"percent_passing_{float(a):g}mm"] = _json_float(p)
    return out
