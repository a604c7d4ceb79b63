"""Plate stage, the last of a step: each world's plate load, its peak, its work, and its stop.

One thread per world, after the wall stage has summed ``wall_force`` and the walls moved. A world
stops when its plate load first reaches ``Model.plate_stop_force`` (``State.stop_step`` takes the
step) or once it took ``Control.world_step_limit`` steps: ``State.world_active`` turns 0, and from
the next step on every stage leaves the world as it is. Everything stays on the device (no host
read in the step): the host reads ``stop_step`` once per chunk of steps. ``State.step_counter``
counts the steps that some world took, so a run whose worlds have all stopped counts no more: a
one-world run ends at its stop step.
"""

import warp as wp

from .launching import launch

wp.set_module_options({"enable_backward": False})


@wp.kernel
def plate_monitor_kernel(
    # model
    wall_normal: wp.array(dtype=wp.vec3),
    world_plate_wall: wp.array(dtype=wp.int32),
    stop_force: float,
    dt: float,
    # state in
    step_counter: wp.array(dtype=wp.int32),
    wall_force: wp.array(dtype=wp.vec3),
    wall_velocity: wp.array(dtype=wp.vec3),
    world_step_limit: wp.array(dtype=wp.int32),
    # outputs (state)
    plate_peak_force: wp.array(dtype=float),
    plate_work: wp.array(dtype=wp.float64),
    stop_step: wp.array(dtype=wp.int32),
    world_active: wp.array(dtype=wp.int32),
):
    """One thread per world that still steps: its plate's load, peak and work in this step (the
    step numbered ``step_counter[0] + 1``), and its stop: the plate load reached ``stop_force``
    (``stop_step`` takes the step) or the world took its ``world_step_limit`` steps."""
    w = wp.tid()
    if world_active[w] == 0:
        return
    step = step_counter[0] + 1
    plate = world_plate_wall[w]
    if plate >= 0:
        # the blocks push the plate against its normal (which points into the domain)
        load = -wp.dot(wall_force[plate], wall_normal[plate])
        if load > plate_peak_force[w]:
            plate_peak_force[w] = load
        # work of the plate on the blocks: force of the plate on them (-wall_force) times its velocity
        plate_work[w] = plate_work[w] + wp.float64(-wp.dot(wall_force[plate], wall_velocity[plate]) * dt)
        if load >= stop_force and stop_step[w] < 0:
            stop_step[w] = step
            world_active[w] = 0
    if step >= world_step_limit[w]:
        world_active[w] = 0


@wp.kernel
def step_gate_kernel(world_count: int, world_active: wp.array(dtype=wp.int32), stepping: wp.array(dtype=wp.int32)):
    """``stepping[0]`` <- 1 when some world steps in this step (its first stage), else 0."""
    any_active = int(0)
    for w in range(world_count):
        if world_active[w] != 0:
            any_active = 1
    stepping[0] = any_active


@wp.kernel
def count_step_kernel(stepping: wp.array(dtype=wp.int32), step_counter: wp.array(dtype=wp.int32)):
    """Count the step when some world took it (a step of stopped or frozen worlds only is none)."""
    if stepping[0] != 0:
        step_counter[0] = step_counter[0] + 1


def launch_step_gate(model, state, stepping):
    """At the start of a step: ``stepping`` (1,) int32 <- whether some world of ``state`` steps."""
    launch(step_gate_kernel, dim=1, inputs=[model.world_count, state.world_active], outputs=[stepping], device=model.device)


def launch_plate_monitor(model, state_in, state_out, control, dt, stepping):
    """The last stage of a step: each world's plate load, peak, work and stop (by its plate load or
    its step limit), then the step counter (``stepping``: the flag of :func:`launch_step_gate`)."""
    launch(
        plate_monitor_kernel,
        dim=model.world_count,
        inputs=[model.wall_normal, model.world_plate_wall, model.plate_stop_force, float(dt), state_in.step_counter,
                state_in.wall_force, control.wall_velocity, control.world_step_limit],
        outputs=[state_out.plate_peak_force, state_out.plate_work, state_out.stop_step, state_out.world_active],
        device=model.device,
    )
    launch(count_step_kernel, dim=1, inputs=[stepping], outputs=[state_out.step_counter], device=model.device)
