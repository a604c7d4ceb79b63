"""Load sums of a step, in fixed point: their reset (the first stage), the adds, and the readout into the State.

Many threads add into one sum: the beams and contacts of a block into its force and torque, the
blocks on a wall into its force, every contact of a world into its friction energy. Float atomics add
in the order the threads arrive, which on a GPU varies from run to run, and float addition is not
associative: two runs of one config would part after a few steps. Every such sum is therefore taken
in 64-bit integers, a count of a small unit of its quantity (:class:`FixedUnits`): integer addition
is associative, so a sum is the same bit for bit whatever the order of its terms, on every device.

Each term is rounded to the nearest count of its unit, ``round(x / unit)``; the units come from
bounds of each world of the model (:func:`fixed_units`; per world, so that a world of an ensemble
sums as the single run of its seed does): a block's force term is bounded by ``F_max``, the
largest of ``kn d^3`` (a contact pressed a block size ``d`` deep) and ``E_beam d^2`` (a beam at
strain 1), both far beyond any load a block carries, and the force unit is the power of two just
below ``F_max / 2^55`` (9.3e-10 N for 5 mm concrete tets, 3.7e-9 N for 10 mm: finer than float32's rounding
of any load above 0.008 N and 0.03 N). Wall and measuring-point forces sum many blocks' terms in a unit
2^7 times coarser (1.2e-7 N at 5 mm); an energy is a fine sum (1.7e-18 J at 5 mm) and a coarse one
for its large terms (:func:`to_fixed_energy`). A term past
:data:`TERM_LIMIT` counts (8 ``F_max``, or not finite) is not added; it sets its world's ``overflow`` instead,
and the readout then writes NaN loads (blocks, walls, measuring points) in that world, as a float sum
would have carried the NaN. The readout turns
each sum back into float32 (loads) or adds it to the float64 accumulators of the State (energies).

A stopped world's loads (``block_force``, ``block_torque``, ``wall_force``, ``measure_force``) keep
the values of its last step, so that its state reads as it was when it stopped (``State.world_active``).
"""

import math

import numpy as np
import warp as wp

from .launching import launch

wp.set_module_options({"enable_backward": False})

vec2l = wp.types.vector(2, dtype=wp.int64)
vec3l = wp.types.vector(3, dtype=wp.int64)
vec4l = wp.types.vector(4, dtype=wp.int64)
vec6l = wp.types.vector(6, dtype=wp.int64)

#: counts of a quantity's bound (its unit is the bound over this)
BOUND_COUNTS = 2.0**55
#: the largest term (counts) a sum takes: 8 bounds; 2^63 / 2^58 = 32 such terms fit in one int64
TERM_LIMIT = 2.0**58
#: counts of the fragment sums' bounds (the totals over a whole world: no sum exceeds them, and a
#: term, at most the total, stays a factor 2 inside :data:`TERM_LIMIT`)
TOTAL_COUNTS = 2.0**57
#: speed (m/s) above which a block's momentum term overflows: the fragment sums' bound
SPEED_BOUND = 1.0e4
#: an energy is two sums: the fine unit is its bound over 2^78 (a step's dashpot work of 10^-12 J is
#: 10^6 counts in 5 mm concrete), and a term of 2^40 fine counts or more goes to the coarse sum, whose
#: unit is 2^20 fine ones (2^-20 of the term or better); the coarse sum takes terms up to the bound
ENERGY_FINE_COUNTS = 2.0**78
ENERGY_SPLIT = 2.0**40
ENERGY_COARSE_RATIO = 2.0**20


@wp.struct
class FixedUnits:
    """The unit (one count) of each fixed-point sum, and its inverse (counts per SI unit)."""

    force: wp.float64  # N (block force, wall force, measuring-point force)
    torque: wp.float64  # N m
    energy: wp.float64  # J: the fine unit of the energies (blocks, worlds, fragments)
    energy_coarse: wp.float64  # J: their coarse unit
    wall_force: wp.float64  # N (sums over a wall's blocks: a coarser unit)
    mass: wp.float64  # kg (fragment sums)
    moment: wp.float64  # kg m
    momentum: wp.float64  # kg m/s
    angular_momentum: wp.float64  # kg m^2/s
    inertia: wp.float64  # kg m^2
    force_scale: wp.float64
    torque_scale: wp.float64
    energy_scale: wp.float64
    energy_coarse_scale: wp.float64
    wall_force_scale: wp.float64
    mass_scale: wp.float64
    moment_scale: wp.float64
    momentum_scale: wp.float64
    angular_momentum_scale: wp.float64
    inertia_scale: wp.float64


@wp.struct
class LoadSums:
    """The step's sums (counts of ``units``), zeroed by the reset stage where the world steps:
    ``block_force`` (N,) vec3l, ``block_torque`` (N,) vec3l, ``block_energy`` (N,) vec4l (the
    normal dashpots' work, the work left in opened contacts; each fine and coarse, :func:`to_fixed_energy`),
    ``wall_force`` (W,) vec3l, ``measure_force`` (P,) int64, ``world_energy`` (M,) vec4l (Coulomb
    slip, broken and softening beams; each fine and coarse); ``overflow`` (M,) int32: 1 once a term of the world was out of range (kept: a blown-up world stays NaN); ``units``
    (M,) :class:`FixedUnits`: each world's units."""

    block_force: wp.array(dtype=vec3l)
    block_torque: wp.array(dtype=vec3l)
    block_energy: wp.array(dtype=vec4l)
    wall_force: wp.array(dtype=vec3l)
    measure_force: wp.array(dtype=wp.int64)
    world_energy: wp.array(dtype=vec4l)
    overflow: wp.array(dtype=wp.int32)
    units: wp.array(dtype=FixedUnits)


def fixed_units(model) -> list:
    """The fixed-point units (a :class:`FixedUnits` per world) of ``model``'s sums, from bounds of each
    world's blocks, beams and contacts (see the module docstring): a world gets the units of the
    single run of its scene."""
    h = model.host
    verts = np.asarray(h["block_rest_vertices"], dtype=np.float64).reshape(-1, 4, 3)
    radius = np.linalg.norm(verts, axis=2).max(axis=1)
    kn = h["world_contact_normal_stiffness"]
    wall_kn = model.wall_stiffness.numpy().astype(np.float64).reshape(model.world_count, -1) if model.wall_count else np.zeros((model.world_count, 0))
    e_beam = np.zeros(0)
    if model.beam_count:
        e_beam = model.beam_axial_stiffness.numpy().astype(np.float64) * h["beam_rest_length"] / h["beam_area"]
    mass = np.asarray(h["block_mass"], dtype=np.float64) * float(model.mass_scaling)
    diameter = np.asarray(h["grain_diameter"], dtype=np.float64)
    blocks, beams, grains = h["world_block_start"], h["world_beam_start"], h["world_grain_start"]
    bounds = zip(blocks[:-1], blocks[1:], beams[:-1], beams[1:], grains[:-1], grains[1:])
    return [
        _world_units(radius[b0:b1], e_beam[e0:e1], mass[b0:b1], diameter[g0:g1], max([kn[w], *wall_kn[w]]))
        for w, (b0, b1, e0, e1, g0, g1) in enumerate(bounds)
    ]


def _world_units(radius, e_beam, mass, diameter, kn) -> FixedUnits:
    """The units of one world: ``radius`` (its blocks' largest centroid-vertex distances, m),
    ``e_beam`` (its beams' Young's moduli E A L / (A L), Pa), ``mass`` (its blocks' inertial
    masses, kg), ``diameter`` (its grains', m), ``kn`` (the stiffest contact, Pa/m)."""
    d = 2.0 * float(radius.max()) if radius.size else 1.0e-3
    force = max(kn * d**3, float(e_beam.max()) * d**2 if e_beam.size else 0.0, 1.0e-20)
    mass = max(float(mass.sum()), 1.0e-20)
    length = 2.0 * float(diameter.max() if diameter.size else 0.0) + d
    u = FixedUnits()
    values = {
        "force": force / BOUND_COUNTS,
        "torque": force * d / BOUND_COUNTS,
        "energy": force * d / ENERGY_FINE_COUNTS,
        "energy_coarse": force * d * ENERGY_COARSE_RATIO / ENERGY_FINE_COUNTS,
        "wall_force": force * 2.0**7 / BOUND_COUNTS,
        "mass": mass / TOTAL_COUNTS,
        "moment": mass * length / TOTAL_COUNTS,
        "momentum": mass * SPEED_BOUND / TOTAL_COUNTS,
        "angular_momentum": 2.0 * mass * length * SPEED_BOUND / TOTAL_COUNTS,
        "inertia": 2.0 * mass * length**2 / TOTAL_COUNTS,
    }
    for name, value in values.items():
        # a power of two: the scaling is exact, and bounds that differ in their last bits (a world's
        # mesh rotated, placed elsewhere) give the same unit
        unit = 2.0 ** math.floor(math.log2(value))
        setattr(u, name, unit)
        setattr(u, name + "_scale", 1.0 / unit)
    return u


def make_load_sums(model) -> LoadSums:
    """Zeroed sums for ``model`` (80 B per block, 24 B per wall, 8 B per measuring point, 32 B and its units per world)."""
    dev = model.device
    s = LoadSums()
    s.block_force = wp.zeros(model.block_count, dtype=vec3l, device=dev)
    s.block_torque = wp.zeros(model.block_count, dtype=vec3l, device=dev)
    s.block_energy = wp.zeros(model.block_count, dtype=vec4l, device=dev)
    s.wall_force = wp.zeros(model.wall_count, dtype=vec3l, device=dev)
    s.measure_force = wp.zeros(model.measure_count, dtype=wp.int64, device=dev)
    s.world_energy = wp.zeros(model.world_count, dtype=vec4l, device=dev)
    s.overflow = wp.zeros(model.world_count, dtype=wp.int32, device=dev)
    s.units = wp.array(fixed_units(model), dtype=FixedUnits, device=dev)
    return s


@wp.func
def to_fixed(x: wp.float64, scale: wp.float64, overflow: wp.array(dtype=wp.int32), w: int) -> wp.int64:
    """``x`` in counts (``scale``: counts per unit of ``x``), rounded to the nearest; 0 and world
    ``w``'s overflow flag for a term past :data:`TERM_LIMIT` or not finite."""
    y = x * scale
    if not (wp.abs(y) <= wp.float64(TERM_LIMIT)):
        overflow[w] = 1
        return wp.int64(0)
    return wp.int64(wp.round(y))


@wp.func
def to_fixed3(v: wp.vec3, scale: wp.float64, overflow: wp.array(dtype=wp.int32), w: int) -> vec3l:
    """:func:`to_fixed` of each component of ``v``."""
    return vec3l(
        to_fixed(wp.float64(v[0]), scale, overflow, w), to_fixed(wp.float64(v[1]), scale, overflow, w), to_fixed(wp.float64(v[2]), scale, overflow, w)
    )


@wp.func
def to_fixed_energy(x: wp.float64, u: FixedUnits, overflow: wp.array(dtype=wp.int32), w: int) -> vec2l:
    """An energy term ``x`` (J) as (fine, coarse) counts: fine below :data:`ENERGY_SPLIT` fine counts,
    else coarse (the overflow flag past the coarse sum's range or not finite)."""
    y = x * u.energy_scale
    if wp.abs(y) < wp.float64(ENERGY_SPLIT):
        return vec2l(wp.int64(wp.round(y)), wp.int64(0))
    return vec2l(wp.int64(0), to_fixed(x, u.energy_coarse_scale, overflow, w))


@wp.func
def from_fixed_energy(fine: wp.int64, coarse: wp.int64, u: FixedUnits) -> wp.float64:
    """A (fine, coarse) energy sum back in J."""
    return wp.float64(fine) * u.energy + wp.float64(coarse) * u.energy_coarse


@wp.func
def add_block_load(sums: LoadSums, w: int, i: int, force: wp.vec3, torque: wp.vec3):
    """Add ``force`` (N) and ``torque`` (N m) to block ``i``'s sums (``w``: its world)."""
    u = sums.units[w]
    wp.atomic_add(sums.block_force, i, to_fixed3(force, u.force_scale, sums.overflow, w))
    wp.atomic_add(sums.block_torque, i, to_fixed3(torque, u.torque_scale, sums.overflow, w))


@wp.func
def add_wall_force(sums: LoadSums, w: int, k: int, force: wp.vec3):
    """Add ``force`` (N) to wall ``k``'s sum (``w``: its world)."""
    wp.atomic_add(sums.wall_force, k, to_fixed3(force, sums.units[w].wall_force_scale, sums.overflow, w))


@wp.func
def add_measure_force(sums: LoadSums, w: int, m: int, force: float):
    """Add ``force`` (N) to measuring point ``m``'s sum (``w``: its world)."""
    wp.atomic_add(sums.measure_force, m, to_fixed(wp.float64(force), sums.units[w].wall_force_scale, sums.overflow, w))


@wp.func
def add_block_energy(sums: LoadSums, w: int, i: int, dashpot: wp.float64, contact_loss: wp.float64):
    """Add the dashpot work and the contact loss (J) to block ``i``'s bins (``w``: its world)."""
    u = sums.units[w]
    a = to_fixed_energy(dashpot, u, sums.overflow, w)
    b = to_fixed_energy(contact_loss, u, sums.overflow, w)
    wp.atomic_add(sums.block_energy, i, vec4l(a[0], a[1], b[0], b[1]))


@wp.func
def add_world_energy(sums: LoadSums, w: int, friction: wp.float64, broken: wp.float64):
    """Add the friction and the broken or softening beams' energy (J) to world ``w``'s sums."""
    u = sums.units[w]
    a = to_fixed_energy(friction, u, sums.overflow, w)
    b = to_fixed_energy(broken, u, sums.overflow, w)
    wp.atomic_add(sums.world_energy, w, vec4l(a[0], a[1], b[0], b[1]))


@wp.func
def from_fixed3(v: vec3l, unit: wp.float64) -> wp.vec3:
    """A vec3l sum back in float32 (``unit``: the value of one count)."""
    return wp.vec3(float(wp.float64(v[0]) * unit), float(wp.float64(v[1]) * unit), float(wp.float64(v[2]) * unit))


@wp.kernel
def reset_loads_kernel(
    # model
    block_world: wp.array(dtype=wp.int32),
    wall_world: wp.array(dtype=wp.int32),
    measure_world: wp.array(dtype=wp.int32),
    block_count: int,
    wall_count: int,
    measure_count: int,
    world_count: int,
    # state in
    world_active: wp.array(dtype=wp.int32),
    # outputs
    sums: LoadSums,
):
    """Thread ``t`` zeroes the sums of block ``t``, wall ``t``, measuring point ``t`` and world ``t``,
    each where its world is active."""
    t = wp.tid()
    if t < block_count:
        if world_active[block_world[t]] != 0:
            sums.block_force[t] = vec3l()
            sums.block_torque[t] = vec3l()
            sums.block_energy[t] = vec4l()
    if t < wall_count:
        if world_active[wall_world[t]] != 0:
            sums.wall_force[t] = vec3l()
    if t < measure_count:
        if world_active[measure_world[t]] != 0:
            sums.measure_force[t] = wp.int64(0)
    if t < world_count:
        if world_active[t] != 0:
            sums.world_energy[t] = vec4l()


@wp.kernel
def read_loads_kernel(
    # model
    block_world: wp.array(dtype=wp.int32),
    wall_world: wp.array(dtype=wp.int32),
    measure_world: wp.array(dtype=wp.int32),
    block_count: int,
    wall_count: int,
    measure_count: int,
    world_count: int,
    # state in
    world_active: wp.array(dtype=wp.int32),
    sums: LoadSums,
    # outputs
    block_force: wp.array(dtype=wp.vec3),
    block_torque: wp.array(dtype=wp.vec3),
    wall_force: wp.array(dtype=wp.vec3),
    measure_force: wp.array(dtype=float),
    block_energy_dashpot: wp.array(dtype=wp.float64),
    block_energy_contact_loss: wp.array(dtype=wp.float64),
    energy_friction: wp.array(dtype=wp.float64),
    energy_broken: wp.array(dtype=wp.float64),
):
    """Thread ``t`` writes the loads of block, wall and measuring point ``t`` from their sums and adds
    the energies of block and world ``t`` to the State's accumulators, where the world is active
    (NaN loads once the world's ``sums.overflow`` is set)."""
    t = wp.tid()
    if t < block_count:
        w = block_world[t]
        if world_active[w] != 0:
            u = sums.units[w]
            if sums.overflow[w] != 0:
                block_force[t] = wp.vec3(wp.nan)
                block_torque[t] = wp.vec3(wp.nan)
            else:
                block_force[t] = from_fixed3(sums.block_force[t], u.force)
                block_torque[t] = from_fixed3(sums.block_torque[t], u.torque)
            e = sums.block_energy[t]
            if e[0] != wp.int64(0) or e[1] != wp.int64(0):
                block_energy_dashpot[t] = block_energy_dashpot[t] + from_fixed_energy(e[0], e[1], u)
            if e[2] != wp.int64(0) or e[3] != wp.int64(0):
                block_energy_contact_loss[t] = block_energy_contact_loss[t] + from_fixed_energy(e[2], e[3], u)
    if t < wall_count:
        w = wall_world[t]
        if world_active[w] != 0:
            wall_force[t] = from_fixed3(sums.wall_force[t], sums.units[w].wall_force)
            if sums.overflow[w] != 0:
                wall_force[t] = wp.vec3(wp.nan)
    if t < measure_count:
        w = measure_world[t]
        if world_active[w] != 0:
            measure_force[t] = float(wp.float64(sums.measure_force[t]) * sums.units[w].wall_force)
            if sums.overflow[w] != 0:
                measure_force[t] = wp.nan
    if t < world_count:
        if world_active[t] != 0:
            e = sums.world_energy[t]
            u = sums.units[t]
            if e[0] != wp.int64(0) or e[1] != wp.int64(0):
                energy_friction[t] = energy_friction[t] + from_fixed_energy(e[0], e[1], u)
            if e[2] != wp.int64(0) or e[3] != wp.int64(0):
                energy_broken[t] = energy_broken[t] + from_fixed_energy(e[2], e[3], u)


def _dims(model):
    return max(model.block_count, model.wall_count, model.measure_count, model.world_count)


def _model_inputs(model):
    return [model.block_world, model.wall_world, model.measure_world, model.block_count, model.wall_count, model.measure_count, model.world_count]


def launch_reset_loads(model, state, sums):
    """Zero the step's load sums ``sums`` (a :class:`LoadSums`) in every world of ``state`` that still steps."""
    launch(reset_loads_kernel, dim=_dims(model), inputs=[*_model_inputs(model), state.world_active], outputs=[sums], device=model.device)


def launch_read_loads(model, state_in, state_out, sums):
    """Write the step's loads from ``sums`` into ``state_in.block_force/torque``, ``wall_force`` and
    ``measure_force``, and add its energies to ``state_out``'s dashpot, contact-loss, friction and
    broken-beam accumulators, in every world that still steps."""
    launch(
        read_loads_kernel,
        dim=_dims(model),
        inputs=[*_model_inputs(model), state_in.world_active, sums],
        outputs=[
            state_in.block_force,
            state_in.block_torque,
            state_in.wall_force,
            state_in.measure_force,
            state_out.block_energy_dashpot,
            state_out.block_energy_contact_loss,
            state_out.energy_friction,
            state_out.energy_broken,
        ],
        device=model.device,
    )
