"""Plate stage: the load on the pressure plate, its peak, its work, and the stop-force trigger.

One thread per step, after the wall stage has summed ``wall_force``. Everything stays on the device
(no host read in the step): the host reads ``stop_step`` once per chunk of steps and, when the
load crossed ``stop_force`` inside the chunk, redoes the chunk up to that step.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def plate_monitor_kernel(
    # model
    wall_normal: wp.array(dtype=wp.vec3),
    plate: int,
    stop_force: float,
    dt: float,
    # state in
    wall_force: wp.array(dtype=wp.vec3),
    wall_velocity: wp.array(dtype=wp.vec3),
    # outputs (state)
    step_counter: wp.array(dtype=wp.int32),
    plate_peak_force: wp.array(dtype=float),
    plate_work: wp.array(dtype=wp.float64),
    stop_step: wp.array(dtype=wp.int32),
):
    step = step_counter[0] + 1
    step_counter[0] = step
    # the blocks push the plate against its normal (which points into the domain)
    load = -wp.dot(wall_force[plate], wall_normal[plate])
    if load > plate_peak_force[0]:
        plate_peak_force[0] = load
    # work of the plate on the blocks: force of the plate on them (-wall_force) times its velocity
    plate_work[0] = plate_work[0] + wp.float64(-wp.dot(wall_force[plate], wall_velocity[plate]) * dt)
    if load >= stop_force and stop_step[0] < 0:
        stop_step[0] = step


@wp.kernel
def count_step_kernel(step_counter: wp.array(dtype=wp.int32)):
    step_counter[0] = step_counter[0] + 1


def launch_plate_monitor(model, state_in, state_out, control, dt):
    """Update the step counter, and with a plate its load peak, work and the stop-force trigger."""
    if model.plate_wall < 0:
        wp.launch(count_step_kernel, dim=1, inputs=[state_out.step_counter], device=model.device)
        return
    wp.launch(
        plate_monitor_kernel,
        dim=1,
        inputs=[model.wall_normal, model.plate_wall, model.plate_stop_force, float(dt), state_in.wall_force, control.wall_velocity],
        outputs=[state_out.step_counter, state_out.plate_peak_force, state_out.plate_work, state_out.stop_step],
        device=model.device,
    )
