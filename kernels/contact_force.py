"""Contact law shared by block-wall and block-block contacts.

Normal: ``Fn = max(0, kn A d - c v_n)`` with the penalty ``kn`` per unit area (Pa/m), the contact
area ``A`` (m^2) and overlap ``d`` (m); the viscous coefficient ``c = 2 zeta sqrt(kn A m_eff)`` comes
from the restitution coefficient ``e`` through ``zeta = -ln e / sqrt(pi^2 + ln^2 e)``.

Tangential: an incremental spring ``s += v_t dt`` (the history, m) kept per contact, first rotated
into the current contact plane (length kept), ``Ft = -ks A s``, capped by Coulomb ``|Ft| <= mu Fn``
(on sliding the spring is shortened to the cap, and the work of the slip is booked as friction
dissipation).

Energy of the step (J, on the relative velocity at the contact point, so the three add up to the work
the bodies do against the contact force, ``-F . v_rel dt``): ``friction_work`` (above),
``dashpot_work`` (the normal force beyond the spring's ``kn A d``, times the approach: ``c v_n^2 dt``,
or ``kn A d v_n dt`` when the force is cut at zero; never negative) and ``spring_work`` (work done on
the normal and tangential springs, the friction share taken out; negative while they unload). The
springs' energy is booked as work, not as ``kn A d^2 / 2``: the area depends on the pose, so that is
not the energy the law stores (for a vertex on a wall ``A ~ d^2`` and it is twice the work put in).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.struct
class ContactLoad:
    """Force on body ``b`` (the one the normal points to), the new tangential history and the
    energy dissipated by friction in this step (J)."""

    force: wp.vec3
    tangential: wp.vec3
    friction_work: float
    dashpot_work: float
    spring_work: float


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
def contact_law(
    normal: wp.vec3,
    depth: float,
    area: float,
    v_rel: wp.vec3,
    history: wp.vec3,
    normal_stiffness: float,
    shear_stiffness: float,
    damping_ratio: float,
    mass_eff: float,
    friction: float,
    dt: float,
):
    """Penalty contact load on the body the normal points into.

    ``v_rel`` is the velocity of that body's contact point relative to the other's (m/s).
    """
    out = ContactLoad()
    k_n = normal_stiffness * area
    v_n = wp.dot(v_rel, normal)
    c = 2.0 * damping_ratio * wp.sqrt(k_n * mass_eff)
    f_n = wp.max(k_n * depth - c * v_n, 0.0)

    v_t = v_rel - v_n * normal
    s = rotate_history(history, normal) + v_t * dt
    k_t = shear_stiffness * area
    f_t = -k_t * s
    f_t_len = wp.length(f_t)
    cap = friction * f_n
    work = float(0.0)
    if f_t_len > cap:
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
    f_spring = k_n * depth
    out.dashpot_work = (f_spring - f_n) * v_n * dt
    out.spring_work = -(f_spring * v_n + wp.dot(f_t, v_t)) * dt - work
    return out

