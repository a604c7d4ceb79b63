"""Model (static), State (per step) and Control (what the user drives).

All quantities are SI: m, kg, s, N, Pa. Arrays are Warp arrays on ``model.device``; shapes use
``N = block_count``, ``B = beam_count``, ``W = wall_count``, ``P = measure_count``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .geometry import quat_to_matrix

#: :attr:`Control.world_step_limit` of a world without a limit
NO_STEP_LIMIT = 2**31 - 1


class Model:
    """Everything that does not change during a run, built by :class:`granwarp.ModelBuilder`.

    Blocks (one rigid tetrahedron each):
      - ``block_rest_position`` (N,) vec3, m: rest centroid in world coordinates.
      - ``block_rest_vertices`` (4N,) vec3, m: vertices relative to the centroid in the body frame
        (the rest orientation is the identity), vertex ``k`` of block ``i`` at ``4 i + k``.
      - ``block_volume`` (N,) m^3, ``block_mass`` (N,) kg (physical, gravity acts on it),
        ``block_inv_mass`` (N,) 1/kg (inertial, includes mass scaling).
      - ``block_inv_inertia`` (N,) mat33, 1/(kg m^2): inverse of the full body-frame inertia tensor
        about the centroid (with mass scaling); the tensor itself is ``host["block_inertia"]``
        (without the scaling; kernels that need it invert this one).
      - ``block_radius`` (N,) m: largest centroid-vertex distance.
      - ``block_face_area`` (N,) m^2: mean area of the block's four faces (the reference area
        ``A_ref`` of the overlap-volume contact law).
      - ``block_grain`` (N,) int32: the grain each block was meshed from; ``block_grain_root``
        (N,) int32: the smallest block index of that grain (the fragment label of an unbroken grain).
    Beams (one per pair of face-sharing tets of one grain):
      - ``beam_blocks`` (B,) vec2i, ``beam_rest_rotation`` (B,) quat: the rest frame as the rotation
        whose columns are the axis e1 (from block i to j), e2, e3 (``host["beam_rest_frame"]`` holds
        the float64 matrices, rows e1, e2, e3); the rest chord x0_j - x0_i is ``beam_rest_length e1``;
        ``beam_rest_length`` (B,) m,
        ``beam_area`` (B,) m^2 (the shared face), ``beam_axial_stiffness`` E A / L,
        ``beam_torsion_stiffness`` G J / L, ``beam_bending_stiffness`` E I / ((1 + Phi) L^3) (N/m),
        ``beam_shear_factor`` Phi, ``beam_damping`` beta (s), ``beam_tensile_strength`` and
        ``beam_shear_strength`` (Pa; each times the beam's Weibull factor
        ``host["beam_strength_factor"]``, 1 without ``material.weibull_modulus``),
        ``beam_softening_limit`` kappa_f: the failure ratio at which a softening beam's stress is
        zero and it breaks (1: brittle, the default; from ``material.fracture_energy``, see
        :func:`granwarp.builder.softening_limit`).
    Walls: ``wall_normal`` (W,) unit vec3 into the domain, ``wall_friction`` (W,).
    Contact: ``world_contact_normal_stiffness`` (M,) kn (Pa/m) and ``world_contact_shear_stiffness`` (M,)
    ks (Pa/m) of each world (from its own blocks' size: the stiffness of the single run it is;
    ``contact_normal_stiffness`` and ``contact_shear_stiffness``, floats, are world 0's),
    ``contact_damping_ratio`` (from the restitution, :func:`granwarp.material.restitution_damping_factor`), ``contact_friction`` (block-block),
    ``contact_law`` (int: the index of ``material.contact_law`` in :data:`granwarp.material.CONTACT_LAWS`,
    0 common plane, 1 overlap volume; the contact stages pick their kernels by it).
    Measuring points: ``measure_wall`` (P,) int32, ``measure_center`` (P,) vec3, ``measure_radius`` (P,),
    ``measure_world`` (P,) int32.
    Worlds (an ensemble's realisations in one model, :meth:`granwarp.ModelBuilder.begin_world`; one
    world otherwise): ``world_count`` (int, ``M``), ``world_wall_count`` (int, ``W / M``: every world
    has the same walls, world ``w``'s wall ``k`` at ``w W/M + k``), ``block_world`` (N,) int32,
    ``wall_world`` (W,) int32, ``world_plate_wall`` and ``world_base_wall`` (M,) int32 (global wall
    indices, -1: none). Blocks, beams, grains and measuring points of a world are contiguous
    (``host["world_block_start"]`` etc., (M + 1,) prefix arrays); blocks of different worlds never
    touch. ``plate_wall`` and ``base_wall`` are world 0's.
    """

    def __init__(self):
        self.device = None
        self.block_count = 0
        self.beam_count = 0
        self.wall_count = 0
        self.measure_count = 0
        self.grain_count = 0
        #: realisations in the model (worlds) and the walls of each
        self.world_count = 1
        self.world_wall_count = 0
        #: block-wall pair slots per block (``K``: the smaller of the walls of a world and
        #: :data:`granwarp.kernels.wall_contact.WALL_SLOTS`)
        self.wall_slot_count = 0
        #: normal contact law, index in granwarp.material.CONTACT_LAWS (0: common plane)
        self.contact_law = 0
        #: wall index of the pressure plate (-1: none) and of the base it presses against (-1: none)
        self.plate_wall = -1
        self.base_wall = -1
        #: plate load (N) at which ``State.stop_step`` is set (huge: never)
        self.plate_stop_force = 3.0e38
        # host-side float64 copies used for diagnostics and outputs
        self.host = {}

    def state(self) -> "State":
        """Return a new State at the start of a run: zero displacement, identity orientation, and the
        grains' initial rigid motions (:meth:`initial_velocities`, the ``velocity`` and
        ``angular_velocity`` given to :meth:`granwarp.ModelBuilder.add_grains`; zero when none were
        given)."""
        state = State(self)
        v, w = self.initial_velocities()
        if np.any(v) or np.any(w):
            state.set_velocities(self, v, w)
        return state

    def initial_velocities(self):
        """Per-block velocity (N,3) m/s and angular velocity (N,3) rad/s (world frame, numpy float64)
        of the grains' rigid motions: ``v_g + w_g x (x0 - c_g)`` for a block of grain ``g`` with rest
        centroid ``x0``, ``v_g`` and ``w_g`` from :meth:`granwarp.ModelBuilder.add_grains` and ``c_g``
        the grain's volume centroid (m). Zeros for a model built without them."""
        h = self.host
        n = self.block_count
        if "grain_velocity" not in h or "block_grain" not in h:
            return np.zeros((n, 3)), np.zeros((n, 3))
        g = h["block_grain"]
        w = np.asarray(h["grain_angular_velocity"], dtype=np.float64)[g]
        offset = h["block_rest_position"] - h["grain_center"][g]
        v = np.asarray(h["grain_velocity"], dtype=np.float64)[g] + np.cross(w, offset)
        return v, w

    def control(self) -> "Control":
        """Return a new Control with the model's gravity and zero wall velocities."""
        return Control(self)


class State:
    """What changes every step.

      - ``block_displacement`` (N,) vec3, m: u = x - x0 (kept small for float32 precision).
      - ``block_orientation`` (N,) quat (x, y, z, w): rotation from the rest orientation.
      - ``block_velocity`` (N,) vec3 m/s, ``block_angular_velocity`` (N,) vec3 rad/s (world frame).
      - ``block_angular_momentum`` (N,) vec3 kg m^2/s (world frame, about the block centroid): the
        integrated rotational state; ``block_angular_velocity`` is derived from it every step. Set
        both with :meth:`set_velocities`.
      - ``block_force`` (N,) vec3 N, ``block_torque`` (N,) vec3 N m: accumulators of this step.
      - ``beam_intact`` (B,) int32: 1 while the beam holds, 0 once broken (forever).
      - ``beam_damage`` (B,) float32: softening damage ``D`` of each beam (0 undamaged, 1 once broken;
        between only with ``material.fracture_energy``, :mod:`granwarp.kernels.beam`); its loads are
        ``(1 - D)`` times the elastic ones.
      - ``wall_position`` (W,) vec3d m: a point of each wall plane (the plate moves), in float64
        so that a plate advanced by ``v dt`` for 10^6 steps does not drift by float32 rounding.
      - ``wall_force`` (W,) vec3 N: force the blocks exert on each wall in this step.
      - ``block_wall_slots`` (N,) int32: the walls of block ``i``'s ``K = Model.wall_slot_count`` pair
        slots, 8 bits each (slot ``s`` in bits ``8 s`` to ``8 s + 7``: the index of the wall in the
        block's world + 1, 0 for a free slot). A pair takes a free slot when it closes and gives it
        back when it opens, so a block keeps history for at most ``K`` walls at once (three: a
        box's corner); the wall stage and the fragment sums read only the slots in use.
      - ``wall_tangential`` (N K,) vec3 m: tangential spring history of each block-wall pair (block
        ``i``'s slot ``s`` at ``i K + s``).
      - ``wall_normal_spring`` (N K,) vec2 (J, m): energy stored in the normal spring of each
        block-wall pair (the spring's work since the pair touched, ``sum kn A (d^2 - d_prev^2) / 2``;
        under the overlap-volume law the potential ``kn V^2 / (2 A_ref)``) and its overlap at the
        last step (``V / A_ref`` under that law); sizes the contact dashpot.
      - ``wall_slot_overflow`` (M,) int32, per world: block-wall contacts (summed over the steps) that
        found all ``K`` slots of their block taken; such a contact acts for its step without a
        tangential spring and loses its spring's work at once (booked as contact loss). 0 in a box
        unless a block touches four of its walls at once.
      - ``measure_force`` (P,) N: wall-normal force inside each measuring circle in this step.
      - ``world_active`` (M,) int32: 1 while the world steps, 0 once it has stopped (its plate load
        reached ``model.plate_stop_force``, or its step limit :attr:`Control.world_step_limit`): a
        stopped world's blocks, beams, contacts and walls stay as they were at its last step.
      - ``energy_broken``, ``energy_friction`` (M,) float64 J, per world: accumulated dissipation (the elastic
        energy of the beams at the step they broke, and the softening beams' dissipation as their
        damage grows; the Coulomb slip of the contacts).
      - Energy budget accumulators, float64 J, booked on the device every step (each thread adds to
        the bin of the block or beam it owns, so there is no contended atomic; only the sums mean
        something, :func:`granwarp.diagnostics.energy_budget` takes them at output):
        ``block_energy_damping`` (N,) work taken by Cundall local damping (force and torque, on the
        mid-step velocities relative to the rig's reference field), ``block_work_damping_reference``
        (N,) the work the local damping force does along that field (any sign; see
        :mod:`granwarp.kernels.integrate`), ``beam_energy_damping`` (B,) work taken by the beams' dashpots
        (``beta d_dot^T K d_dot dt``), ``block_energy_dashpot`` (N,) work taken by the normal dashpots
        of the contacts (wall contacts in the block's bin, a block pair in the bin of its second
        block), ``block_energy_contact_loss`` (N,) the work left in the springs of contacts that
        opened (the contact law is not conservative: positive when it kept energy, negative when it
        gave back more than it took), booked the same way.
      - ``wall_contact_work`` (N K,) float64 J: work done on the springs (normal and tangential, the
        friction share taken out) of each block-wall contact since it closed: the energy it holds.
        (The block pairs keep theirs in :attr:`granwarp.contacts.Contacts.work`.)
      - ``wall_work`` (W,) float64 J: work of each wall on the blocks (``-wall_force . v_wall dt``).
      - ``step_counter`` (1,) int32: steps taken (counted on the device).
      - Per world, (M,): ``plate_peak_force`` N: largest plate load so far; ``plate_work`` float64 J:
        work of the plate on the blocks; ``stop_step`` int32: the step at which the plate load first
        reached ``model.plate_stop_force`` (-1: not yet).
    """

    def __init__(self, model: Model):
        device = model.device
        n = model.block_count
        self.block_displacement = wp.zeros(n, dtype=wp.vec3, device=device)
        q = np.zeros((n, 4), dtype=np.float32)
        q[:, 3] = 1.0
        self.block_orientation = wp.array(q, dtype=wp.quat, device=device)
        self.block_velocity = wp.zeros(n, dtype=wp.vec3, device=device)
        self.block_angular_velocity = wp.zeros(n, dtype=wp.vec3, device=device)
        self.block_angular_momentum = wp.zeros(n, dtype=wp.vec3, device=device)
        self.block_force = wp.zeros(n, dtype=wp.vec3, device=device)
        self.block_torque = wp.zeros(n, dtype=wp.vec3, device=device)
        self.beam_intact = wp.ones(model.beam_count, dtype=wp.int32, device=device)
        self.beam_damage = wp.zeros(model.beam_count, dtype=float, device=device)
        wall_point = model.host.get("wall_point", np.zeros((0, 3)))
        self.wall_position = wp.array(np.asarray(wall_point, dtype=np.float64).reshape(-1, 3), dtype=wp.vec3d, device=device)
        self.wall_force = wp.zeros(model.wall_count, dtype=wp.vec3, device=device)
        self.block_wall_slots = wp.zeros(n, dtype=wp.int32, device=device)
        self.wall_tangential = wp.zeros(n * model.wall_slot_count, dtype=wp.vec3, device=device)
        self.wall_normal_spring = wp.zeros(n * model.wall_slot_count, dtype=wp.vec2, device=device)
        self.wall_slot_overflow = wp.zeros(model.world_count, dtype=wp.int32, device=device)
        self.measure_force = wp.zeros(model.measure_count, dtype=float, device=device)
        m = model.world_count
        self.world_active = wp.ones(m, dtype=wp.int32, device=device)
        self.energy_broken = wp.zeros(m, dtype=wp.float64, device=device)
        self.energy_friction = wp.zeros(m, dtype=wp.float64, device=device)
        self.step_counter = wp.zeros(1, dtype=wp.int32, device=device)
        self.plate_peak_force = wp.zeros(m, dtype=float, device=device)
        self.plate_work = wp.zeros(m, dtype=wp.float64, device=device)
        self.stop_step = wp.full(m, -1, dtype=wp.int32, device=device)
        self.block_energy_damping = wp.zeros(n, dtype=wp.float64, device=device)
        self.block_work_damping_reference = wp.zeros(n, dtype=wp.float64, device=device)
        self.beam_energy_damping = wp.zeros(model.beam_count, dtype=wp.float64, device=device)
        self.block_energy_dashpot = wp.zeros(n, dtype=wp.float64, device=device)
        self.block_energy_contact_loss = wp.zeros(n, dtype=wp.float64, device=device)
        self.wall_contact_work = wp.zeros(n * model.wall_slot_count, dtype=wp.float64, device=device)
        self.wall_work = wp.zeros(model.wall_count, dtype=wp.float64, device=device)

    #: per-run scalars, energy accumulators and the beams' damage (written only where it grows) that
    #: a step carries over from ``state_in`` when ``state_out`` is another State
    carried_names = (
        "world_active",
        "beam_damage",
        "energy_broken",
        "energy_friction",
        "step_counter",
        "plate_peak_force",
        "plate_work",
        "stop_step",
        "block_energy_damping",
        "block_work_damping_reference",
        "beam_energy_damping",
        "block_energy_dashpot",
        "block_energy_contact_loss",
        "wall_work",
        "wall_slot_overflow",
    )

    #: names of the arrays that make up the complete state (checkpoints save exactly these): the
    #: per-step arrays, then everything carried
    array_names = (
        "block_displacement",
        "block_orientation",
        "block_velocity",
        "block_angular_velocity",
        "block_angular_momentum",
        "block_force",
        "block_torque",
        "beam_intact",
        "wall_position",
        "wall_force",
        "block_wall_slots",
        "wall_tangential",
        "wall_normal_spring",
        "measure_force",
        "wall_contact_work",
    ) + carried_names

    def set_velocities(self, model: Model, velocity, angular_velocity):
        """Set block velocities (N,3) m/s and angular velocities (N,3) rad/s (world frame) from numpy,
        with the matching angular momenta for the current orientations."""
        w = np.asarray(angular_velocity, dtype=np.float64).reshape(-1, 3)
        R = quat_to_matrix(self.block_orientation.numpy().astype(np.float64))
        inertia = model.host["block_inertia"] * model.mass_scaling
        momentum = np.einsum("nij,njk,nlk,nl->ni", R, inertia, R, w)
        self.block_velocity.assign(np.asarray(velocity, dtype=np.float32).reshape(-1, 3))
        self.block_angular_velocity.assign(w.astype(np.float32))
        self.block_angular_momentum.assign(momentum.astype(np.float32))

    def assign(self, other: "State"):
        """Copy every array of ``other`` into this state (no allocation)."""
        for name in self.array_names:
            wp.copy(getattr(self, name), getattr(other, name))


class Control:
    """What the user drives: ``gravity`` (1,) vec3 m/s^2, ``wall_velocity`` (W,) vec3 m/s,
    ``local_damping`` (Cundall's alpha, 0 = off), ``world_step_limit`` (M,) int32: the steps each
    world takes before it stops (a huge number: no limit; a plate run's ``plate.stop_displacement``)."""

    def __init__(self, model: Model):
        g = np.asarray(model.host.get("gravity", (0.0, 0.0, -9.81)), dtype=np.float32).reshape(1, 3)
        self.gravity = wp.array(g, dtype=wp.vec3, device=model.device)
        self.wall_velocity = wp.zeros(model.wall_count, dtype=wp.vec3, device=model.device)
        self.local_damping = float(model.host.get("local_damping", 0.0))
        self.world_step_limit = wp.full(model.world_count, NO_STEP_LIMIT, dtype=wp.int32, device=model.device)

    def set_wall_velocity(self, wall: int, velocity):
        """Prescribe the velocity (m/s, vec3) of one wall (e.g. the pressure plate)."""
        v = self.wall_velocity.numpy()
        v[wall] = np.asarray(velocity, dtype=np.float32)
        self.wall_velocity.assign(v)
