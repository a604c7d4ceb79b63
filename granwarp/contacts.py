"""Contacts: block-block candidate pairs (broad phase) with their tangential history.

The candidate list is built outside the step (:meth:`Contacts.build`); inside the step
(:meth:`Contacts.collide_and_apply`, called by :meth:`granwarp.Solver.step`) every candidate pair goes
through a cheap separation filter and those that may touch through the common plane and the contact
law. The step watches the motion since the build first: past half the Verlet skin it freezes the
worlds (they take no step until the next build), so no contact is ever missed. The simulation loop
reads the watch once per chunk of steps and rebuilds past a quarter skin, after a freeze, and after
a beam broke (so that newly freed neighbours become candidates).
"""

from __future__ import annotations

import math

import warp as wp

from .broad_phase import BroadPhase
from .kernels.block_contact import launch_block_contact, launch_remap_history, launch_reset_stats


class Contacts:
    """Preallocated block-block contact state.

    - ``broad``: the :class:`BroadPhase` (compact candidate list, counts, counters, motion watch).
    - ``history`` (capacity,) vec3 m: tangential spring of the pair in each candidate slot.
    - ``offset`` (capacity,) float m: overlap the pair had when first evaluated, not counted as
      penetration (-1 for a slot not yet evaluated; see :mod:`granwarp.kernels.block_contact`); the
      overlap volume (m^3) under the overlap-volume contact law.
    - ``work`` (capacity,) float64 J: work done on the springs of the pair in each slot since it
      closed, the energy that contact holds (see :mod:`granwarp.kernels.block_contact`).
    - ``normal_spring`` (capacity,) vec2 (J, m): energy stored in the pair's normal spring (the
      spring's work since the pair touched; under the overlap-volume law its potential ``W``) and its
      overlap at the last step (``V / A_ref`` under that law); sizes the dashpot.
    - ``stats`` (2 M,) float: ``[active contacts, deepest overlap (m)]`` of each world's last step.

    The per-slot arrays have :attr:`BroadPhase.capacity` slots (only the first ``broad.total`` are
    used) and are reallocated with it (compare :attr:`layout_version`).
    """

    def __init__(self, model, max_candidates: int = 4, skin: float | None = None):
        self.model = model
        # blocks of one fragment do not contact each other, except across a broken beam (see
        # granwarp.kernels.broad_phase): the vertex-neighbour rule (mode 1) set off breakage cascades
        self.broad = BroadPhase(model, max_candidates=max_candidates, skin=skin, exclude_vertex_neighbours=3)
        self.stats = wp.zeros(2 * model.world_count, dtype=float, device=model.device)
        self.active_count = wp.zeros(1, dtype=wp.int32, device=model.device)
        self._allocate_slots()
        self._built = False

    def _allocate_slots(self):
        """Per-slot arrays for the broad phase's capacity: history 0, offset -1 (new slots), work 0."""
        cap, dev = self.broad.capacity, self.model.device
        self.history = wp.zeros(cap, dtype=wp.vec3, device=dev)
        self.offset = wp.full(cap, -1.0, dtype=float, device=dev)
        self.work = wp.zeros(cap, dtype=wp.float64, device=dev)
        self.normal_spring = wp.zeros(cap, dtype=wp.vec2, device=dev)
        #: scratch of the two-pass contact stage: slots that passed the filter (``active_count`` of them)
        self.active_slot = wp.zeros(cap, dtype=wp.int32, device=dev)

    def build(self, state) -> int:
        """Rebuild the candidate list for ``state``, carrying each pair's tangential history over.

        Returns the number of candidate pairs. Reallocates the per-slot arrays only when the
        capacity grew (a captured graph must then be captured again: compare :attr:`layout_version`).
        The previous list is kept only during the call, for the remap (temporary copies, 36 B per
        slot, unless the capacity grew: then the old arrays themselves). Lets the worlds of
        ``state`` that the skin watch froze step again."""
        broad = self.broad
        if not self._built:
            total = broad.build(state)
            if len(self.history) != broad.capacity:
                self._allocate_slots()
            self._built = True
            return total
        old_block = wp.clone(broad.candidate_block)
        old_start = wp.clone(broad.candidate_start)
        old_capacity = broad.capacity
        total = broad.build(state)
        if broad.capacity != old_capacity:
            old = (self.history, self.offset, self.work, self.normal_spring)
            self._allocate_slots()
        else:
            old = (wp.clone(self.history), wp.clone(self.offset), wp.clone(self.work), wp.clone(self.normal_spring))
        launch_remap_history(self.model, old_block, old_start, old, self)
        return total

    @property
    def layout_version(self) -> int:
        """Changes whenever the candidate arrays or the fragment arrays were reallocated (a capacity grew)."""
        return self.broad.grow_count + self.broad.fragment_index.version

    def collide_and_apply(self, model, state_in, state_out, dt: float, fragments, sums):
        """Contact loads of all candidate pairs, the friction, dashpot and the work left by opened
        contacts into ``sums`` (the step's :class:`granwarp.kernels.loads.LoadSums`, read out into the
        State by the solver); spring work into :attr:`work`; ``fragments``: the
        :class:`granwarp.kernels.fragment_motion.FragmentMotion` of ``state_in``."""
        launch_reset_stats(model, self, state_in)
        launch_block_contact(model, self, state_in, state_out, dt, fragments, sums)

    def held_energy(self, world: int | None = None) -> float:
        """Energy (J) the springs of the touching block pairs hold: the sum of :attr:`work` (one host
        read), of one world's pairs when ``world`` is given. Summed exactly (``math.fsum``), so that
        the result does not depend on which slots the candidate list gave the pairs."""
        work = self.work.numpy()[: self.broad.total]
        if world is not None and self.model.world_count > 1:
            owner = self.broad.candidate_owner.numpy()[: self.broad.total]
            work = work[self.model.host["block_world"][owner] == world]
        return math.fsum(work[work != 0.0].tolist())

    def read_stats(self, world: int | None = None):
        """``(active contacts, deepest overlap in m)`` of the last step (one host read): of one world, or
        of all (the sum and the deepest) when ``world`` is None."""
        s = self.stats.numpy().reshape(-1, 2)
        if world is None:
            return int(s[:, 0].sum()), float(s[:, 1].max())
        return int(s[world, 0]), float(s[world, 1])
