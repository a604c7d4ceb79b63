"""Load reset, the first stage of a step: zero the load accumulators of the worlds that still step.

A stopped world's loads (``block_force``, ``block_torque``, ``wall_force``, ``measure_force``) keep
the values of its last step, so that its state reads as it was when it stopped (``State.world_active``).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def reset_loads_kernel(
    # model
    block_world: wp.array(dtype=wp.int32),
    wall_world: wp.array(dtype=wp.int32),
    measure_world: wp.array(dtype=wp.int32),
    block_count: int,
    wall_count: int,
    measure_count: int,
    # state in
    world_active: wp.array(dtype=wp.int32),
    # outputs
    block_force: wp.array(dtype=wp.vec3),
    block_torque: wp.array(dtype=wp.vec3),
    wall_force: wp.array(dtype=wp.vec3),
    measure_force: wp.array(dtype=float),
):
    """Thread ``t`` zeroes block ``t``'s force and torque, wall ``t``'s force and measuring point
    ``t``'s force, each where its world is active."""
    t = wp.tid()
    if t < block_count:
        if world_active[block_world[t]] != 0:
            block_force[t] = wp.vec3(0.0)
            block_torque[t] = wp.vec3(0.0)
    if t < wall_count:
        if world_active[wall_world[t]] != 0:
            wall_force[t] = wp.vec3(0.0)
    if t < measure_count:
        if world_active[measure_world[t]] != 0:
            measure_force[t] = 0.0


def launch_reset_loads(model, state):
    """Zero the step's load accumulators of ``state`` in every world that still steps."""
    dim = max(model.block_count, model.wall_count, model.measure_count)
    if dim == 0:
        return
    wp.launch(
        reset_loads_kernel,
        dim=dim,
        inputs=[model.block_world, model.wall_world, model.measure_world, model.block_count, model.wall_count, model.measure_count, state.world_active],
        outputs=[state.block_force, state.block_torque, state.wall_force, state.measure_force],
        device=model.device,
    )
