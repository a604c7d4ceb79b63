"""Host side of the block-block broad phase: compact candidate list, hash grid and Verlet skin.

See :mod:`granwarp.kernels.broad_phase` for the candidate test, the exclusion rules and the proofs
that no touching pair is missed. Typical use in a simulation loop::

    bp = BroadPhase(model)                 # setup: exclusion tables, arrays, hash grid
    bp.build(state)                        # outside the captured loop (reads the pair count)
    for chunk in ...:
        for step in chunk:                 # captured
            solver.step(...)               # first bp.launch_motion(state): the watch, and past half
                                           # the skin the worlds freeze (no host read, capturable);
                                           # then the narrow phase reads the candidate list
        motion, beams_changed = bp.read_watch()   # one host read per chunk
        if motion > bp.skin / 4 or beams_changed:
            bp.build(state)                # a fresh list; the frozen worlds step again
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .errors import ConfigError, GranwarpError
from .kernels import broad_phase as kbp
from .kernels.fragment_motion import FragmentIndex

#: per-axis cap on the hash-grid dimensions (2M cells in all at most); the grid wraps beyond it
MAX_GRID_DIM = 128


def block_beam_table(beam_blocks, block_count: int) -> np.ndarray:
    """Beam ids of each block, (N, 4) int32, -1 padded, from ``beam_blocks`` (B, 2).

    Raises GranwarpError when a block has more than 4 beams (a tet has 4 faces).
    """
    bb = np.asarray(beam_blocks, dtype=np.int64).reshape(-1, 2)
    table = np.full((block_count, 4), -1, dtype=np.int32)
    if bb.shape[0] == 0:
        return table
    ends = bb.ravel()
    beam_id = np.repeat(np.arange(bb.shape[0], dtype=np.int64), 2)
    order = np.argsort(ends, kind="stable")
    ends, beam_id = ends[order], beam_id[order]
    counts = np.bincount(ends, minlength=block_count)
    if counts.max() > 4:
        bad = int(np.argmax(counts))
        raise GranwarpError(f"block {bad} has {int(counts[bad])} beams (at most 4, one per face): the mesh is not conforming")
    starts = np.cumsum(counts) - counts
    rank = np.arange(ends.shape[0]) - starts[ends]
    table[ends, rank] = beam_id
    return table


def _grid_dims(positions: np.ndarray, cell: float, block_count: int):
    """Hash-grid dimensions covering the rest positions with cubic cells of width ``cell`` (m),
    at most :data:`MAX_GRID_DIM` per axis and about ``max(8 N, 64)`` cells in all."""
    extent = positions.max(axis=0) - positions.min(axis=0) if len(positions) else np.zeros(3)
    dims = np.clip(np.ceil(extent / cell).astype(np.int64) + 1, 1, MAX_GRID_DIM)
    cap = max(8 * block_count, 64)
    while int(np.prod(dims)) > cap:
        k = int(np.argmax(dims))
        dims[k] = (dims[k] + 1) // 2
    return tuple(int(d) for d in dims)


def world_shifts(rest_position, block_world, world_count: int, cell: float) -> np.ndarray:
    """(M, 3) float64 offsets (m) of the worlds' points in the hash grid: world ``w`` shifted along x
    by ``w`` times the worlds' x extent plus 4 cells, so that the worlds' hash cells do not mix (the
    candidate test refuses pairs across worlds in any case; the shift only spares the work)."""
    shift = np.zeros((world_count, 3))
    if world_count > 1 and len(rest_position):
        pitch = float(np.ptp(rest_position[:, 0])) + 4.0 * cell
        shift[:, 0] = pitch * np.arange(world_count)
    return shift


#: factor by which the candidate capacity grows when a build needs more slots
GROWTH = 1.5


class BroadPhase:
    """Candidate pairs of blocks for the narrow phase, in a compact (CSR) list.

    Args:
        model: the :class:`granwarp.model.Model`.
        max_candidates: initial capacity in slots per block (the capacity is ``N max_candidates`` until
            a build needs more; it then grows to ``max(1.5 capacity, 1.25 total)``).
        skin: Verlet skin (m): boxes are expanded by ``skin / 2`` on every side and the list stays valid
            while no vertex has moved more than ``skin / 2`` since the build. Default ``0.1`` times the
            mean block radius: the candidate count grows only a little over the zero-skin count (the
            expanded box of a tet is about 10% wider per axis), and a block may travel 5% of a radius
            between builds (e.g. 0.1 mm for 2 mm tets: 1000 steps at 1 m/s with dt = 1e-7 s, 50 at
            20 m/s) while a build costs about as much as a few steps.
        exclude_vertex_neighbours: rule (b): leave out pairs of one grain that share a rest-mesh vertex
            while every beam of both blocks is intact.

    Arrays (Warp, on ``model.device``; ``N`` = block count, ``C`` = :attr:`capacity`):
      - ``candidate_block`` (C,) int32: partners ``j > i`` of block ``i`` in slots
        ``candidate_start[i] .. candidate_start[i + 1] - 1``, ascending; slots past ``total`` are stale.
      - ``candidate_owner`` (C,) int32: the block ``i`` of each slot (stale past ``total``).
      - ``candidate_start`` (N + 1,) int32: exclusive prefix sum of ``candidate_count``;
        ``candidate_start[N]`` is ``total`` (read by the per-step kernels, so a captured graph stays
        valid across builds that do not grow the capacity).
      - ``candidate_count`` (N,) int32: partners of each block.
        ``candidate_block``, ``candidate_owner`` (and the contact per-slot arrays) are reallocated when
        the capacity grows (:attr:`grow_count` increments: recapture graphs that use them).
      - ``counters`` (3,) int32: ``[0, max_needed, total]`` of the last counting pass;
        ``overflow`` (always 0) and ``max_needed`` are (1,) views of it.
      - ``watch`` (2,) float: ``[max_motion (m), beams_changed (0/1)]``; ``max_motion`` is a (1,) view.
      - ``block_beams`` (N,) vec4i: beam ids per block, -1 padded; ``block_vertex_ids`` (N,) vec4i:
        global rest-mesh vertex ids of each block.
      - ``block_lower``, ``block_upper`` (N,) vec3 m: expanded boxes at the build; ``block_center``
        (N,) vec3 m: centroids at the build, shifted by their world's :attr:`world_shift` (the hash-grid
        points); ``block_extent`` (N,) m, ``max_extent`` (1,) m.
      - ``build_displacement`` (N,) vec3 m and ``build_orientation`` (N,) quat: the pose at the build
        (displacements rather than world positions: their difference is exact in float32);
        ``build_beam_intact`` (B,) int32: the beam flags the exclusions were built with.
    """

    def __init__(self, model, max_candidates: int = 4, skin: float | None = None, exclude_vertex_neighbours: bool = True):
        if int(max_candidates) != max_candidates or max_candidates < 1:
            raise ConfigError(f"broad_phase.max_candidates must be a positive integer (got {max_candidates})")
        self.model = model
        self.device = model.device
        n = model.block_count
        host = model.host
        radius = np.linalg.norm(np.asarray(host["block_rest_vertices"], dtype=np.float64), axis=2).max(axis=1)
        if skin is None:
            skin = 0.1 * float(np.mean(radius)) if n else 0.0
        skin = float(skin)
        if not np.isfinite(skin) or skin < 0.0:
            raise ConfigError(f"broad_phase.skin must be a finite length >= 0 in m (got {skin})")
        self.skin = skin
        #: 0: off, 1 (True): while every beam of both blocks is intact, 2: always, 3: same fragment
        self.exclude_vertex_neighbours = int(exclude_vertex_neighbours)
        self.max_radius = float(radius.max()) if n else 0.0
        #: hash-grid cell width (m): the largest query radius is about 2 max_radius + skin
        self.cell_size = max(2.0 * self.max_radius + skin, 1.0e-30)
        rest = np.asarray(host["block_rest_position"], dtype=np.float64).reshape(-1, 3)
        shift = world_shifts(rest, host.get("block_world"), model.world_count, self.cell_size)
        #: (M,) vec3 m: where each world lies in the hash grid (its blocks' points shifted along x)
        self.world_shift = wp.array(shift.astype(np.float32), dtype=wp.vec3, device=self.device)
        hashed = rest + shift[host["block_world"]] if model.world_count > 1 else rest
        self.grid_dims = _grid_dims(hashed, self.cell_size, n)
        self.grid = wp.HashGrid(*self.grid_dims, device=self.device)

        dev = self.device
        beams = block_beam_table(host["beam_blocks"], n)
        self.block_beams = wp.array(beams, dtype=wp.vec4i, device=dev)
        tets = np.asarray(host["tets"], dtype=np.int64)
        if tets.size and tets.max() >= 2**31:
            raise GranwarpError("more than 2^31 mesh vertices: block_vertex_ids are int32")
        self.block_vertex_ids = wp.array(tets.astype(np.int32).reshape(n, 4), dtype=wp.vec4i, device=dev)

        #: largest partner count of one block in the last build (the initial slots per block before one)
        self.max_candidates = int(max_candidates)
        #: slots of ``candidate_block`` / ``candidate_owner`` (and of the contact per-slot arrays)
        self.capacity = max(n * self.max_candidates, 1)
        self.candidate_block = wp.full(self.capacity, -1, dtype=wp.int32, device=dev)
        self.candidate_owner = wp.zeros(self.capacity, dtype=wp.int32, device=dev)
        #: counts with one extra 0 at the end, so that their exclusive scan ends with the total
        self._count_ext = wp.zeros(n + 1, dtype=wp.int32, device=dev)
        self.candidate_count = self._count_ext[0:n]
        self.candidate_start = wp.zeros(n + 1, dtype=wp.int32, device=dev)
        self.counters = wp.zeros(3, dtype=wp.int32, device=dev)
        self.overflow = self.counters[kbp.OVERFLOW : kbp.OVERFLOW + 1]
        self.max_needed = self.counters[kbp.MAX_NEEDED : kbp.MAX_NEEDED + 1]
        self.watch = wp.zeros(2, dtype=float, device=dev)
        self.max_motion = self.watch[0:1]
        #: (M,) int32: 1 for a world that the skin watch stopped (:meth:`launch_motion`) until the next build
        self.world_frozen = wp.zeros(model.world_count, dtype=wp.int32, device=dev)

        self.block_lower = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.block_upper = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.block_center = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.block_extent = wp.zeros(n, dtype=float, device=dev)
        self.max_extent = wp.zeros(1, dtype=float, device=dev)
        self.build_displacement = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.build_orientation = wp.zeros(n, dtype=wp.quat, device=dev)
        self.build_beam_intact = wp.zeros(model.beam_count, dtype=wp.int32, device=dev)
        #: fragment label per block at the last build (mode 3), and a flag for its iteration
        self.block_fragment = wp.zeros(max(n, 1), dtype=wp.int32, device=dev)
        self._label_changed = wp.zeros(1, dtype=wp.int32, device=dev)
        #: the fragments of ``block_fragment`` numbered 0..F-1 (mode 3; renumbered at every build)
        self.fragment_index = FragmentIndex(model, self.block_fragment)
        #: number of candidate pairs of the last build (host int)
        self.total = 0
        #: number of builds so far, and how many times the capacity was grown (arrays reallocated)
        self.build_count = 0
        self.grow_count = 0

    # ------------------------------------------------------------------------------ building
    def build(self, state, beam_intact=None) -> int:
        """Rebuild the candidate list from ``state``; return the number of candidate pairs.

        ``beam_intact`` (B,) int32, optional: the beam flags to apply the exclusions with (default
        ``state.beam_intact``). A counting pass, a prefix sum, then a fill pass; when the pairs do not
        fit the capacity it grows (:meth:`_grow`) before the fill, so no pair is ever dropped. The only
        host read is that of ``counters`` after the counting pass; resets ``max_motion`` and the
        beam-change flag, and lets the worlds of ``state`` that the skin watch froze step again.
        """
        model = self.model
        intact = state.beam_intact if beam_intact is None else beam_intact
        self.max_extent.zero_()
        kbp.launch_block_bounds(model, state, self)
        self.grid.build(self.block_center, self.cell_size)
        if model.beam_count:
            wp.copy(self.build_beam_intact, intact)
        self.watch.zero_()
        if self.exclude_vertex_neighbours == 3:
            kbp.launch_fragment_labels(model, intact, self.block_fragment, self._label_changed)
            # the count pass and the scan below overwrite both scratch arrays (and _count_ext[N] is 0)
            self.fragment_index.number(model, scratch=(self._count_ext, self.candidate_start))
        self.counters.zero_()
        self._launch(intact, kbp.COUNT_PASS)
        wp.utils.array_scan(self._count_ext, self.candidate_start, inclusive=False)
        counters = self.counters.numpy()
        total = int(counters[kbp.TOTAL])
        if total > self.capacity:
            self._grow(total)
        self._launch(intact, kbp.FILL_PASS)
        self.total = total
        self.max_candidates = int(counters[kbp.MAX_NEEDED])
        self.build_count += 1
        # the list is valid for this state: the worlds the skin watch froze step again
        self.thaw(state)
        return self.total

    def _launch(self, intact, mode):
        kbp.launch_candidates(self.model, self, intact, mode)

    def rebuild(self, model, state, beam_intact=None) -> int:
        """Same as :meth:`build` (``model`` must be the model this broad phase was made for)."""
        if model is not self.model:
            raise GranwarpError("BroadPhase.rebuild: the model differs from the one the broad phase was built for")
        return self.build(state, beam_intact)

    def _grow(self, needed: int):
        """Capacity for at least ``needed`` slots: ``max(1.5 capacity, 1.25 needed)``."""
        self.resize(max(int(np.ceil(GROWTH * self.capacity)), int(np.ceil(1.25 * needed))))

    def resize(self, capacity: int):
        """Reallocate ``candidate_block`` / ``candidate_owner`` with ``capacity`` slots (contents lost)."""
        self.capacity = max(int(capacity), 1)
        self.candidate_block = wp.full(self.capacity, -1, dtype=wp.int32, device=self.device)
        self.candidate_owner = wp.zeros(self.capacity, dtype=wp.int32, device=self.device)
        self.grow_count += 1

    # ------------------------------------------------------------------------ skin checks
    def launch_motion(self, state):
        """Raise ``max_motion`` to the motion bound of ``state`` since the build, flag broken beams,
        and freeze the worlds that step once ``max_motion`` passed half the skin (``state.world_active``
        0 and :attr:`world_frozen` 1: the list may miss a contact; :meth:`thaw` after the next build
        lets them step again). Three launches, no host read: the solver's step launches them first,
        on its start state, so that no step runs on a list that may miss a contact."""
        kbp.launch_motion(self.model, state, self)
        kbp.launch_beam_change(self.model, state, self)
        kbp.launch_freeze(self.model, state, self)

    def thaw(self, state):
        """Let the worlds of ``state`` that :meth:`launch_motion` froze step again (the list is new)."""
        kbp.launch_thaw(self.model, state, self)

    def read_watch(self):
        """One host read: ``(max_motion in m, beams_changed as bool)`` since the last build."""
        w = self.watch.numpy()
        return float(w[0]), bool(w[1] != 0.0)

    def needs_rebuild(self) -> bool:
        """True when some vertex may have moved more than ``skin / 2`` since the build (reads
        ``max_motion``): the list may miss a contact, and a step on it freezes the worlds."""
        return self.read_watch()[0] > 0.5 * self.skin

    def beams_changed(self) -> bool:
        """True when a beam broke since the build (as recorded by :meth:`launch_motion`): pairs that
        were excluded may now touch, so build again."""
        return self.read_watch()[1]

    def motion_exceeded(self, state) -> bool:
        """Launch the motion check on ``state`` and return whether it exceeds ``skin / 2`` (one read)."""
        self.launch_motion(state)
        return self.needs_rebuild()

    # -------------------------------------------------------------------------- diagnostics
    def candidate_pairs(self) -> np.ndarray:
        """The candidate pairs of the last build, (M, 2) int64 with ``i < j``, sorted lexicographically."""
        total = int(self.candidate_start.numpy()[-1])
        blocks = self.candidate_block.numpy()[:total]
        owner = self.candidate_owner.numpy()[:total]
        pairs = np.stack([owner, blocks], axis=1).astype(np.int64)
        order = np.lexsort((pairs[:, 1], pairs[:, 0]))
        return pairs[order]
