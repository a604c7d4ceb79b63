"""The explicit solver: one call of :meth:`Solver.step` advances a State by ``dt``.

The step launches, in order: the skin watch (when a :class:`granwarp.Contacts` is given: it freezes the
worlds once its candidate list may miss a contact), the step gate, load reset, fragment rigid-body motion
(for the contact dashpot), beams, block-wall contact, block-block contact, load readout, integration, wall
motion, plate monitor (load, peak, work, each world's stop) and the step counter.
The stages add their loads and energies into fixed-point sums (:mod:`granwarp.kernels.loads`), which
the readout writes into the State: a step gives the same bits whatever order the GPU's threads come in. Each
stage leaves the worlds that have stopped, or are frozen, as they are (``State.world_active``). It allocates nothing and reads
nothing back to the host, so a sequence of steps can be captured as a CUDA graph.
"""

from __future__ import annotations

import functools

import warp as wp

from .fpu import flush_subnormals
from .kernels.beam import launch_beam_forces
from .kernels.fragment_motion import FragmentIndex, FragmentMotion
from .kernels.integrate import launch_integrate
from .kernels.launching import recording, run
from .kernels.loads import launch_read_loads, launch_reset_loads, make_load_sums
from .kernels.plate import launch_plate_monitor, launch_step_gate
from .kernels.wall_contact import launch_advance_walls, launch_wall_contact


class Solver:
    """Explicit bonded-block solver for a :class:`granwarp.Model`."""

    #: recorded steps kept (a step from one State into another and back needs two)
    RECORDINGS = 4

    def __init__(self, model):
        self.model = model
        if wp.get_device(model.device).is_cpu:
            flush_subnormals()  # subnormal operands slow the CPU kernels ~10x (granwarp/fpu.py)
        #: the step's fixed-point load and energy sums (:class:`granwarp.kernels.loads.LoadSums`)
        self.sums = make_load_sums(model)
        #: rigid-body motion of every fragment, recomputed at the start of each step
        self.fragments = FragmentMotion(model, self.sums)
        #: (1,) int32: whether some world takes the current step (``launch_step_gate``)
        self.stepping = wp.zeros(1, dtype=wp.int32, device=model.device)
        #: the grains as the fragments, for steps without block contact (one host read here)
        self.grain_fragments = FragmentIndex(model, model.block_grain_root)
        self.grain_fragments.number(model)
        #: record a step's launches once and replay them (False: launch every kernel each step)
        self.record_launches = True
        # recorded steps by (ids of the states, control and contacts, contacts layout, dt, fragment capacity)
        self._recordings = {}

    def fragment_index(self, contacts):
        """The :class:`granwarp.kernels.fragment_motion.FragmentIndex` a step with ``contacts`` uses:
        the broad phase's (renumbered at each rebuild), else the grains."""
        return contacts.broad.fragment_index if contacts is not None else self.grain_fragments

    def prepare(self, contacts):
        """Size the per-fragment arrays for the fragments of ``contacts`` (no-op when they fit): call
        it before capturing steps, so that the capture allocates nothing."""
        self.fragments.fit(self.model, self.fragment_index(contacts).capacity)

    def step(self, state_in, state_out, control, contacts, dt: float):
        """Advance ``state_in`` by ``dt`` seconds into ``state_out`` (may be the same object).

        Args:
            state_in, state_out: :class:`granwarp.State` of this solver's model (``model.state()``).
            control: :class:`granwarp.Control` (``model.control()``): gravity, wall velocities.
            contacts: the block-block contact of the model, a :class:`granwarp.Contacts` (candidate
                pairs from a broad phase with a Verlet skin, each pair's tangential history and spring
                energies; updated in place), or None: no block-block contact, blocks touch only the
                walls and pass through each other (fine for one grain, or grains that never meet).
                Make it with ``contacts = Contacts(model)`` and ``contacts.build(state)`` before the
                first step. Its candidate list stays valid while no vertex has moved more than half
                the skin (``contacts.broad.skin``, m) since the last build. The step first updates
                the watch on ``state_in`` and, once that bound is passed, does nothing: every world
                that stepped is frozen (``state_in.world_active`` 0,
                ``contacts.broad.world_frozen`` 1) until ``contacts.build(state)``, which lets them
                step again. So no step runs on a list that may miss a contact; to keep stepping,
                every few steps read ``motion, beams_changed = contacts.broad.read_watch()`` (m
                since the build, and whether a beam broke) and call ``contacts.build(state)`` when
                ``motion > 0.25 * contacts.broad.skin`` or ``beams_changed``. (The
                :class:`granwarp.Simulation` does this per chunk of steps: :meth:`granwarp.Simulation.advance`.)
            dt: time step (s), at most ``model.dt_critical``.

        Loads of this step are summed in :attr:`sums` and written into ``state_in.block_force/torque``,
        ``wall_force`` and ``measure_force``. Nothing is allocated or read back to the host. The
        step's launches are recorded the first time for a set of states, control, contacts (and
        their layout) and ``dt``, and replayed while those stay the same
        (:mod:`granwarp.kernels.launching`).
        """
        if not self.record_launches:
            self._launch_step(state_in, state_out, control, contacts, dt)
            return
        layout = (contacts.layout_version if contacts is not None else 0, float(dt), self.fragments.capacity)
        key = (id(state_in), id(state_out), id(control), id(contacts)) + layout
        found = self._recordings.get(key)
        if found is None:
            steps = []
            with recording(steps):
                self._launch_step(state_in, state_out, control, contacts, dt)
            # the objects are kept with their recording, so their ids stay theirs; the fragment arrays
            # may have been sized in the recording: key it as they are now
            key = key[:-1] + (self.fragments.capacity,)
            found = self._recordings[key] = ((state_in, state_out, control, contacts), steps)
            while len(self._recordings) > self.RECORDINGS:
                del self._recordings[next(iter(self._recordings))]
        for operation in found[1]:
            operation()

    def _launch_step(self, state_in, state_out, control, contacts, dt: float):
        """The launches of :meth:`step`, in order (through :mod:`granwarp.kernels.launching`)."""
        model = self.model
        if contacts is not None:
            # the skin watch of the start state (it freezes the worlds if the list may miss a contact)
            contacts.broad.launch_motion(state_in)
        if state_out is not state_in:
            for name in state_in.carried_names:
                run(functools.partial(wp.copy, getattr(state_out, name), getattr(state_in, name)))
        launch_step_gate(model, state_in, self.stepping)
        sums = self.sums
        launch_reset_loads(model, state_in, sums)
        # fragments: the broad phase's (renumbered at each rebuild), else the grains
        self.fragments.update(model, state_in, self.fragment_index(contacts))
        launch_beam_forces(model, state_in, state_out, sums, dt)
        launch_wall_contact(model, state_in, state_out, control, dt, self.fragments, sums)
        if contacts is not None:
            contacts.collide_and_apply(model, state_in, state_out, dt, self.fragments, sums)
        launch_read_loads(model, state_in, state_out, sums)
        launch_integrate(model, state_in, state_out, control, dt)
        launch_advance_walls(model, state_in, state_out, control, dt)
        launch_plate_monitor(model, state_in, state_out, control, dt, self.stepping)
