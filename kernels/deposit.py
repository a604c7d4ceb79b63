"""Deposit stage: rigid spheres falling into a container (the packing before meshing).

Spheres of radius ``r`` and mass ``m`` touch each other and the container planes through a linear
spring-dashpot normal law and a viscous-Coulomb tangential law (no history: a packing only needs
the grains to come to rest, not an exact friction path), with Cundall's local damping to settle
them sooner (it vanishes at rest, so the final packing is an equilibrium). Neighbours come from a Warp hash grid.

A sphere whose ``release_step`` lies ahead of the current ``step`` is held where it is: it feels
no force, does not move and touches nothing (the sequential deposit drops the grains one by one).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

from .integrate import damp_local  # noqa: E402


@wp.func
def sphere_contact(
    n: wp.vec3,
    overlap: float,
    v_rel: wp.vec3,
    kn: float,
    c: float,
    mu: float,
):
    """Force on the sphere whose outward contact normal is ``n`` (pointing at the partner)."""
    vn = wp.dot(v_rel, n)  # > 0: approaching
    fn = wp.max(kn * overlap + c * vn, 0.0)
    vt = v_rel - vn * n
    speed = wp.length(vt)
    ft = wp.vec3(0.0)
    if speed > 1.0e-12:
        ft = -wp.min(mu * fn, c * speed) * vt / speed
    return -fn * n + ft


@wp.kernel
def deposit_forces_kernel(
    # model
    grid: wp.uint64,
    radius: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    max_radius: float,
    wall_point: wp.array(dtype=wp.vec3),
    wall_normal: wp.array(dtype=wp.vec3),
    wall_count: int,
    kn: float,
    damping_ratio: float,
    friction: float,
    gravity: wp.vec3,
    release_step: wp.array(dtype=wp.int32),
    # state
    step: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    w: wp.array(dtype=wp.vec3),
    # outputs
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    if release_step[i] > step:  # held: not dropped yet
        force[i] = wp.vec3(0.0)
        torque[i] = wp.vec3(0.0)
        return
    xi = x[i]
    ri = radius[i]
    mi = mass[i]
    f = mi * gravity
    t = wp.vec3(0.0)
    query = wp.hash_grid_query(grid, xi, ri + max_radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j == i or release_step[j] > step:
            continue
        d = x[j] - xi
        dist = wp.length(d)
        overlap = ri + radius[j] - dist
        if overlap <= 0.0 or dist <= 0.0:
            continue
        n = d / dist
        m_eff = mi * mass[j] / (mi + mass[j])
        c = 2.0 * damping_ratio * wp.sqrt(kn * m_eff)
        v_rel = (v[i] + wp.cross(w[i], ri * n)) - (v[j] + wp.cross(w[j], -radius[j] * n))
        fc = sphere_contact(n, overlap, v_rel, kn, c, friction)
        f = f + fc
        t = t + wp.cross(ri * n, fc)
    for k in range(wall_count):
        nk = wall_normal[k]
        dist = wp.dot(xi - wall_point[k], nk)
        overlap = ri - dist
        if overlap <= 0.0:
            continue
        n = -nk  # from the sphere towards the wall
        c = 2.0 * damping_ratio * wp.sqrt(kn * mi)
        v_rel = v[i] + wp.cross(w[i], ri * n)
        fc = sphere_contact(n, overlap, v_rel, kn, c, friction)
        f = f + fc
        t = t + wp.cross(ri * n, fc)
    force[i] = f
    torque[i] = t


@wp.kernel
def deposit_integrate_kernel(
    radius: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
    local_damping: float,
    dt: float,
    release_step: wp.array(dtype=wp.int32),
    step: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    w: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    if release_step[i] > step:
        return
    m = mass[i]
    r = radius[i]
    f = force[i]
    t = torque[i]
    vi = v[i]
    wi = w[i]
    # Cundall's local damping, the same as the blocks' integrator
    f = damp_local(f, vi, local_damping)
    t = damp_local(t, wi, local_damping)
    v[i] = vi + f * (dt / m)
    w[i] = wi + t * (dt / (0.4 * m * r * r))
    x[i] = x[i] + v[i] * dt


def launch_deposit_step(grid, spheres, walls, params, dt, step=0):
    """Step ``step`` of the deposit: forces (hash grid neighbours, walls), then symplectic Euler;
    ``spheres["release_step"]`` (int32) holds each sphere until its step."""
    n = spheres["x"].shape[0]
    if n == 0:
        return
    device = spheres["x"].device
    wp.launch(
        deposit_forces_kernel,
        dim=n,
        inputs=[
            grid.id,
            spheres["radius"],
            spheres["mass"],
            params["max_radius"],
            walls["point"],
            walls["normal"],
            walls["point"].shape[0],
            params["kn"],
            params["damping_ratio"],
            params["friction"],
            params["gravity"],
            spheres["release_step"],
            int(step),
            spheres["x"],
            spheres["v"],
            spheres["w"],
        ],
        outputs=[spheres["force"], spheres["torque"]],
        device=device,
    )
    wp.launch(
        deposit_integrate_kernel,
        dim=n,
        inputs=[spheres["radius"], spheres["mass"], spheres["force"], spheres["torque"], params["local_damping"], float(dt),
                spheres["release_step"], int(step)],
        outputs=[spheres["x"], spheres["v"], spheres["w"]],
        device=device,
    )
