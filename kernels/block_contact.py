"""Block-block contact stage: common plane (or overlap volume) of each candidate pair, penalty force with friction.

Two passes over the candidate slots of :class:`granwarp.broad_phase.BroadPhase` (slot ``s <
candidate_start[N]`` holds the pair ``candidate_owner[s] = i < j = candidate_block[s]``): a cheap filter (bounding spheres, face planes) that lists
the slots that may touch, then one thread per listed slot. The common plane of the two tets
(:func:`granwarp.kernels.narrow_phase.tet_tet_common_plane`) gives the normal from ``i`` to ``j``, the
overlap depth, the contact point and area; :func:`granwarp.kernels.contact_force.contact_law` gives
the load on ``j`` (minus it on ``i``), applied at the contact point. The tangential history lives in
the slot and is carried over rebuilds by :func:`remap_history_kernel`.

Overlap offset: a pair can enter the list already overlapping, when a beam broke and freed blocks of
one grain (rigid tets of a deforming bonded lattice overlap their neighbours by about the strain
times their size). Counting that overlap as a penetration creates energy: in a 2 m/s collision of
two grains the kinetic energy doubled and every beam broke. Each slot therefore keeps the overlap it
had when it was first evaluated (``offset``, -1 = new slot) and pushes only on ``depth - offset``;
the offset only ever decreases (``offset = min(offset, depth)``), so once the blocks separate the pair
is a plain contact. Pairs that enter the list apart (every pair of two grains, the skin sees to that)
get offset 0.

Overlap-volume law (``Model.contact_law`` = :data:`OVERLAP_VOLUME`, its own kernel: the law is a
compile-time constant): pass 2 takes the overlap volume ``V`` of the two tets and its gradient
(:func:`granwarp.kernels.overlap.tet_tet_overlap`) instead of the common plane, the spring is the
potential ``W = kn V d / 2``, ``d = smax(d_v, V / A_ref)`` (``d_v`` the vertex depth,
``A_ref`` the smaller of the two blocks' mean face areas, ``Model.block_face_area``; see
:mod:`granwarp.kernels.contact_force`) applied as its exact force and torques
(:func:`granwarp.kernels.overlap.overlap_wrench` and the vertices' pushes), and the dashpot and
the tangential spring act along the overlap's normal at its centroid. ``offset`` holds ``V0``
(m^3), the overlap volume of the first evaluation, on the same rule; such a pair pushes on
``V - V0`` with ``d = smax(0, (V - V0) / A_ref)`` and no vertex push. The slot's ``normal_spring`` holds ``(W, F_s / (kn A))``
(the spring's force as an equivalent overlap; the contact normal is that force's direction) and its ``work``
``W`` plus the tangential spring's work: an opened pair hands only the latter to
``block_energy_contact_loss`` (``W`` went back into the motion).

Energy (float64 J, see :mod:`granwarp.kernels.contact_force`): the spring work accumulates in the
slot (``work``, carried over rebuilds like the history: the energy that contact holds); when the pair
opens, what is left there (the law is not conservative) moves to the bin of the pair's second block
``j`` in ``block_energy_contact_loss``, and the dashpot work of each step goes to ``j``'s bin of
``block_energy_dashpot`` (each through the step's fixed-point sums, :mod:`granwarp.kernels.loads`, instead of one
global address that every contact of a GPU step would queue on).
"""

import warp as wp

from .contact_force import (
    COMMON_PLANE,
    OVERLAP_VOLUME,
    contact_law,
    energy_dashpot,
    inverse_point_mass,
    overlap_spring,
    rigid_velocity,
)
from .launching import launch, run
from .loads import (
    FixedUnits,
    LoadSums,
    add_block_energy,
    add_block_load,
    add_world_energy,
    from_fixed_energy,
    to_fixed_energy,
    vec2l,
)
from .narrow_phase import tet_tet_common_plane
from .overlap import depth_wrench, overlap_wrench, tet_tet_overlap
from .wall_contact import block_vertices

wp.set_module_options({"enable_backward": False})


@wp.func
def face_separates(p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, apex: wp.vec3, b0: wp.vec3, b1: wp.vec3, b2: wp.vec3, b3: wp.vec3):
    """True when the plane of face (p0, p1, p2), oriented away from ``apex``, has all of B outside."""
    n = wp.cross(p1 - p0, p2 - p0)
    if wp.dot(n, apex - p0) > 0.0:
        n = -n
    d = wp.dot(n, p0)
    return wp.min(wp.min(wp.dot(n, b0), wp.dot(n, b1)), wp.min(wp.dot(n, b2), wp.dot(n, b3))) > d


@wp.func
def tets_separated_fast(
    a0: wp.vec3, a1: wp.vec3, a2: wp.vec3, a3: wp.vec3, b0: wp.vec3, b1: wp.vec3, b2: wp.vec3, b3: wp.vec3
):
    """Cheap sufficient test for separation: one of the 8 face planes separates the tets (a pair
    that fails it goes to the full 44-axis common plane)."""
    if face_separates(a0, a1, a2, a3, b0, b1, b2, b3):
        return True
    if face_separates(a0, a1, a3, a2, b0, b1, b2, b3):
        return True
    if face_separates(a0, a2, a3, a1, b0, b1, b2, b3):
        return True
    if face_separates(a1, a2, a3, a0, b0, b1, b2, b3):
        return True
    if face_separates(b0, b1, b2, b3, a0, a1, a2, a3):
        return True
    if face_separates(b0, b1, b3, b2, a0, a1, a2, a3):
        return True
    if face_separates(b0, b2, b3, b1, a0, a1, a2, a3):
        return True
    return face_separates(b1, b2, b3, b0, a0, a1, a2, a3)


@wp.kernel
def contact_filter_kernel(
    # model
    block_rest_position: wp.array(dtype=wp.vec3),
    block_rest_vertices: wp.array(dtype=wp.vec3),
    block_radius: wp.array(dtype=float),
    # candidates
    candidate_block: wp.array(dtype=wp.int32),
    candidate_owner: wp.array(dtype=wp.int32),
    candidate_start: wp.array(dtype=wp.int32),
    block_count: int,
    contact_law: int,
    block_world: wp.array(dtype=wp.int32),
    # state in
    world_active: wp.array(dtype=wp.int32),
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    block_fragment: wp.array(dtype=wp.int32),
    # outputs
    history_out: wp.array(dtype=wp.vec3),
    offset: wp.array(dtype=float),
    normal_spring: wp.array(dtype=wp.vec2),
    frag_contact_energy: wp.array(dtype=vec2l),
    active_slot: wp.array(dtype=wp.int32),
    active_count: wp.array(dtype=wp.int32),
    work: wp.array(dtype=wp.float64),
    sums: LoadSums,
):
    """Pass 1: cheap separation tests (bounding spheres, then the 8 face planes) on every candidate
    slot; the slots that may touch are appended to ``active_slot`` for the full common plane. Keeps
    the expensive pass dense, so no GPU warp waits on one thread's 44-axis search. Also sums the
    stored spring energy of each fragment's contacts with other fragments into
    ``frag_contact_energy`` (indexed by the fragment number, zeroed by the caller; counts of
    its world's energy units, fine and coarse). ``contact_law``:
    ``Model.contact_law`` (what an opened slot's ``work`` holds)."""
    s = wp.tid()
    if s >= candidate_start[block_count]:
        return
    i = candidate_owner[s]
    j = candidate_block[s]
    world = block_world[i]
    if world_active[world] == 0:  # a stopped world's contacts stay as they are
        return
    x_i = block_rest_position[i] + block_displacement[i]
    x_j = block_rest_position[j] + block_displacement[j]
    reach = block_radius[i] + block_radius[j]
    separated = wp.length_sq(x_j - x_i) > reach * reach
    if not separated:
        q_i = block_orientation[i]
        q_j = block_orientation[j]
        a0, a1, a2, a3 = block_vertices(x_i, q_i, block_rest_vertices, i)
        b0, b1, b2, b3 = block_vertices(x_j, q_j, block_rest_vertices, j)
        separated = tets_separated_fast(a0, a1, a2, a3, b0, b1, b2, b3)
    if separated:
        if contact_law == OVERLAP_VOLUME and work[s] != wp.float64(0.0):
            # the slot's work holds the potential W of its last step, which went back into the motion
            work[s] = work[s] - wp.float64(normal_spring[s][0])
        history_out[s] = wp.vec3(0.0)
        offset[s] = 0.0
        normal_spring[s] = wp.vec2(0.0)
        if work[s] != wp.float64(0.0):
            add_block_energy(sums, world, j, wp.float64(0.0), work[s])
            work[s] = wp.float64(0.0)
        return
    energy = normal_spring[s][0]
    if energy > 0.0:
        f_i = block_fragment[i]
        f_j = block_fragment[j]
        if f_i != f_j:
            e = to_fixed_energy(wp.float64(energy), sums.units[world], sums.overflow, world)
            wp.atomic_add(frag_contact_energy, f_i, e)
            wp.atomic_add(frag_contact_energy, f_j, e)
    slot = wp.atomic_add(active_count, 0, 1)
    active_slot[slot] = s


@wp.func
def fragment_pair_energy(frag_contact_energy: wp.array(dtype=vec2l), f_i: int, f_j: int, u: FixedUnits) -> float:
    """The smaller of two fragments' sums of stored contact energy (J)."""
    a = frag_contact_energy[f_i]
    b = frag_contact_energy[f_j]
    return float(wp.min(from_fixed_energy(a[0], a[1], u), from_fixed_energy(b[0], b[1], u)))


def make_block_contact_kernel(law: int):
    """The pass-2 kernel of the contact law ``law`` (:data:`COMMON_PLANE` or :data:`OVERLAP_VOLUME`,
    ``Model.contact_law``): the law is a compile-time constant, so each kernel holds one law's code
    (the common plane's is the kernel it always was). The overlap-volume kernel is in a module of
    its own, compiled only when a model uses it."""

    def block_contact_kernel(
        # model
        block_rest_position: wp.array(dtype=wp.vec3),
        block_rest_vertices: wp.array(dtype=wp.vec3),
        block_inv_mass: wp.array(dtype=float),
        block_face_area: wp.array(dtype=float),
        world_normal_stiffness: wp.array(dtype=float),
        world_shear_stiffness: wp.array(dtype=float),
        damping_ratio: float,
        friction: float,
        dt: float,
        block_world: wp.array(dtype=wp.int32),
        # candidates
        candidate_block: wp.array(dtype=wp.int32),
        candidate_owner: wp.array(dtype=wp.int32),
        active_slot: wp.array(dtype=wp.int32),
        active_count: wp.array(dtype=wp.int32),
        # state in
        block_displacement: wp.array(dtype=wp.vec3),
        block_orientation: wp.array(dtype=wp.quat),
        block_velocity: wp.array(dtype=wp.vec3),
        block_angular_velocity: wp.array(dtype=wp.vec3),
        history_in: wp.array(dtype=wp.vec3),
        # fragments (FragmentMotion of this step)
        block_fragment: wp.array(dtype=wp.int32),
        frag_mass: wp.array(dtype=float),
        frag_center: wp.array(dtype=wp.vec3),
        frag_velocity: wp.array(dtype=wp.vec3),
        frag_angular_velocity: wp.array(dtype=wp.vec3),
        frag_inv_inertia: wp.array(dtype=wp.mat33),
        frag_contact_energy: wp.array(dtype=vec2l),
        # outputs
        history_out: wp.array(dtype=wp.vec3),
        offset: wp.array(dtype=float),
        normal_spring: wp.array(dtype=wp.vec2),
        stats: wp.array(dtype=float),
        work: wp.array(dtype=wp.float64),
        sums: LoadSums,
    ):
        """Pass 2: common plane (or overlap volume) and contact law of each slot that passed
        :func:`contact_filter_kernel`."""
        t = wp.tid()
        if t >= active_count[0]:
            return
        s = active_slot[t]
        i = candidate_owner[s]
        j = candidate_block[s]
        world = block_world[i]
        normal_stiffness = world_normal_stiffness[world]
        shear_stiffness = world_shear_stiffness[world]
        x_i = block_rest_position[i] + block_displacement[i]
        x_j = block_rest_position[j] + block_displacement[j]
        q_i = block_orientation[i]
        q_j = block_orientation[j]
        a0, a1, a2, a3 = block_vertices(x_i, q_i, block_rest_vertices, i)
        b0, b1, b2, b3 = block_vertices(x_j, q_j, block_rest_vertices, j)
        if wp.static(law == COMMON_PLANE):
            cp = tet_tet_common_plane(a0, a1, a2, a3, b0, b1, b2, b3)
            base = offset[s]
            if base < 0.0:
                base = wp.max(cp.depth, 0.0)
            base = wp.min(base, wp.max(cp.depth, 0.0))
            offset[s] = base
            depth = cp.depth - base
            if depth <= 0.0 or cp.area <= 0.0:
                history_out[s] = wp.vec3(0.0)
                normal_spring[s] = wp.vec2(0.0)
                if work[s] != wp.float64(0.0):
                    add_block_energy(sums, world, j, wp.float64(0.0), work[s])
                    work[s] = wp.float64(0.0)
                return
            arm_i = cp.point - x_i
            arm_j = cp.point - x_j
            v_rel = (block_velocity[j] + wp.cross(block_angular_velocity[j], arm_j)) - (
                block_velocity[i] + wp.cross(block_angular_velocity[i], arm_i)
            )
            spring = normal_stiffness * cp.area * depth
            # the spring's work since it touched, kn A (d^2 - d_prev^2) / 2 per step (see wall_contact); the
            # fragments' sums are of the last step, this contact's step is added
            stored = normal_spring[s]
            stored_step = 0.5 * normal_stiffness * cp.area * (depth * depth - stored[1] * stored[1])
            energy = wp.max(stored[0] + stored_step, 0.0)
            f_i = block_fragment[i]
            f_j = block_fragment[j]
            c = float(0.0)
            v_damp = float(0.0)
            if f_i != f_j:
                # two fragments: dashpot on their rigid-body relative velocity at the contact point
                v_damp = wp.dot(
                    rigid_velocity(f_j, cp.point, frag_center, frag_velocity, frag_angular_velocity)
                    - rigid_velocity(f_i, cp.point, frag_center, frag_velocity, frag_angular_velocity),
                    cp.normal,
                )
                inv_m = inverse_point_mass(f_i, cp.point, cp.normal, frag_mass, frag_center, frag_inv_inertia) + inverse_point_mass(
                    f_j, cp.point, cp.normal, frag_mass, frag_center, frag_inv_inertia
                )
                # the pair's stored energy: the smaller of the two fragments' sums over their contacts
                energy = wp.max(energy, fragment_pair_energy(frag_contact_energy, f_i, f_j, sums.units[world]) + stored_step)
                c = energy_dashpot(damping_ratio, spring, v_damp, energy, inv_m, dt)
            else:
                # the two faces of a crack inside one fragment: the blocks are the bodies
                v_damp = wp.dot(v_rel, cp.normal)
                c = energy_dashpot(damping_ratio, spring, v_damp, energy, block_inv_mass[i] + block_inv_mass[j], dt)
            load = contact_law(
                cp.normal,
                depth,
                cp.area,
                v_rel,
                history_in[s],
                normal_stiffness,
                shear_stiffness,
                c,
                v_damp,
                friction,
                dt,
            )
            history_out[s] = load.tangential
            normal_spring[s] = wp.vec2(wp.max(stored[0] + stored_step, 0.0), depth)
            add_block_load(sums, world, j, load.force, wp.cross(arm_j, load.force))
            add_block_load(sums, world, i, -load.force, -wp.cross(arm_i, load.force))
            wp.atomic_add(stats, 2 * world, 1.0)
            wp.atomic_max(stats, 2 * world + 1, depth)
            if load.friction_work > 0.0:
                add_world_energy(sums, world, wp.float64(load.friction_work), wp.float64(0.0))
            work[s] = work[s] + wp.float64(load.spring_work)
            add_block_energy(sums, world, j, wp.float64(load.dashpot_work), wp.float64(0.0))
        else:
            # overlap volume V of the two tets (A = i, B = j: normal from i to j), its vector area |dV/dx|
            # and exact torque; the spring is the potential W = kn V d / 2 (see overlap_spring)
            ov = tet_tet_overlap(a0, a1, a2, a3, b0, b1, b2, b3)
            base = offset[s]
            if base < 0.0:
                base = wp.max(ov.volume, 0.0)
            base = wp.min(base, wp.max(ov.volume, 0.0))
            offset[s] = base
            volume = ov.volume - base
            stored = normal_spring[s]
            if volume <= 0.0 or ov.area <= 0.0:
                # opened: W went back into the motion, what is left is the tangential spring's work
                history_out[s] = wp.vec3(0.0)
                normal_spring[s] = wp.vec2(0.0)
                left = work[s] - wp.float64(stored[0])
                if left != wp.float64(0.0):
                    add_block_energy(sums, world, j, wp.float64(0.0), left)
                work[s] = wp.float64(0.0)
                return
            a_ref = wp.min(block_face_area[i], block_face_area[j])
            # W = kn V d / 2, d = smax(d_v, V / A_ref) (d_v: the vertex depth; not for a pair that started
            # overlapping, whose V counts from its first overlap: d_v = 0 and no vertex push)
            vertex_depth = ov.depth
            push_scale = normal_stiffness
            if base > 0.0:
                vertex_depth = 0.0
                push_scale = 0.0
            law_w = overlap_spring(volume, vertex_depth, a_ref)
            g = push_scale * law_w[1]
            # the spring: the overlap's wrench times dW/dV plus the vertices' pushes dW/dd_v; the contact
            # normal is the direction of their sum (the dashpot acts along it, the tangential spring across it)
            f_e, tau_i, tau_j = overlap_wrench(ov, normal_stiffness * law_w[0], x_i, x_j)
            push, push_tau_i, push_tau_j = depth_wrench(ov, g, x_i, x_j)
            elastic = f_e + push
            spring = wp.length(elastic)
            normal = ov.normal
            if spring > 0.0:
                normal = elastic / spring
            point = ov.centroid
            arm_i = point - x_i
            arm_j = point - x_j
            v_rel = (block_velocity[j] + wp.cross(block_angular_velocity[j], arm_j)) - (
                block_velocity[i] + wp.cross(block_angular_velocity[i], arm_i)
            )
            depth = spring / (normal_stiffness * ov.area)  # equivalent overlap (m): kn A depth = the spring's force
            potential = normal_stiffness * law_w[2]
            stored_step = potential - stored[0]
            energy = potential
            f_i = block_fragment[i]
            f_j = block_fragment[j]
            c = float(0.0)  # noqa: UP018 (Warp: a variable the branches change)
            v_damp = float(0.0)  # noqa: UP018
            if f_i != f_j:
                v_damp = wp.dot(
                    rigid_velocity(f_j, point, frag_center, frag_velocity, frag_angular_velocity)
                    - rigid_velocity(f_i, point, frag_center, frag_velocity, frag_angular_velocity),
                    normal,
                )
                inv_m = inverse_point_mass(f_i, point, normal, frag_mass, frag_center, frag_inv_inertia) + inverse_point_mass(
                    f_j, point, normal, frag_mass, frag_center, frag_inv_inertia
                )
                energy = wp.max(energy, fragment_pair_energy(frag_contact_energy, f_i, f_j, sums.units[world]) + stored_step)
                c = energy_dashpot(damping_ratio, spring, v_damp, energy, inv_m, dt)
            else:
                v_damp = wp.dot(v_rel, normal)
                c = energy_dashpot(damping_ratio, spring, v_damp, energy, block_inv_mass[i] + block_inv_mass[j], dt)
            load = contact_law(
                normal,
                depth,
                ov.area,
                v_rel,
                history_in[s],
                normal_stiffness,
                shear_stiffness,
                c,
                v_damp,
                friction,
                dt,
            )
            # the spring as the potential's exact wrench (force and couple), the rest (dashpot along the
            # normal, tangential spring) at the overlap's centroid
            rest = (load.normal_force - spring) * normal + load.tangential_force
            history_out[s] = load.tangential
            normal_spring[s] = wp.vec2(potential, depth)
            add_block_load(sums, world, j, elastic + rest, tau_j + push_tau_j + wp.cross(arm_j, rest))
            add_block_load(sums, world, i, -(elastic + rest), tau_i + push_tau_i - wp.cross(arm_i, rest))
            wp.atomic_add(stats, 2 * world, 1.0)
            wp.atomic_max(stats, 2 * world + 1, law_w[3])
            if load.friction_work > 0.0:
                add_world_energy(sums, world, wp.float64(load.friction_work), wp.float64(0.0))
            work[s] = work[s] + wp.float64(load.tangential_work) + (wp.float64(potential) - wp.float64(stored[0]))
            add_block_energy(sums, world, j, wp.float64(load.dashpot_work), wp.float64(0.0))

    if law == COMMON_PLANE:
        return wp.kernel(block_contact_kernel, name="block_contact_kernel")
    return wp.kernel(block_contact_kernel, name="block_contact_overlap_kernel", module="unique", enable_backward=False)


#: the pass-2 kernels by contact law (index: ``Model.contact_law``)
BLOCK_CONTACT_KERNELS = (make_block_contact_kernel(COMMON_PLANE), make_block_contact_kernel(OVERLAP_VOLUME))
block_contact_kernel = BLOCK_CONTACT_KERNELS[COMMON_PLANE]


@wp.kernel
def reset_stats_kernel(world_active: wp.array(dtype=wp.int32), stats: wp.array(dtype=float)):
    """Zero the contact statistics ``stats`` (2 M,) of each world that still steps (a stopped world
    keeps those of its last step)."""
    w = wp.tid()
    if world_active[w] != 0:
        stats[2 * w] = 0.0
        stats[2 * w + 1] = 0.0


def launch_reset_stats(model, contacts, state):
    """Zero ``contacts.stats`` of the worlds of ``state`` that still step."""
    launch(reset_stats_kernel, dim=model.world_count, inputs=[state.world_active], outputs=[contacts.stats], device=model.device)


@wp.kernel
def remap_history_kernel(
    old_block: wp.array(dtype=wp.int32),
    old_start: wp.array(dtype=wp.int32),
    old_history: wp.array(dtype=wp.vec3),
    old_offset: wp.array(dtype=float),
    old_work: wp.array(dtype=wp.float64),
    old_spring: wp.array(dtype=wp.vec2),
    new_block: wp.array(dtype=wp.int32),
    new_owner: wp.array(dtype=wp.int32),
    new_start: wp.array(dtype=wp.int32),
    block_count: int,
    new_history: wp.array(dtype=wp.vec3),
    new_offset: wp.array(dtype=float),
    new_work: wp.array(dtype=wp.float64),
    new_spring: wp.array(dtype=wp.vec2),
):
    """Carry each pair's tangential history and overlap offset from the old candidate list to the new
    one (match by key ``(i, j)`` within block ``i``'s old range); a pair that was not listed before gets
    offset -1 (set on first contact). Slots past the new total get zero history and offset -1. The
    spring work and the normal spring's (energy, last overlap) go with the history (a pair leaves the
    list only after it opened, which emptied them)."""
    s = wp.tid()
    h = wp.vec3(0.0)
    o = float(-1.0)
    e = wp.float64(0.0)
    u = wp.vec2(0.0)
    if s < new_start[block_count]:
        i = new_owner[s]
        j = new_block[s]
        for m in range(old_start[i], old_start[i + 1]):
            if old_block[m] == j:
                h = old_history[m]
                o = old_offset[m]
                e = old_work[m]
                u = old_spring[m]
    new_history[s] = h
    new_offset[s] = o
    new_work[s] = e
    new_spring[s] = u


def launch_block_contact(model, contacts, state_in, state_out, dt, fragments, sums):
    """Contact loads of every candidate pair of ``contacts`` (a :class:`granwarp.Contacts`) into the
    block sums of ``sums`` (a :class:`granwarp.kernels.loads.LoadSums`): the filter pass over the capacity (slots past
    ``candidate_start[N]`` exit at once), then the common-plane pass over the slots that may touch
    (``contacts.active_slot`` / ``active_count`` are its preallocated scratch). The slots' tangential
    ``history``, ``offset``, ``work`` and ``normal_spring`` are updated in place, ``stats`` takes the
    step's active count and deepest overlap; ``sums`` takes the step's friction, dashpot and
    contact-loss energy. ``fragments``: the :class:`granwarp.kernels.fragment_motion.FragmentMotion`
    of ``state_in``. No host value that changes between builds is baked in, so the launches are
    capturable until the capacity grows."""
    broad = contacts.broad
    n = broad.capacity if model.block_count else 0
    if n == 0:
        return
    history, offset, work, normal_spring = contacts.history, contacts.offset, contacts.work, contacts.normal_spring
    active_slot, active_count = contacts.active_slot, contacts.active_count
    run(active_count.zero_)
    launch(
        contact_filter_kernel,
        dim=n,
        inputs=[
            model.block_rest_position,
            model.block_rest_vertices,
            model.block_radius,
            broad.candidate_block,
            broad.candidate_owner,
            broad.candidate_start,
            model.block_count,
            model.contact_law,
            model.block_world,
            state_in.world_active,
            state_in.block_displacement,
            state_in.block_orientation,
            fragments.block_fragment,
        ],
        outputs=[history, offset, normal_spring, fragments.contact_energy, active_slot, active_count, work, sums],
        device=model.device,
    )
    launch(
        BLOCK_CONTACT_KERNELS[model.contact_law],
        dim=n,
        inputs=[
            model.block_rest_position,
            model.block_rest_vertices,
            model.block_inv_mass,
            model.block_face_area,
            model.world_contact_normal_stiffness,
            model.world_contact_shear_stiffness,
            model.contact_damping_ratio,
            model.contact_friction,
            float(dt),
            model.block_world,
            broad.candidate_block,
            broad.candidate_owner,
            active_slot,
            active_count,
            state_in.block_displacement,
            state_in.block_orientation,
            state_in.block_velocity,
            state_in.block_angular_velocity,
            history,
            fragments.block_fragment,
            fragments.mass,
            fragments.center,
            fragments.velocity,
            fragments.angular_velocity,
            fragments.inv_inertia,
            fragments.contact_energy,
        ],
        outputs=[
            history,
            offset,
            normal_spring,
            contacts.stats,
            work,
            sums,
        ],
        device=model.device,
    )


def launch_remap_history(model, old_block, old_start, old_slots, contacts):
    """Fill the slots of ``contacts`` (a :class:`granwarp.Contacts` just rebuilt: its ``history``,
    ``offset``, ``work`` and ``normal_spring``) from the previous candidate list: ``old_block`` and
    ``old_start`` (N + 1,) of the old layout and ``old_slots`` its (history, offset, work,
    normal_spring) arrays."""
    broad = contacts.broad
    n = broad.capacity if model.block_count else 0
    if n == 0:
        return
    wp.launch(
        remap_history_kernel,
        dim=n,
        inputs=[old_block, old_start, *old_slots, broad.candidate_block, broad.candidate_owner, broad.candidate_start, model.block_count],
        outputs=[contacts.history, contacts.offset, contacts.work, contacts.normal_spring],
        device=model.device,
    )
