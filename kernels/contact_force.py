"""Contact law shared by block-block and block-wall contacts.

Normal: ``Fn = max(0, F_s + c (-v_d))``, the spring ``F_s = kn A d`` with the penalty ``kn`` per unit
area (Pa/m), the contact area ``A`` (m^2) and overlap ``d`` (m), and a dashpot ``c`` (N s/m) that acts
on ``v_d`` (m/s), the normal relative velocity of the two *fragments'* rigid-body motions at the
contact point (the wall's velocity for a wall), not on the touching blocks' own velocities. The
callers size it with :func:`energy_dashpot`:

    c = chi F_s / v_ref,   v_ref = sqrt(v_d^2 + 2 U / M_eff),

``U`` (J) the elastic energy stored in the normal springs of all the contacts between the two
fragments (the fragment and the wall), each spring's own work since it touched, and ``M_eff`` (kg)
the fragment pair's rigid-body effective mass at the contact point. The dashpot force
``chi F_s |v_d| / v_ref`` is the spring force times ``chi`` times the square root of the kinetic share
of the contact's normal energy. For a body on any elastic spring ``F_s(d)`` (one block face, a
faceted grain whose contact area grows with the overlap, several blocks at once) the rebound then
depends on ``chi`` alone (:func:`granwarp.material.energy_dashpot_restitution`); ``chi`` comes from
the input restitution by inverting that (:func:`granwarp.material.restitution_damping_factor`).

Why the fragment's velocity and mass: a grain lands on one or a few blocks of 1/100 - 1/1000 of its
mass. A dashpot sized on the block (the previous law, ``2 zeta sqrt(kn A m_block)``) damps the
grain's rebound little (a 4 cm sphere rebounded at 0.80 - 0.97 for inputs 0.2 - 1.0); one sized on
the grain but acting on the block's own velocity has ``c dt / m_block = 2 zeta omega dt sqrt(M / m)``,
which grows with the grain's block count past the explicit limit 2 (fine meshes near the stable
step), and an implicit one on the block (``c / (1 + c dt / m_block)``) then damps the grain
``1 + c dt / m_block`` times too little, dependent on dt. The fragment's rigid velocity moves by only
``c dt / M_eff`` per step: stable at any ``chi``.

Why the energy and not the stiffness: a linear dashpot ``2 zeta sqrt(K M)`` gives its restitution
only on a linear spring; on the stiffening vertex contact of a faceted grain it rebounded at 0.29 for
an input of 0.2. With ``v_ref`` the law is a Hunt-Crossley dashpot normalised by the contact's current
energy instead of the impact speed: no per-contact impact speed to remember, and in a persistent,
slowly loaded contact (``v_d^2 << 2 U / M``) it is a linear dashpot of damping ratio ``chi / 2``
(for a linear spring), not a force proportional to the spring's.

Tangential: an incremental spring ``s += v_t dt`` (the history, m) kept per contact, first rotated
into the current contact plane (length kept), ``Ft = -ks A s``, capped by Coulomb ``|Ft| <= mu Fn``
(on sliding the spring is shortened to the cap, and the work of the slip is booked as friction
dissipation). ``v_t`` is the blocks' own relative velocity.

Energy of the step (J, on the relative velocity at the contact point, so the three add up to the work
the bodies do against the contact force, ``-F . v_rel dt``): ``friction_work`` (above),
``dashpot_work`` (the normal force beyond the spring's ``kn A d``, times the blocks' approach:
``c v_d v_n dt``, or ``kn A d v_n dt`` when the force is cut at zero; the dashpot pushes on the
fragments' approach ``v_d``, so a step where the touching block vibrates against its fragment's
motion can book a little negative work, while a contact's sum over its duration is a loss) and
``spring_work`` (work done on the normal and tangential springs, the friction share taken out;
negative while they unload). The springs' energy is booked as work, not as ``kn A d^2 / 2``: the area
depends on the pose, so that is not the energy the law stores (for a vertex on a wall ``A ~ d^2`` and
it is twice the work put in).

Overlap-volume law (``material.contact_law = "overlap_volume"``, :mod:`granwarp.kernels.overlap`):
the normal spring is the potential of the pair's pose

    W = kn V d / 2,   d = smax(d_v, V / A_ref),

``V`` (m^3) the overlap volume of the two tets (of the tet and the solid behind a wall), ``d_v``
(m) the vertex depth (``Overlap.depth``: the contraharmonic mean of the depths of the vertices that
lie inside the other body, the depth of a lone vertex, an edge or a flat face, without the kinks of
the deepest vertex's), ``smax`` a smooth maximum (:func:`overlap_spring`) and
``A_ref`` a fixed reference area of the pair (m^2, the smaller mean face area of the two blocks,
the block's own for a wall). On a face pressed flat by ``d`` (``V = A d``) it is the common plane's
``kn A d^2 / 2``: the same stiffness ``kn A``; at a vertex (``V = A d / 3``) the force is
``(2/3) kn A d``, at an edge ``(3/4) kn A d`` (the common plane's ``kn A d`` within a third), so
the contact stiffness does not depend on which feature touches first. ``V / A_ref`` takes over
where no vertex is inside (edge-edge overlaps) or a face larger than ``A_ref`` presses flat: every
overlapping pair gets a force. ``W`` is a function of the pose, so the law conserves energy
(Feng, Han and Owen 2012): the force and torque are its exact gradient, ``dW/dV dV/dx`` (the
overlap's wrench, :func:`granwarp.kernels.overlap.overlap_wrench`) plus ``dW/dd_v dd_v/dx`` (point
forces at the vertices inside, :func:`granwarp.kernels.overlap.depth_wrench`), from
:func:`overlap_spring`. The potential has continuous derivatives (the deepest vertex's depth and a
plain max have kinks where vertices are equally deep or the two depths cross, and an explicit step
across such kinks feeds energy in: a cube pressed flat between walls gained 2.4% of their work). Under the potential ``kn V^2 / (2 A_ref)`` alone (an earlier form, the
fallback here) a vertex pressed by ``d`` pushes with ``~ d^5`` and a 4 cm sphere landing on a
vertex stayed in contact 2.5 times Hertz's time even at ``kn = 30 E/h``. The callers pass
:func:`contact_law` the spring's force ``F_s = |F|`` through an equivalent ``depth`` (``F_s / (kn A)``,
``A`` = ``|dV/dx|``) and the direction of ``F`` as the contact normal (a wall's normal there), apply
the spring as the exact wrench, and the rest of the load (``normal_force - F_s`` along the normal: the
dashpot; ``tangential_force``) at the overlap's centroid. The normal spring holds ``W`` itself: the callers book ``W`` plus the
tangential spring's work (``tangential_work``).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

#: ``Model.contact_law``: the index of ``material.contact_law`` in :data:`granwarp.material.CONTACT_LAWS`
COMMON_PLANE = wp.constant(0)
OVERLAP_VOLUME = wp.constant(1)


@wp.struct
class ContactLoad:
    """Force on body ``b`` (the one the normal points to), the new tangential history and the
    energy of the step (J): dissipated by friction, taken by the dashpot, done on the springs.
    ``force`` is ``normal_force`` (N, along the normal: spring and dashpot) plus ``tangential_force``
    (N); ``tangential_work`` is the tangential spring's share of ``spring_work`` (J)."""

    force: wp.vec3
    tangential: wp.vec3
    friction_work: float
    dashpot_work: float
    spring_work: float
    normal_force: float
    tangential_force: wp.vec3
    tangential_work: float


@wp.func
def rotate_history(s: wp.vec3, n: wp.vec3):
    """Project the tangential spring into the plane of normal ``n``, keeping its length."""
    length = wp.length(s)
    s_t = s - wp.dot(s, n) * n
    lt = wp.length(s_t)
    if lt > 1.0e-30:
        return s_t * (length / lt)
    return wp.vec3(0.0)


@wp.func
def rigid_velocity(
    f: int,
    point: wp.vec3,
    center: wp.array(dtype=wp.vec3),
    velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
):
    """Velocity (m/s) of the point ``point`` carried by fragment ``f``'s rigid-body motion."""
    return velocity[f] + wp.cross(angular_velocity[f], point - center[f])


@wp.func
def inverse_point_mass(
    f: int,
    point: wp.vec3,
    normal: wp.vec3,
    mass: wp.array(dtype=float),
    center: wp.array(dtype=wp.vec3),
    inv_inertia: wp.array(dtype=wp.mat33),
):
    """``1 / M_eff`` (1/kg) of fragment ``f`` pushed along ``normal`` at ``point``:
    ``1/M + (rho x n) . I^-1 (rho x n)`` (rigid body)."""
    rn = wp.cross(point - center[f], normal)
    return 1.0 / mass[f] + wp.dot(rn, inv_inertia[f] * rn)


@wp.func
def energy_dashpot(factor: float, spring: float, damping_velocity: float, energy: float, inv_mass: float, dt: float):
    """Dashpot ``c`` (N s/m) of one block contact whose spring pushes with ``spring`` (N), for the
    damping factor ``chi`` (``factor``), the rigid-body normal relative velocity ``damping_velocity``
    (m/s), the elastic energy ``energy`` (J) of all the contacts of that fragment pair (or fragment and
    wall) and their rigid-body inverse effective mass ``inv_mass`` (1/kg):
    ``c = chi spring / v_ref``, ``v_ref = sqrt(v_d^2 + 2 U / M_eff)``, so the dashpot pushes with
    ``chi spring |v_d| / v_ref``: ``chi`` times the spring force times the square root of the kinetic
    share of the contact's normal energy. Capped at ``M_eff / (2 dt)``, so that one step's damping
    impulse stays below half the approach momentum ``M_eff |v_d|`` (explicitly stable with up to
    four such contacts on one body): no change for a grain (``c dt / M_eff`` ~ 1e-3) nor for a lone
    block that takes 30 steps or more over its contact, but a lone block resolving its contact in
    one or two steps with a large ``chi`` (e = 0.01: 21.7) rebounded at 3.3 times its arrival
    speed without it."""
    v_ref = wp.sqrt(damping_velocity * damping_velocity + 2.0 * energy * inv_mass)
    if v_ref <= 0.0 or factor <= 0.0:
        return float(0.0)
    return wp.min(factor * spring / v_ref, 0.5 / (dt * inv_mass))


#: the width of the smooth maximum of the overlap law's two depths (:func:`overlap_spring`): it
#: overshoots the larger by 10% where they are equal, 1.1% where one is twice the other and 0.25% where
#: one is far the larger
DEPTH_BLEND = wp.constant(0.1)


@wp.func
def overlap_spring(volume: float, vertex_depth: float, reference_area: float):
    """The overlap-volume potential ``W = kn V d / 2``, ``d = smax(d_v, V / A_ref)``, per unit
    ``kn``: ``volume`` V (m^3), ``vertex_depth`` d_v (m), ``reference_area`` A_ref (m^2).
    ``smax(a, b) = (a + b + sqrt((a - b)^2 + e^2 (a + b)^2)) / 2`` (``e`` = :data:`DEPTH_BLEND`) is
    a smooth maximum, so the force has no jump where the two depths cross. Returns
    ``wp.vec4(dW/dV, dW/dd_v, W, d) / kn`` in m, m^3, m^4 and m (``d`` unscaled): the force is
    ``kn (dW/dV dV/dx + dW/dd_v dd_v/dx)``."""
    a = vertex_depth
    b = volume / reference_area
    total = a + b
    if volume <= 0.0 or total <= 0.0:
        return wp.vec4(0.0)
    # in units of a + b: no square of a depth, which underflows for the 1e-20 m overlaps of a first touch
    t = (a - b) / total
    e2 = DEPTH_BLEND * DEPTH_BLEND
    root = wp.sqrt(t * t + e2)
    d = 0.5 * total * (1.0 + root)
    d_a = 0.5 * (1.0 + (t + e2) / root)
    d_b = 0.5 * (1.0 + (e2 - t) / root)
    return wp.vec4(0.5 * d + 0.5 * volume * d_b / reference_area, 0.5 * volume * d_a, 0.5 * volume * d, d)


@wp.func
def contact_law(
    normal: wp.vec3,
    depth: float,
    area: float,
    v_rel: wp.vec3,
    history: wp.vec3,
    normal_stiffness: float,
    shear_stiffness: float,
    damping: float,
    damping_velocity: float,
    friction: float,
    dt: float,
):
    """Penalty contact load on the body the normal points into.

    ``v_rel`` is the velocity of that body's contact point relative to the other's (m/s);
    ``damping`` the dashpot ``c`` (N s/m) and ``damping_velocity`` the normal relative velocity it
    acts on (m/s, negative while approaching: the fragments' rigid-body one).
    """
    out = ContactLoad()
    k_n = normal_stiffness * area
    spring = k_n * depth
    f_n = wp.max(spring - damping * damping_velocity, 0.0)
    # the dashpot's impulse over the step is (f_n - spring) dt (N s): the law never pulls, so it is at
    # least -spring dt; its work on the blocks' motion is dashpot_work below
    v_n = wp.dot(v_rel, normal)

    v_t = v_rel - v_n * normal
    s = rotate_history(history, normal) + v_t * dt
    k_t = shear_stiffness * area
    f_t = -k_t * s
    f_t_len = wp.length(f_t)
    cap = friction * f_n
    work = float(0.0)
    if friction <= 0.0:
        # frictionless: no tangential spring at all (loaded by v_t dt and cut at once, it would book
        # kt A (v_t dt)^2 / 2 a step as friction and as much negative spring work: books only)
        s = wp.vec3(0.0)
        f_t = wp.vec3(0.0)
    elif f_t_len > cap:
        if f_t_len > 0.0 and k_t > 0.0:
            scale = cap / f_t_len
            s_new = s * scale
            # energy released by the spring shortening is dissipated in the slip
            work = 0.5 * k_t * (wp.dot(s, s) - wp.dot(s_new, s_new))
            s = s_new
            f_t = f_t * scale
        else:
            s = wp.vec3(0.0)
            f_t = wp.vec3(0.0)
    out.force = f_n * normal + f_t
    out.tangential = s
    out.friction_work = work
    out.dashpot_work = (spring - f_n) * v_n * dt
    out.spring_work = -(spring * v_n + wp.dot(f_t, v_t)) * dt - work
    out.normal_force = f_n
    out.tangential_force = f_t
    out.tangential_work = -wp.dot(f_t, v_t) * dt - work
    return out

