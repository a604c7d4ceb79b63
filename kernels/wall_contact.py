"""Wall stage: contact of every block with infinite planes (floor, container walls, the plate).

A wall is a point ``wall_position`` (moving with ``wall_velocity``), a unit normal pointing into
the domain and a penalty stiffness ``wall_stiffness`` (Pa/m; a wall softer than the grains models
a floor of another material, the shear stiffness keeps the material's ks/kn ratio). The plane is the common plane of the tet-wall pair: depth, area (cross-section of the tet
at mid-depth) and point come from :func:`granwarp.kernels.narrow_phase.tet_halfspace_contact`, the
force from :func:`granwarp.kernels.contact_force.contact_law`. The tangential history is kept per
(block, wall) pair and zeroed as soon as the pair separates. The dashpot acts on the normal velocity
of the block's fragment's rigid-body motion at the contact point relative to the wall, normalised by
the fragment's effective mass there and the elastic energy of all its contacts with that wall
(:class:`granwarp.kernels.fragment_motion.FragmentMotion` gives them; each pair keeps its normal
spring's energy and last overlap in ``wall_normal_spring``).

Under the overlap-volume law (``Model.contact_law`` = :data:`OVERLAP_VOLUME`, its own kernel) the
normal spring is the potential ``W = k V d / 2``, ``d = smax(d_v, V / A_ref)``, of the volume ``V``
of the tet behind the wall and the depth ``d_v`` of its vertices there
(:func:`granwarp.kernels.overlap.tet_halfspace_overlap`; ``k`` the wall's stiffness, ``A_ref`` the
block's mean face area; see :mod:`granwarp.kernels.contact_force`), applied as its exact force and
torque; the dashpot and the tangential spring act at the overlap's centroid, and a measuring point
counts the contact by the section's centroid. ``wall_normal_spring`` holds ``(W, F_s / (k A))``
and ``wall_contact_work`` ``W`` plus the
tangential spring's work: an opened pair loses only the latter.

Pair slots: a block keeps the history of at most ``K = Model.wall_slot_count`` (three) wall pairs at
once, in its slots ``i K + s`` of ``wall_tangential``, ``wall_normal_spring`` and
``wall_contact_work``; ``block_wall_slots`` names the wall of each slot (8 bits a slot). A pair
takes a free slot when it closes and gives it back, cleared, when it opens; the pairs whose wall has
left the block's bounding sphere open first, so that their slots are free for the step's new pairs.
A contact that finds no free slot (a block touching four walls at once; never in a box's corner)
acts for its step without a tangential spring, loses its spring's work at once and is counted in
``wall_slot_overflow``. When the step runs in place (``state_in`` is ``state_out``, as
:class:`granwarp.Simulation` steps) a block with no pair in use and every wall beyond its bounding
radius reads and writes nothing of its slots; with two states every slot is written (the out
state's slots may be stale).

Per wall the kernel also sums the force the blocks exert on the wall (``wall_force``) and, for
measuring points on a wall, the wall-normal force of the contacts whose point lies within the
measuring circle. Every load and energy goes into the step's fixed-point sums
(:mod:`granwarp.kernels.loads`: the same bits whatever the order of the threads).

Energy (J, see :mod:`granwarp.kernels.contact_force`): the dashpot work of the step goes to
the block's own bin of ``block_energy_dashpot``; the spring
work accumulates per block-wall pair in its slot of ``wall_contact_work`` (the energy that contact holds) and,
when the pair opens, what is left there (the contact law is not conservative) moves to the block's
bin of ``block_energy_contact_loss``. The law works on the velocity relative to the wall, so the
spring of a moving wall (the plate) holds what the wall's work (``wall_work``, booked by
:func:`launch_advance_walls`) put into it.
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
from .launching import launch
from .loads import LoadSums, add_block_energy, add_block_load, add_measure_force, add_wall_force, add_world_energy
from .narrow_phase import tet_halfspace_contact
from .overlap import depth_wrench, overlap_wrench, tet_halfspace_overlap

wp.set_module_options({"enable_backward": False})


@wp.func
def block_vertex_at(x: wp.vec3, q: wp.quat, rest_vertex: wp.vec3):
    """World position of a block vertex: body-frame vertex rotated by ``q``, placed at centroid ``x``."""
    return x + wp.quat_rotate(q, rest_vertex)


@wp.func
def block_vertices(x: wp.vec3, q: wp.quat, block_rest_vertices: wp.array(dtype=wp.vec3), i: int):
    """The four world vertices of block ``i`` at centroid ``x`` and orientation ``q``."""
    return (
        block_vertex_at(x, q, block_rest_vertices[4 * i + 0]),
        block_vertex_at(x, q, block_rest_vertices[4 * i + 1]),
        block_vertex_at(x, q, block_rest_vertices[4 * i + 2]),
        block_vertex_at(x, q, block_rest_vertices[4 * i + 3]),
    )


@wp.func
def open_pair(
    had: int,
    in_place: int,
    slot: int,
    wall_contact_work_in: wp.array(dtype=wp.float64),
    wall_tangential_out: wp.array(dtype=wp.vec3),
    wall_normal_spring_out: wp.array(dtype=wp.vec2),
    wall_contact_work_out: wp.array(dtype=wp.float64),
):
    """A block-wall pair that is open this step: clear its slots (nothing to do when they are zero
    already, ``had == 0``, and the step runs in place) and return the work its springs still held
    (J), which the contact law loses."""
    left = wp.float64(0.0)
    if had != 0:
        left = wall_contact_work_in[slot]
    if had != 0 or in_place == 0:
        wall_tangential_out[slot] = wp.vec3(0.0)
        wall_normal_spring_out[slot] = wp.vec2(0.0)
        wall_contact_work_out[slot] = wp.float64(0.0)
    return left


@wp.func
def open_volume_pair(
    had: int,
    in_place: int,
    slot: int,
    wall_contact_work_in: wp.array(dtype=wp.float64),
    wall_normal_spring_in: wp.array(dtype=wp.vec2),
    wall_tangential_out: wp.array(dtype=wp.vec3),
    wall_normal_spring_out: wp.array(dtype=wp.vec2),
    wall_contact_work_out: wp.array(dtype=wp.float64),
):
    """:func:`open_pair` under the overlap-volume law: the pair's work holds the potential ``W`` of
    its last step too, which went back into the motion; the tangential spring's work is what is
    lost (J)."""
    left = wp.float64(0.0)
    if had != 0:
        left = wall_contact_work_in[slot] - wp.float64(wall_normal_spring_in[slot][0])
    if had != 0 or in_place == 0:
        wall_tangential_out[slot] = wp.vec3(0.0)
        wall_normal_spring_out[slot] = wp.vec2(0.0)
        wall_contact_work_out[slot] = wp.float64(0.0)
    return left


#: block-wall pair slots per block at most (``Model.wall_slot_count`` is the smaller of this and the
#: walls of a world): a block in a box's corner touches three walls at once; a fourth simultaneous
#: contact finds no slot and is counted in ``State.wall_slot_overflow``
WALL_SLOTS = 3
#: bits per slot in ``State.block_wall_slots`` (the wall's index + 1, 0 for a free slot)
SLOT_BITS = 8
#: walls of one world at most (the largest wall index + 1 that a slot field holds)
MAX_WORLD_WALLS = (1 << SLOT_BITS) - 1


@wp.func
def slot_wall(slots: int, s: int) -> int:
    """The wall (index in its world) that pair slot ``s`` of a block's ``slots`` holds, -1 if free."""
    return ((slots >> (SLOT_BITS * s)) & MAX_WORLD_WALLS) - 1


@wp.func
def with_slot_wall(slots: int, s: int, k: int) -> int:
    """``slots`` with slot ``s`` given to wall ``k`` (``k = -1``: freed)."""
    shift = SLOT_BITS * s
    return (slots & ~(MAX_WORLD_WALLS << shift)) | ((k + 1) << shift)


@wp.func
def find_slot(slots: int, k: int, slot_count: int) -> int:
    """The slot of a block's ``slots`` that holds wall ``k`` (``k = -1``: the first free one), or -1."""
    found = int(-1)
    for s in range(slot_count):
        if found < 0 and slot_wall(slots, s) == k:
            found = s
    return found


@wp.func
def pair_history(
    had: int,
    slots: int,
    s: int,
    k: int,
    i: int,
    slot_count: int,
    world: int,
    wall_tangential_in: wp.array(dtype=wp.vec3),
    wall_normal_spring_in: wp.array(dtype=wp.vec2),
    wall_contact_work_in: wp.array(dtype=wp.float64),
    wall_slot_overflow: wp.array(dtype=wp.int32),
):
    """The history of block ``i``'s pair with wall ``k`` in contact this step: its slot ``s``'s
    tangential spring, normal spring and work when it ``had`` one, else none, and the first free
    slot taken for it (-1 when none is free: counted in ``wall_slot_overflow`` of ``world``).
    Returns ``(tangential, stored, work, slots, s)``."""
    tangential = wp.vec3(0.0)
    stored = wp.vec2(0.0)
    work = wp.float64(0.0)
    if had != 0:
        slot = i * slot_count + s
        tangential = wall_tangential_in[slot]
        stored = wall_normal_spring_in[slot]
        work = wall_contact_work_in[slot]
    else:
        s = find_slot(slots, -1, slot_count)
        if s >= 0:
            slots = with_slot_wall(slots, s, k)
        else:
            wp.atomic_add(wall_slot_overflow, world, 1)
    return tangential, stored, work, slots, s


def make_wall_contact_kernel(law: int):
    """The wall stage's kernel of the contact law ``law`` (:data:`COMMON_PLANE` or
    :data:`OVERLAP_VOLUME`, ``Model.contact_law``), a compile-time constant: the common plane's is
    the kernel it always was; the overlap-volume one is in a module of its own, compiled only when a
    model uses it."""

    def wall_contact_kernel(
        # model
        block_rest_position: wp.array(dtype=wp.vec3),
        block_rest_vertices: wp.array(dtype=wp.vec3),
        block_radius: wp.array(dtype=float),
        block_inv_mass: wp.array(dtype=float),
        block_face_area: wp.array(dtype=float),
        wall_normal: wp.array(dtype=wp.vec3),
        wall_friction: wp.array(dtype=float),
        wall_stiffness: wp.array(dtype=float),
        wall_count: int,
        slot_count: int,
        block_world: wp.array(dtype=wp.int32),
        shear_ratio: float,
        damping_ratio: float,
        measure_wall: wp.array(dtype=wp.int32),
        measure_center: wp.array(dtype=wp.vec3),
        measure_radius: wp.array(dtype=float),
        measure_count: int,
        dt: float,
        in_place: int,
        # state in
        world_active: wp.array(dtype=wp.int32),
        block_displacement: wp.array(dtype=wp.vec3),
        block_orientation: wp.array(dtype=wp.quat),
        block_velocity: wp.array(dtype=wp.vec3),
        block_angular_velocity: wp.array(dtype=wp.vec3),
        wall_position: wp.array(dtype=wp.vec3d),
        wall_velocity: wp.array(dtype=wp.vec3),
        wall_slots_in: wp.array(dtype=wp.int32),
        wall_tangential_in: wp.array(dtype=wp.vec3),
        wall_contact_work_in: wp.array(dtype=wp.float64),
        wall_normal_spring_in: wp.array(dtype=wp.vec2),
        # fragments (FragmentMotion of this step)
        block_fragment: wp.array(dtype=wp.int32),
        frag_mass: wp.array(dtype=float),
        frag_center: wp.array(dtype=wp.vec3),
        frag_velocity: wp.array(dtype=wp.vec3),
        frag_angular_velocity: wp.array(dtype=wp.vec3),
        frag_inv_inertia: wp.array(dtype=wp.mat33),
        frag_wall_energy: wp.array(dtype=float),
        # outputs
        wall_slots_out: wp.array(dtype=wp.int32),
        wall_tangential_out: wp.array(dtype=wp.vec3),
        wall_contact_work_out: wp.array(dtype=wp.float64),
        wall_normal_spring_out: wp.array(dtype=wp.vec2),
        wall_slot_overflow: wp.array(dtype=wp.int32),
        sums: LoadSums,
    ):
        i = wp.tid()
        world = block_world[i]
        if world_active[world] == 0:  # a stopped world stays as it is
            if in_place == 0:
                wall_slots_out[i] = wall_slots_in[i]
                for s in range(slot_count):
                    slot = i * slot_count + s
                    wall_tangential_out[slot] = wall_tangential_in[slot]
                    wall_contact_work_out[slot] = wall_contact_work_in[slot]
                    wall_normal_spring_out[slot] = wall_normal_spring_in[slot]
            return
        x = block_rest_position[i] + block_displacement[i]
        radius = block_radius[i]
        slots_in = wall_slots_in[i]
        slots = slots_in
        dashpot = float(0.0)
        left = wp.float64(0.0)
        # the pairs whose wall is now beyond the block's bounding sphere open (their slots free up
        # before any new pair of this step takes one)
        for s in range(slot_count):
            k = slot_wall(slots, s)
            if k >= 0:
                kw = world * wall_count + k
                if wp.dot(x - wp.vec3(wall_position[kw]), wall_normal[kw]) > radius:
                    if wp.static(law == COMMON_PLANE):
                        left += open_pair(1, in_place, i * slot_count + s, wall_contact_work_in, wall_tangential_out, wall_normal_spring_out, wall_contact_work_out)
                    else:
                        left += open_volume_pair(
                            1, in_place, i * slot_count + s, wall_contact_work_in, wall_normal_spring_in, wall_tangential_out, wall_normal_spring_out, wall_contact_work_out
                        )
                    slots = with_slot_wall(slots, s, -1)
        for k in range(wall_count):
            kw = world * wall_count + k  # the world's wall k
            n = wall_normal[kw]
            p = wp.vec3(wall_position[kw])
            if wp.dot(x - p, n) > radius:
                continue
            s = find_slot(slots, k, slot_count)
            had = int(0)
            if s >= 0:
                had = 1
            slot = i * slot_count + s
            if wp.static(law == COMMON_PLANE):
                q = block_orientation[i]
                v0, v1, v2, v3 = block_vertices(x, q, block_rest_vertices, i)
                cp = tet_halfspace_contact(v0, v1, v2, v3, p, n)
                if cp.depth <= 0.0 or cp.area <= 0.0:
                    if had != 0:
                        left += open_pair(1, in_place, slot, wall_contact_work_in, wall_tangential_out, wall_normal_spring_out, wall_contact_work_out)
                        slots = with_slot_wall(slots, s, -1)
                    continue
                tangential, stored, work, slots, s = pair_history(
                    had, slots, s, k, i, slot_count, world, wall_tangential_in, wall_normal_spring_in, wall_contact_work_in, wall_slot_overflow
                )
                slot = i * slot_count + s
                v = block_velocity[i]
                w = block_angular_velocity[i]
                f = block_fragment[i]
                arm = cp.point - x
                v_rel = v + wp.cross(w, arm) - wall_velocity[kw]
                # dashpot on the fragment's rigid-body approach velocity, sized on its effective mass
                v_damp = wp.dot(rigid_velocity(f, cp.point, frag_center, frag_velocity, frag_angular_velocity) - wall_velocity[kw], n)
                inv_m = inverse_point_mass(f, cp.point, n, frag_mass, frag_center, frag_inv_inertia)
                spring = wall_stiffness[kw] * cp.area * cp.depth
                # the spring's work since it touched (kn A d dd summed as kn A (d^2 - d_prev^2) / 2: exact for a
                # constant area, no drift in a persistent contact); the fragment's sum is of the last step,
                # this contact's step is added (a contact's first step then counts its kn A d^2 / 2)
                stored_step = 0.5 * wall_stiffness[kw] * cp.area * (cp.depth * cp.depth - stored[1] * stored[1])
                energy = wp.max(frag_wall_energy[f * wall_count + k] + stored_step, 0.0)
                c = energy_dashpot(damping_ratio, spring, v_damp, energy, inv_m, dt)
                load = contact_law(
                    n,
                    cp.depth,
                    cp.area,
                    v_rel,
                    tangential,
                    wall_stiffness[kw],
                    shear_ratio * wall_stiffness[kw],
                    c,
                    v_damp,
                    wall_friction[kw],
                    dt,
                )
                if s >= 0:
                    wall_tangential_out[slot] = load.tangential
                    wall_normal_spring_out[slot] = wp.vec2(wp.max(stored[0] + stored_step, 0.0), cp.depth)
                    wall_contact_work_out[slot] = work + wp.float64(load.spring_work)
                else:
                    # no slot to keep the spring in: the pair opens again at once, losing its work
                    left += wp.float64(load.spring_work)
                add_block_load(sums, world, i, load.force, wp.cross(arm, load.force))
                add_wall_force(sums, world, kw, -load.force)
                if load.friction_work > 0.0:
                    add_world_energy(sums, world, wp.float64(load.friction_work), wp.float64(0.0))
                dashpot += load.dashpot_work
                for m in range(measure_count):
                    if measure_wall[m] == kw:
                        offset = cp.point - measure_center[m]
                        offset = offset - wp.dot(offset, n) * n
                        if wp.length(offset) <= measure_radius[m]:
                            add_measure_force(sums, world, m, wp.dot(load.force, n))
            else:
                q = block_orientation[i]
                v0, v1, v2, v3 = block_vertices(x, q, block_rest_vertices, i)
                # the overlap of the tet with the solid behind the wall: W = kn V d / 2, d = smax(d_v, V / A_ref),
                # d_v the depth of the vertices behind the wall, A_ref the block's mean face area
                ov = tet_halfspace_overlap(v0, v1, v2, v3, p, n)
                if ov.volume <= 0.0 or ov.area <= 0.0:
                    if had != 0:
                        left += open_volume_pair(
                            1, in_place, slot, wall_contact_work_in, wall_normal_spring_in, wall_tangential_out, wall_normal_spring_out, wall_contact_work_out
                        )
                        slots = with_slot_wall(slots, s, -1)
                    continue
                tangential, stored, work, slots, s = pair_history(
                    had, slots, s, k, i, slot_count, world, wall_tangential_in, wall_normal_spring_in, wall_contact_work_in, wall_slot_overflow
                )
                slot = i * slot_count + s
                law_w = overlap_spring(ov.volume, ov.depth, block_face_area[i])
                # the vertices' pushes on the tet (N) and their torque about its centroid
                push, _push_tau_wall, push_tau = depth_wrench(ov, wall_stiffness[kw] * law_w[1], x, x)
                point = ov.centroid
                v = block_velocity[i]
                w = block_angular_velocity[i]
                f = block_fragment[i]
                arm = point - x
                v_rel = v + wp.cross(w, arm) - wall_velocity[kw]
                v_damp = wp.dot(rigid_velocity(f, point, frag_center, frag_velocity, frag_angular_velocity) - wall_velocity[kw], n)
                inv_m = inverse_point_mass(f, point, n, frag_mass, frag_center, frag_inv_inertia)
                spring = wall_stiffness[kw] * law_w[0] * ov.area + wp.dot(push, n)  # both along the wall's normal
                depth = spring / (wall_stiffness[kw] * ov.area)  # equivalent overlap (m): kn A depth = the spring's normal force
                potential = wall_stiffness[kw] * law_w[2]
                stored_step = potential - stored[0]
                energy = wp.max(frag_wall_energy[f * wall_count + k] + stored_step, 0.0)
                c = energy_dashpot(damping_ratio, spring, v_damp, energy, inv_m, dt)
                load = contact_law(
                    n,
                    depth,
                    ov.area,
                    v_rel,
                    tangential,
                    wall_stiffness[kw],
                    shear_ratio * wall_stiffness[kw],
                    c,
                    v_damp,
                    wall_friction[kw],
                    dt,
                )
                # the spring as the potential's exact wrench, the rest (dashpot, tangential spring) at the centroid
                f_e, _tau_wall, tau = overlap_wrench(ov, wall_stiffness[kw] * law_w[0], x, x)
                rest = (load.normal_force - spring) * n + load.tangential_force
                force = f_e + push + rest
                tau = tau + push_tau
                if s >= 0:
                    wall_tangential_out[slot] = load.tangential
                    wall_normal_spring_out[slot] = wp.vec2(potential, depth)
                    wall_contact_work_out[slot] = work + wp.float64(load.tangential_work) + (wp.float64(potential) - wp.float64(stored[0]))
                else:
                    # no slot: the potential goes back into the motion with the opening, the tangential work is lost
                    left += wp.float64(load.tangential_work)
                add_block_load(sums, world, i, force, tau + wp.cross(arm, rest))
                add_wall_force(sums, world, kw, -force)
                if load.friction_work > 0.0:
                    add_world_energy(sums, world, wp.float64(load.friction_work), wp.float64(0.0))
                dashpot += load.dashpot_work
                for m in range(measure_count):
                    if measure_wall[m] == kw:
                        offset = ov.point - measure_center[m]
                        offset = offset - wp.dot(offset, n) * n
                        if wp.length(offset) <= measure_radius[m]:
                            add_measure_force(sums, world, m, wp.dot(force, n))
        if in_place == 0:
            # every slot of the out state is written: the free ones are cleared (they may be stale)
            for s in range(slot_count):
                if slot_wall(slots, s) < 0:
                    wall_tangential_out[i * slot_count + s] = wp.vec3(0.0)
                    wall_normal_spring_out[i * slot_count + s] = wp.vec2(0.0)
                    wall_contact_work_out[i * slot_count + s] = wp.float64(0.0)
        if slots != slots_in or in_place == 0:
            wall_slots_out[i] = slots
        if dashpot != 0.0 or left != wp.float64(0.0):
            add_block_energy(sums, world, i, wp.float64(dashpot), left)

    if law == COMMON_PLANE:
        return wp.kernel(wall_contact_kernel, name="wall_contact_kernel")
    return wp.kernel(wall_contact_kernel, name="wall_contact_overlap_kernel", module="unique", enable_backward=False)


#: the wall stage's kernels by contact law (index: ``Model.contact_law``)
WALL_CONTACT_KERNELS = (make_wall_contact_kernel(COMMON_PLANE), make_wall_contact_kernel(OVERLAP_VOLUME))
wall_contact_kernel = WALL_CONTACT_KERNELS[COMMON_PLANE]


def launch_wall_contact(model, state_in, state_out, control, dt, fragments, sums):
    """Block-wall contact loads, wall and measuring-point forces and the contacts' friction, dashpot
    and contact-loss energy into ``sums`` (a :class:`granwarp.kernels.loads.LoadSums`); new
    tangential history into ``state_out``; ``fragments``: the
    :class:`granwarp.kernels.fragment_motion.FragmentMotion` of ``state_in``."""
    if model.block_count == 0 or model.wall_count == 0:
        return
    launch(
        WALL_CONTACT_KERNELS[model.contact_law],
        dim=model.block_count,
        inputs=[
            model.block_rest_position,
            model.block_rest_vertices,
            model.block_radius,
            model.block_inv_mass,
            model.block_face_area,
            model.wall_normal,
            model.wall_friction,
            model.wall_stiffness,
            model.world_wall_count,
            model.wall_slot_count,
            model.block_world,
            model.contact_shear_stiffness / model.contact_normal_stiffness,
            model.contact_damping_ratio,
            model.measure_wall,
            model.measure_center,
            model.measure_radius,
            model.measure_count,
            float(dt),
            int(state_in is state_out),
            state_in.world_active,
            state_in.block_displacement,
            state_in.block_orientation,
            state_in.block_velocity,
            state_in.block_angular_velocity,
            state_in.wall_position,
            control.wall_velocity,
            state_in.block_wall_slots,
            state_in.wall_tangential,
            state_in.wall_contact_work,
            state_in.wall_normal_spring,
            fragments.block_fragment,
            fragments.mass,
            fragments.center,
            fragments.velocity,
            fragments.angular_velocity,
            fragments.inv_inertia,
            fragments.wall_energy,
        ],
        outputs=[
            state_out.block_wall_slots,
            state_out.wall_tangential,
            state_out.wall_contact_work,
            state_out.wall_normal_spring,
            state_out.wall_slot_overflow,
            sums,
        ],
        device=model.device,
    )


@wp.kernel
def advance_walls_kernel(
    wall_world: wp.array(dtype=wp.int32),
    world_active: wp.array(dtype=wp.int32),
    wall_position_in: wp.array(dtype=wp.vec3d),
    wall_velocity: wp.array(dtype=wp.vec3),
    wall_force: wp.array(dtype=wp.vec3),
    dt: float,
    wall_position_out: wp.array(dtype=wp.vec3d),
    wall_work: wp.array(dtype=wp.float64),
):
    k = wp.tid()
    if world_active[wall_world[k]] == 0:  # a stopped world's walls stay
        wall_position_out[k] = wall_position_in[k]
        return
    v = wall_velocity[k]
    wall_position_out[k] = wall_position_in[k] + wp.vec3d(v) * wp.float64(dt)
    # work of the wall on the blocks: their force on it is wall_force, the wall moves v dt
    wall_work[k] = wall_work[k] - wp.float64(wp.dot(wall_force[k], v) * dt)


def launch_advance_walls(model, state_in, state_out, control, dt):
    """Move every wall by its prescribed velocity (displacement control) and book its work on the
    blocks in this step (``state_out.wall_work``, J)."""
    if model.wall_count == 0:
        return
    launch(
        advance_walls_kernel,
        dim=model.wall_count,
        inputs=[model.wall_world, state_in.world_active, state_in.wall_position, control.wall_velocity, state_in.wall_force, float(dt)],
        outputs=[state_out.wall_position, state_out.wall_work],
        device=model.device,
    )
