"""Integration stage: symplectic Euler for translation, angular-momentum update for rotation.

Translation: ``v += (F + m_phys g) / m dt``, ``u += v dt`` (``m`` is the inertial mass, which mass
scaling may raise above the physical ``m_phys`` that gravity acts on).

Rotation (world frame, full inertia tensor): the state keeps each block's angular momentum ``L``
(world frame), ``L += tau dt`` exactly; the orientation is advanced by the exact exponential of
``w* = I_w(q)^-1 L`` over ``dt``, renormalized, and the angular velocity is ``w = I_w(q_new)^-1 L``.
Keeping ``L`` rather than recomputing it from ``w`` avoids the float32 round trip ``I (I^-1 L)``,
which is biased the same way every step and would make a spinning grain gain momentum. With pairwise loads in moment equilibrium (beams, contacts) the total linear and
angular momentum of a free assembly is conserved to round-off.

Optional Cundall local damping: each force and torque component is reduced by
``alpha |F_k| sign(v_k - v_ref,k)``, where ``v_ref`` is the plate rig's homogeneous compression
field (zero without a rig). Its work on the mid-step velocities ``(v + v') / 2`` and ``(w + w') / 2``
is exactly the kinetic energy it changes in the symplectic-Euler translation (``m (v'^2 - v^2) / 2
= F . (v + v') dt / 2``), and is booked in two float64 parts (J) per block: the dissipation
``block_energy_damping += -(F_d . ((v + v') / 2 - v_ref) + T_d . (w + w') / 2) dt`` (>= 0 but for a
step in which a velocity crosses its reference) and the work the damping force does along the
reference field, ``block_work_damping_reference += F_d . v_ref dt`` (any sign: the damping acts on
the motion relative to the field, so the force that holds a block to the field moves with it; zero
without a rig). One bin per block: the thread owns it, so the booking costs a float64 load and store
and no atomic (a single global float64 atomic would serialize every block of a GPU step on one
address).
"""

import warp as wp

from .launching import launch

wp.set_module_options({"enable_backward": False})


@wp.func
def damp_local(f: wp.vec3, v: wp.vec3, alpha: float):
    """Cundall's local non-viscous damping of a generalized force."""
    return wp.vec3(
        f[0] - alpha * wp.abs(f[0]) * wp.sign(v[0]),
        f[1] - alpha * wp.abs(f[1]) * wp.sign(v[1]),
        f[2] - alpha * wp.abs(f[2]) * wp.sign(v[2]),
    )


@wp.func
def rig_reference_velocity(
    x: wp.vec3,
    plate: int,
    base: int,
    wall_position: wp.array(dtype=wp.vec3d),
    wall_normal: wp.array(dtype=wp.vec3),
    wall_velocity: wp.array(dtype=wp.vec3),
):
    """Velocity (m/s) of the homogeneous compression field of a plate rig at ``x``: zero on the base,
    the plate's velocity on the plate, linear in between; zero without a plate and a base."""
    if plate < 0 or base < 0:
        return wp.vec3(0.0, 0.0, 0.0)
    n = wall_normal[base]
    p_base = wp.vec3(wall_position[base])
    gap = wp.dot(wp.vec3(wall_position[plate]) - p_base, n)
    if gap <= 0.0:
        return wp.vec3(0.0, 0.0, 0.0)
    s = wp.clamp(wp.dot(x - p_base, n) / gap, 0.0, 1.0)
    return wall_velocity[plate] * s


@wp.func
def world_inverse_inertia_times(q: wp.quat, inv_inertia_body: wp.mat33, x: wp.vec3):
    """Return ``R I_body^-1 R^T x``."""
    return wp.quat_rotate(q, inv_inertia_body * wp.quat_rotate_inv(q, x))


@wp.kernel
def integrate_blocks_kernel(
    # model
    block_mass: wp.array(dtype=float),
    block_inv_mass: wp.array(dtype=float),
    block_inv_inertia: wp.array(dtype=wp.mat33),
    block_rest_position: wp.array(dtype=wp.vec3),
    wall_normal: wp.array(dtype=wp.vec3),
    block_world: wp.array(dtype=wp.int32),
    world_plate_wall: wp.array(dtype=wp.int32),
    world_base_wall: wp.array(dtype=wp.int32),
    # control
    gravity: wp.array(dtype=wp.vec3),
    wall_velocity: wp.array(dtype=wp.vec3),
    local_damping: float,
    dt: float,
    # state in
    world_active: wp.array(dtype=wp.int32),
    wall_position: wp.array(dtype=wp.vec3d),
    block_displacement_in: wp.array(dtype=wp.vec3),
    block_orientation_in: wp.array(dtype=wp.quat),
    block_velocity_in: wp.array(dtype=wp.vec3),
    block_angular_momentum_in: wp.array(dtype=wp.vec3),
    block_force: wp.array(dtype=wp.vec3),
    block_torque: wp.array(dtype=wp.vec3),
    # state out
    block_displacement_out: wp.array(dtype=wp.vec3),
    block_orientation_out: wp.array(dtype=wp.quat),
    block_velocity_out: wp.array(dtype=wp.vec3),
    block_angular_velocity_out: wp.array(dtype=wp.vec3),
    block_angular_momentum_out: wp.array(dtype=wp.vec3),
    block_energy_damping: wp.array(dtype=wp.float64),
    block_work_damping_reference: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    world = block_world[i]
    if world_active[world] == 0:  # a stopped world stays as it is
        block_velocity_out[i] = block_velocity_in[i]
        block_displacement_out[i] = block_displacement_in[i]
        block_orientation_out[i] = block_orientation_in[i]
        block_angular_momentum_out[i] = block_angular_momentum_in[i]
        block_angular_velocity_out[i] = world_inverse_inertia_times(block_orientation_in[i], block_inv_inertia[i], block_angular_momentum_in[i])
        return
    plate = world_plate_wall[world]
    base = world_base_wall[world]
    v = block_velocity_in[i]
    w = world_inverse_inertia_times(block_orientation_in[i], block_inv_inertia[i], block_angular_momentum_in[i])
    q = block_orientation_in[i]
    f_raw = block_force[i] + block_mass[i] * gravity[0]
    t_raw = block_torque[i]
    f = f_raw
    t = t_raw
    v_ref = wp.vec3(0.0, 0.0, 0.0)
    if local_damping > 0.0:
        # damp the fluctuation about the rig's homogeneous compression, not the compression itself:
        # damping the absolute velocity of a bed squeezed at a steady rate would hold it up (a
        # phantom support, plate load > base + side walls + weight) by alpha * sum |f_axis|
        x = block_rest_position[i] + block_displacement_in[i]
        v_ref = rig_reference_velocity(x, plate, base, wall_position, wall_normal, wall_velocity)
        f = damp_local(f_raw, v - v_ref, local_damping)
        t = damp_local(t_raw, w, local_damping)

    v_new = v + f * (block_inv_mass[i] * dt)
    block_velocity_out[i] = v_new
    block_displacement_out[i] = block_displacement_in[i] + v_new * dt

    inv_inertia = block_inv_inertia[i]
    momentum = block_angular_momentum_in[i] + t * dt
    w_star = world_inverse_inertia_times(q, inv_inertia, momentum)
    speed = wp.length(w_star)
    q_new = q
    if speed > 0.0:
        q_new = wp.normalize(wp.quat_from_axis_angle(w_star / speed, speed * dt) * q)
    block_orientation_out[i] = q_new
    w_new = world_inverse_inertia_times(q_new, inv_inertia, momentum)
    block_angular_velocity_out[i] = w_new
    block_angular_momentum_out[i] = momentum
    if local_damping > 0.0:
        f_d = f - f_raw
        loss = -(wp.dot(f_d, 0.5 * (v + v_new) - v_ref) + wp.dot(t - t_raw, 0.5 * (w + w_new))) * dt
        block_energy_damping[i] = block_energy_damping[i] + wp.float64(loss)
        if plate >= 0 and base >= 0:
            block_work_damping_reference[i] = block_work_damping_reference[i] + wp.float64(wp.dot(f_d, v_ref) * dt)


def launch_integrate(model, state_in, state_out, control, dt):
    """Advance blocks from ``state_in`` (with its accumulated loads) to ``state_out`` over ``dt`` (s)."""
    if model.block_count == 0:
        return
    launch(
        integrate_blocks_kernel,
        dim=model.block_count,
        inputs=[
            model.block_mass,
            model.block_inv_mass,
            model.block_inv_inertia,
            model.block_rest_position,
            model.wall_normal,
            model.block_world,
            model.world_plate_wall,
            model.world_base_wall,
            control.gravity,
            control.wall_velocity,
            float(control.local_damping),
            float(dt),
            state_in.world_active,
            state_in.wall_position,
            state_in.block_displacement,
            state_in.block_orientation,
            state_in.block_velocity,
            state_in.block_angular_momentum,
            state_in.block_force,
            state_in.block_torque,
        ],
        outputs=[
            state_out.block_displacement,
            state_out.block_orientation,
            state_out.block_velocity,
            state_out.block_angular_velocity,
            state_out.block_angular_momentum,
            state_out.block_energy_damping,
            state_out.block_work_damping_reference,
        ],
        device=model.device,
    )
