"""Beam stage: co-rotational, total-formulation Timoshenko beams between bonded blocks.

Each beam joins the centroids of two tetrahedral blocks ``i`` and ``j`` of one grain. Its forces come
from the current pose of both blocks against their rest pose (total formulation), so float32 round-off
does not accumulate in the beam state:

- the beam frame follows the *mean* rotation ``R_m`` of the two blocks (normalized quaternion sum), so a
  rigid-body motion of the pair gives exactly zero force;
- the chord is ``c = c0 + u_j - u_i`` with the rest chord ``c0 = L e1`` (rebuilt from the stored rest rotation and length) and
  the block displacements ``u`` (small numbers), never from differences of large world positions;
- local deformations: ``d = R_m^T c - c0`` (end ``j`` relative to end ``i``) and the end rotation
  vectors ``theta_i = log(R_m^T R_i)``, ``theta_j = log(R_m^T R_j)``, expressed in the beam's rest frame
  (rows ``e1`` = axis, ``e2``, ``e3``);
- 12-DOF linear Timoshenko stiffness (axial, two shears/bendings with ``Phi = 12 E I / (kappa G A L^2)``,
  torsion) in that frame, plus stiffness-proportional damping ``beta K d_dot``;
- the two end moments are corrected symmetrically so that ``M_i + M_j + c x F_j = 0`` holds exactly
  (moment equilibrium of the free beam), which makes the beam network conserve angular momentum.

Failure (checked on the elastic part only, at the bond section half-way along the beam): tensile
``N/A + beta |M| r / I > sigma_t`` or shear ``|V|/A + beta |T| r / J > tau_c + mu max(-N/A, 0)`` (``mu`` =
``material.bond_friction``, Mohr-Coulomb, 0 by default; ``beta`` = ``material.bond_moment_factor``, 1 by default); a broken beam never acts again and its elastic energy is booked as
dissipated.

Softening (crack band; a beam with ``beam_softening_limit`` ``kappa_f > 1``, from
``material.fracture_energy``): the failure ratio ``r = max(tensile stress / sigma_t, shear stress /
(tau_c + mu max(-N/A, 0)))`` of the undamaged loads drives a damage ``D`` (``State.beam_damage``, carried from step to
step; the kernel writes it only where it grows) through its history maximum ``kappa``: ``D = 0`` for ``kappa <= 1``,
``1 - D = (kappa_f - kappa) / (kappa (kappa_f - 1))`` up to ``kappa_f``, where the beam breaks. The
damaged beam's loads are ``(1 - D)`` times the elastic ones, except the axial force while the beam is
shortened (``d_x < 0``): a crack closes and carries compression at the full stiffness (the two blocks
of a holding bond are no contact pair, so nothing else would). On a monotonic stretch the axial stress
falls linearly from ``sigma_t`` to zero at ``kappa_f`` times the elastic limit strain. A brittle beam
(``kappa_f <= 1``) takes the code path without damage: bit for bit the brittle law.

Energy booking (float64 J): a broken beam's elastic energy goes to ``energy_broken`` (its world's fixed-point sum, :mod:`granwarp.kernels.loads`, at
the step it breaks: rare); so does a softening beam's dissipation ``U_d (D_new - D_old)`` at each
step its damage grows (``U_d``: the undamaged elastic energy ``0.5 d^T K d`` of the part the damage
acts on, all of it but the axial share while shortened), and at its break what it still holds;
the dashpot's work ``beta d_dot^T K d_dot dt`` (>= 0, with the deformation rates of the step and the
damaged stiffness) to the beam's own bin of ``beam_energy_damping`` (the thread owns it: no atomic).
"""

import warp as wp

from .launching import launch
from .loads import LoadSums, add_block_load, add_world_energy

wp.set_module_options({"enable_backward": False})


@wp.struct
class BeamEndLoads:
    """Nodal loads of one beam in its local frame, as the element resists a deformation (K d)."""

    force_i: wp.vec3
    moment_i: wp.vec3
    force_j: wp.vec3
    moment_j: wp.vec3


@wp.func
def rotate_minus_identity(q: wp.quat, x: wp.vec3):
    """Return ``R(q) x - x`` without cancellation (exact in small rotation angles)."""
    v = wp.vec3(q[0], q[1], q[2])
    w = q[3]
    t = wp.cross(v, x)
    return 2.0 * w * t + 2.0 * wp.cross(v, t)


@wp.func
def quat_log(q: wp.quat):
    """Rotation vector (rad) of a unit quaternion, taking the short way round."""
    v = wp.vec3(q[0], q[1], q[2])
    w = q[3]
    if w < 0.0:
        v = -v
        w = -w
    s = wp.length(v)
    if s < 1.0e-7:
        return 2.0 * v / w
    return v * (2.0 * wp.atan2(s, w) / s)


@wp.func
def beam_local_loads(
    d: wp.vec3,
    theta_i: wp.vec3,
    theta_j: wp.vec3,
    length: float,
    axial_k: float,
    torsion_k: float,
    bend_k: float,
    phi: float,
):
    """Timoshenko 12-DOF stiffness times the local deformation (node ``i`` translation taken as 0).

    ``axial_k = E A / L``, ``torsion_k = G J / L``, ``bend_k = E I / ((1 + Phi) L^3)`` (N/m).
    """
    L = length
    L2 = L * L
    out = BeamEndLoads()
    # axial and torsion
    fj_x = axial_k * d[0]
    mj_x = torsion_k * (theta_j[0] - theta_i[0])
    # bending in the (e1, e2) plane: transverse d[1], rotations about e3
    fi_y = bend_k * (6.0 * L * theta_i[2] - 12.0 * d[1] + 6.0 * L * theta_j[2])
    mi_z = bend_k * ((4.0 + phi) * L2 * theta_i[2] - 6.0 * L * d[1] + (2.0 - phi) * L2 * theta_j[2])
    mj_z = bend_k * ((2.0 - phi) * L2 * theta_i[2] - 6.0 * L * d[1] + (4.0 + phi) * L2 * theta_j[2])
    # bending in the (e1, e3) plane: transverse d[2], rotations about e2
    fi_z = bend_k * (-6.0 * L * theta_i[1] - 12.0 * d[2] - 6.0 * L * theta_j[1])
    mi_y = bend_k * ((4.0 + phi) * L2 * theta_i[1] + 6.0 * L * d[2] + (2.0 - phi) * L2 * theta_j[1])
    mj_y = bend_k * ((2.0 - phi) * L2 * theta_i[1] + 6.0 * L * d[2] + (4.0 + phi) * L2 * theta_j[1])
    out.force_i = wp.vec3(-fj_x, fi_y, fi_z)
    out.force_j = wp.vec3(fj_x, -fi_y, -fi_z)
    out.moment_i = wp.vec3(-mj_x, mi_y, mi_z)
    out.moment_j = wp.vec3(mj_x, mj_y, mj_z)
    return out


@wp.func
def beam_kinematics_frame(q_i: wp.quat, q_j: wp.quat):
    """Mean rotation of the two ends (normalized quaternion sum with sign alignment)."""
    s = 1.0
    if wp.dot(q_i, q_j) < 0.0:
        s = -1.0
    return wp.normalize(q_i + s * q_j)


@wp.struct
class BeamDeformation:
    """Local deformation of a beam in its rest frame: end-j offset ``d`` (m), end rotations (rad)."""

    d: wp.vec3
    theta_i: wp.vec3
    theta_j: wp.vec3


@wp.func
def beam_rest_frame_chord(rest_rotation: wp.quat, rest_length: float):
    """The rest frame (rows: axis e1, e2, e3 in rest world coordinates) from the rotation whose
    columns they are, and the rest chord ``x0_j - x0_i = L e1`` (m)."""
    r = wp.quat_to_matrix(rest_rotation)
    return wp.transpose(r), rest_length * wp.vec3(r[0, 0], r[1, 0], r[2, 0])


@wp.func
def beam_deformation(
    frame: wp.mat33, rest_chord: wp.vec3, q_m_inv: wp.quat, du: wp.vec3, q_i: wp.quat, q_j: wp.quat
):
    """``d = F (R_m^T (c0 + du) - c0)`` without cancellation, ``theta = F log(R_m^T R)`` per end."""
    out = BeamDeformation()
    out.d = frame * (rotate_minus_identity(q_m_inv, rest_chord) + wp.quat_rotate(q_m_inv, du))
    out.theta_i = frame * quat_log(q_m_inv * q_i)
    out.theta_j = frame * quat_log(q_m_inv * q_j)
    return out


@wp.func
def bond_stress(loads: BeamEndLoads, area: float, length: float, moment_factor: float):
    """Return (tensile stress ``N/A + beta |M| r/I``, shear stress ``|V|/A + beta |T| r/J``) in Pa at
    the bond, ``beta`` = ``moment_factor`` (``material.bond_moment_factor``: how much of the moments'
    edge stress counts, as the moment-contribution factor of bonded-particle models' parallel bonds).

    The bond section is the face the two tets share, half-way along the beam, so the bending moment
    is taken there: ``M_mid = M_i - (L/2) e1 x F_i`` (the internal moment of the half beam). For the
    antisymmetric bending of a sheared beam it vanishes; for a pure moment it is the moment.
    """
    r = wp.sqrt(area / wp.pi)
    inertia = area * area / (4.0 * wp.pi)
    polar = 2.0 * inertia
    axial = loads.force_j[0]  # tension positive
    shear = wp.sqrt(loads.force_j[1] * loads.force_j[1] + loads.force_j[2] * loads.force_j[2])
    torsion = moment_factor * wp.abs(loads.moment_j[0])
    half = 0.5 * length
    m_y = loads.moment_i[1] + half * loads.force_i[2]
    m_z = loads.moment_i[2] - half * loads.force_i[1]
    bending = moment_factor * wp.sqrt(m_y * m_y + m_z * m_z)
    return wp.vec2(axial / area + bending * r / inertia, shear / area + torsion * r / polar)


@wp.func
def beam_elastic_energy(loads: BeamEndLoads, dfm: BeamDeformation):
    """``0.5 d^T K d`` (J) from the loads of the deformation."""
    return 0.5 * (
        wp.dot(loads.force_j, dfm.d) + wp.dot(loads.moment_i, dfm.theta_i) + wp.dot(loads.moment_j, dfm.theta_j)
    )


@wp.func
def damaged_loads(loads: BeamEndLoads, axial_d: float, damage: float):
    """The loads of a beam of damage ``damage`` (0..1): ``(1 - D)`` times ``loads``, except the axial
    forces while the beam is shortened (``axial_d`` = ``d_x`` < 0), which keep the full stiffness."""
    s = 1.0 - damage
    sa = s
    if axial_d < 0.0:
        sa = 1.0
    out = BeamEndLoads()
    out.force_i = wp.vec3(sa * loads.force_i[0], s * loads.force_i[1], s * loads.force_i[2])
    out.force_j = wp.vec3(sa * loads.force_j[0], s * loads.force_j[1], s * loads.force_j[2])
    out.moment_i = s * loads.moment_i
    out.moment_j = s * loads.moment_j
    return out


@wp.func
def damageable_energy(loads: BeamEndLoads, dfm: BeamDeformation):
    """``U_d`` (J): the undamaged elastic energy ``0.5 d^T K d`` less its axial share while the beam is
    shortened (the part :func:`damaged_loads` scales by ``1 - D``)."""
    energy = beam_elastic_energy(loads, dfm)
    if dfm.d[0] < 0.0:
        energy = energy - 0.5 * loads.force_j[0] * dfm.d[0]
    return energy


@wp.func
def softening_damage(ratio: float, limit: float):
    """Damage ``D`` (0..1) of the linear softening law at the failure ratio ``ratio`` (history maximum,
    > 1) for the ratio ``limit`` = ``kappa_f`` (> 1) at which the stress reaches zero."""
    return wp.clamp(1.0 - (limit - ratio) / (ratio * (limit - 1.0)), 0.0, 1.0)


@wp.kernel
def beam_forces_kernel(
    # model
    beam_blocks: wp.array(dtype=wp.vec2i),
    beam_rest_rotation: wp.array(dtype=wp.quat),
    beam_rest_length: wp.array(dtype=float),
    beam_area: wp.array(dtype=float),
    beam_axial_stiffness: wp.array(dtype=float),
    beam_torsion_stiffness: wp.array(dtype=float),
    beam_bending_stiffness: wp.array(dtype=float),
    beam_shear_factor: wp.array(dtype=float),
    beam_damping: wp.array(dtype=float),
    beam_tensile_strength: wp.array(dtype=float),
    beam_shear_strength: wp.array(dtype=float),
    beam_softening_limit: wp.array(dtype=float),
    bond_friction: float,
    bond_moment_factor: float,
    block_world: wp.array(dtype=wp.int32),
    # state in
    world_active: wp.array(dtype=wp.int32),
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    block_velocity: wp.array(dtype=wp.vec3),
    block_angular_velocity: wp.array(dtype=wp.vec3),
    beam_intact_in: wp.array(dtype=wp.int32),
    beam_damage_in: wp.array(dtype=float),
    dt: float,
    # outputs
    beam_intact_out: wp.array(dtype=wp.int32),
    beam_damage_out: wp.array(dtype=float),
    sums: LoadSums,
    beam_energy_damping: wp.array(dtype=wp.float64),
):
    b = wp.tid()
    if beam_intact_in[b] == 0:
        beam_intact_out[b] = 0
        return
    ij = beam_blocks[b]
    i = ij[0]
    j = ij[1]
    world = block_world[i]
    if world_active[world] == 0:  # a stopped world stays as it is
        beam_intact_out[b] = 1
        return
    q_i = block_orientation[i]
    q_j = block_orientation[j]
    q_m = beam_kinematics_frame(q_i, q_j)
    q_m_inv = wp.quat_inverse(q_m)
    frame, c0 = beam_rest_frame_chord(beam_rest_rotation[b], beam_rest_length[b])
    du = block_displacement[j] - block_displacement[i]
    dfm = beam_deformation(frame, c0, q_m_inv, du, q_i, q_j)

    # deformation rates for damping (rigid-body part removed)
    w_i = block_angular_velocity[i]
    w_j = block_angular_velocity[j]
    w_m = 0.5 * (w_i + w_j)
    chord = c0 + du
    v_rel = block_velocity[j] - block_velocity[i] - wp.cross(w_m, chord)
    dd_loc = frame * wp.quat_rotate(q_m_inv, v_rel)
    dth_i_loc = frame * wp.quat_rotate(q_m_inv, w_i - w_m)
    dth_j_loc = frame * wp.quat_rotate(q_m_inv, w_j - w_m)

    L = beam_rest_length[b]
    ka = beam_axial_stiffness[b]
    kt = beam_torsion_stiffness[b]
    kb = beam_bending_stiffness[b]
    phi = beam_shear_factor[b]
    elastic = beam_local_loads(dfm.d, dfm.theta_i, dfm.theta_j, L, ka, kt, kb, phi)

    # strength check on the elastic loads
    stress = bond_stress(elastic, beam_area[b], L, bond_moment_factor)
    # Mohr-Coulomb: compression across the bond raises its shear strength (0: the shear strength alone)
    shear_strength = beam_shear_strength[b] + bond_friction * wp.max(-elastic.force_j[0] / beam_area[b], 0.0)
    limit = beam_softening_limit[b]
    damage = 0.0
    if limit <= 1.0:
        # brittle: breaks at the strength
        if stress[0] > beam_tensile_strength[b] or stress[1] > shear_strength:
            beam_intact_out[b] = 0
            beam_damage_out[b] = 1.0
            add_world_energy(sums, world, wp.float64(0.0), wp.float64(beam_elastic_energy(elastic, dfm)))
            return
    else:
        # softening: the damage follows the history maximum of the failure ratio
        damage = beam_damage_in[b]
        ratio = wp.max(stress[0] / beam_tensile_strength[b], stress[1] / shear_strength)
        if ratio >= limit:
            beam_intact_out[b] = 0
            beam_damage_out[b] = 1.0
            held = beam_elastic_energy(damaged_loads(elastic, dfm.d[0], damage), dfm)
            add_world_energy(sums, world, wp.float64(0.0), wp.float64(held))
            return
        if ratio > 1.0:
            grown = softening_damage(ratio, limit)
            if grown > damage:
                add_world_energy(sums, world, wp.float64(0.0), wp.float64((grown - damage) * damageable_energy(elastic, dfm)))
                damage = grown
                beam_damage_out[b] = damage
    beam_intact_out[b] = 1

    beta = beam_damping[b]
    rates = beam_local_loads(dd_loc, dth_i_loc, dth_j_loc, L, ka, kt, kb, phi)
    if damage > 0.0:
        elastic = damaged_loads(elastic, dfm.d[0], damage)
        rates = damaged_loads(rates, dfm.d[0], damage)
    if beta > 0.0:
        # dashpot power beta d_dot^T K d_dot (the element's damping loads times the deformation rates)
        power = beta * (wp.dot(rates.force_j, dd_loc) + wp.dot(rates.moment_i, dth_i_loc) + wp.dot(rates.moment_j, dth_j_loc))
        beam_energy_damping[b] = beam_energy_damping[b] + wp.float64(power * dt)
    # loads on the blocks are minus the element's resisting loads; back to world: x_world = R_m F^T x_loc
    frame_t = wp.transpose(frame)
    f_j = -wp.quat_rotate(q_m, frame_t * (elastic.force_j + beta * rates.force_j))
    m_i_w = -wp.quat_rotate(q_m, frame_t * (elastic.moment_i + beta * rates.moment_i))
    m_j_w = -wp.quat_rotate(q_m, frame_t * (elastic.moment_j + beta * rates.moment_j))
    # exact moment equilibrium about block i: M_i + M_j + c x F_j = 0
    residual = m_i_w + m_j_w + wp.cross(chord, f_j)
    m_i_w = m_i_w - 0.5 * residual
    m_j_w = m_j_w - 0.5 * residual

    add_block_load(sums, world, i, -f_j, m_i_w)
    add_block_load(sums, world, j, f_j, m_j_w)


@wp.kernel
def beam_measure_kernel(
    beam_blocks: wp.array(dtype=wp.vec2i),
    beam_rest_rotation: wp.array(dtype=wp.quat),
    beam_rest_length: wp.array(dtype=float),
    beam_area: wp.array(dtype=float),
    beam_axial_stiffness: wp.array(dtype=float),
    beam_torsion_stiffness: wp.array(dtype=float),
    beam_bending_stiffness: wp.array(dtype=float),
    beam_shear_factor: wp.array(dtype=float),
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    beam_intact: wp.array(dtype=wp.int32),
    beam_damage: wp.array(dtype=float),
    bond_moment_factor: float,
    energy: wp.array(dtype=wp.float64),
    beam_stress_out: wp.array(dtype=wp.vec2),
):
    """Write each beam's elastic energy ``0.5 d^T K d`` (J; zero once broken) into ``energy`` and its (tensile, shear) stress (Pa; zero once broken; :func:`bond_stress`, the moments counting
    ``bond_moment_factor`` times, as in the strength criterion). A damaged beam counts with its damaged
    loads (:func:`damaged_loads`): ``(1 - D) U_d`` plus the axial share it keeps while shortened, and
    the stress of the loads it carries."""
    b = wp.tid()
    if beam_intact[b] == 0:
        energy[b] = wp.float64(0.0)
        beam_stress_out[b] = wp.vec2(0.0)
        return
    ij = beam_blocks[b]
    q_i = block_orientation[ij[0]]
    q_j = block_orientation[ij[1]]
    q_m_inv = wp.quat_inverse(beam_kinematics_frame(q_i, q_j))
    du = block_displacement[ij[1]] - block_displacement[ij[0]]
    frame, c0 = beam_rest_frame_chord(beam_rest_rotation[b], beam_rest_length[b])
    dfm = beam_deformation(frame, c0, q_m_inv, du, q_i, q_j)
    loads = beam_local_loads(
        dfm.d,
        dfm.theta_i,
        dfm.theta_j,
        beam_rest_length[b],
        beam_axial_stiffness[b],
        beam_torsion_stiffness[b],
        beam_bending_stiffness[b],
        beam_shear_factor[b],
    )
    damage = beam_damage[b]
    if damage > 0.0:
        loads = damaged_loads(loads, dfm.d[0], damage)
    energy[b] = wp.float64(beam_elastic_energy(loads, dfm))
    beam_stress_out[b] = bond_stress(loads, beam_area[b], beam_rest_length[b], bond_moment_factor)


def launch_beam_forces(model, state_in, state_out, sums, dt: float = 0.0):
    """Add the beam loads to the block sums of ``sums`` (a :class:`granwarp.kernels.loads.LoadSums`)
    and the broken and softening beams' energy to its world sums, write ``state_out.beam_intact`` and
    ``state_out.beam_damage`` and book the dashpots' work of a step of ``dt`` (s; 0 books no dashpot
    work: a load evaluation only) into ``state_out.beam_energy_damping``."""
    if model.beam_count == 0:
        return
    launch(
        beam_forces_kernel,
        dim=model.beam_count,
        inputs=[
            model.beam_blocks,
            model.beam_rest_rotation,
            model.beam_rest_length,
            model.beam_area,
            model.beam_axial_stiffness,
            model.beam_torsion_stiffness,
            model.beam_bending_stiffness,
            model.beam_shear_factor,
            model.beam_damping,
            model.beam_tensile_strength,
            model.beam_shear_strength,
            model.beam_softening_limit,
            float(model.material.bond_friction),
            float(model.material.bond_moment_factor),
            model.block_world,
            state_in.world_active,
            state_in.block_displacement,
            state_in.block_orientation,
            state_in.block_velocity,
            state_in.block_angular_velocity,
            state_in.beam_intact,
            state_in.beam_damage,
            float(dt),
        ],
        outputs=[
            state_out.beam_intact,
            state_out.beam_damage,
            sums,
            state_out.beam_energy_damping,
        ],
        device=model.device,
    )


def launch_beam_measure(model, state, energy, stress):
    """Write the elastic energy (J) of each beam of ``state`` into ``energy`` ((B,) float64; zero for a
    broken beam, a damaged beam's as it holds it; the host sums it, in a fixed order) and write the (tensile, shear) stress of each beam into
    ``stress`` ((B,) vec2, Pa; of the loads a damaged beam carries)."""
    if model.beam_count == 0:
        return
    wp.launch(
        beam_measure_kernel,
        dim=model.beam_count,
        inputs=[
            model.beam_blocks,
            model.beam_rest_rotation,
            model.beam_rest_length,
            model.beam_area,
            model.beam_axial_stiffness,
            model.beam_torsion_stiffness,
            model.beam_bending_stiffness,
            model.beam_shear_factor,
            state.block_displacement,
            state.block_orientation,
            state.beam_intact,
            state.beam_damage,
            float(model.material.bond_moment_factor),
        ],
        outputs=[energy, stress],
        device=model.device,
    )
