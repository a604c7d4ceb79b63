"""One world of an ensemble model seen as a model of its own: views for the host-side readers.

An ensemble (:meth:`granwarp.ModelBuilder.begin_world`, the ``[ensemble]`` section) holds its
realisations as the worlds of one :class:`granwarp.Model`; their blocks, beams, grains, walls and
measuring points are contiguous ranges. :func:`world_model` and :func:`world_state` return a Model
and a State of world ``w`` alone, whose device arrays are views into the ensemble's (no copy for
the per-block, per-beam and per-wall data; the few index arrays that refer to other entities are
re-based once), so that the diagnostics, the recorder and the post-processing of a single run read
a world exactly as they read a run of its own: the same arrays, the same reductions, the same
numbers. Nothing here runs inside the step.
"""

from __future__ import annotations

import copy

import numpy as np
import warp as wp

from .model import Model, State

#: ``model.host`` entries per block, per beam, per grain and per wall (sliced by world); ``points``
#: and ``tets`` are re-based on the world's vertices
_HOST_BLOCK = ("block_rest_position", "block_rest_vertices", "block_volume", "block_mass", "block_inertia", "block_face_area", "block_grain", "block_world")
_HOST_BEAM = ("beam_blocks", "beam_area", "beam_rest_length", "beam_rest_frame", "beam_rest_midpoint", "beam_strength_factor", "beam_softening_limit")
_HOST_GRAIN = ("grain_center", "grain_velocity", "grain_angular_velocity", "grain_diameter")
_HOST_WALL = ("wall_point", "wall_normal")
_HOST_WORLD = ("world_block_start", "world_beam_start", "world_grain_start", "world_measure_start", "world_plate_wall", "world_base_wall")

#: device arrays of a Model per block, per beam, per wall, per measuring point
_BLOCK = ("block_rest_position", "block_volume", "block_mass", "block_inv_mass", "block_inv_inertia", "block_radius", "block_face_area")
_BEAM = (
    "beam_rest_rotation", "beam_rest_length", "beam_area", "beam_axial_stiffness", "beam_torsion_stiffness",
    "beam_bending_stiffness", "beam_shear_factor", "beam_damping", "beam_tensile_strength", "beam_shear_strength",
    "beam_softening_limit",
)
_WALL = ("wall_normal", "wall_friction", "wall_stiffness")
_MEASURE = ("measure_center", "measure_radius")

#: State arrays by what they are indexed by
_STATE_BLOCK = (
    "block_displacement", "block_orientation", "block_velocity", "block_angular_velocity", "block_angular_momentum",
    "block_force", "block_torque", "block_wall_slots", "block_energy_damping", "block_work_damping_reference",
    "block_energy_dashpot", "block_energy_contact_loss",
)
_STATE_BEAM = ("beam_intact", "beam_damage", "beam_energy_damping")
_STATE_WALL = ("wall_position", "wall_force", "wall_work")
_STATE_SLOT = ("wall_tangential", "wall_normal_spring", "wall_contact_work")
_STATE_WORLD = ("world_active", "energy_broken", "energy_friction", "plate_peak_force", "plate_work", "stop_step", "wall_slot_overflow")
#: every State array a world view takes (besides ``step_counter``, shared by all worlds)
STATE_VIEWED = _STATE_BLOCK + _STATE_BEAM + _STATE_WALL + _STATE_SLOT + _STATE_WORLD + ("measure_force",)


def _part(array, first: int, end: int):
    """``array[first:end]`` as a view (an empty array of its kind for an empty range, which Warp
    does not slice)."""
    if end > first:
        return array[first:end]
    return wp.zeros(0, dtype=array.dtype, device=array.device)


def _take_parts(source, target, groups):
    """Set on ``target`` the views ``source.name[first:end]`` for every ``(names, first, end)`` of ``groups``."""
    for names, first, end in groups:
        for name in names:
            setattr(target, name, _part(getattr(source, name), first, end))


def world_ranges(model: Model, w: int) -> dict:
    """Index ranges ``(first, end)`` of world ``w``'s blocks, beams, grains, walls and measuring points."""
    h = model.host
    if not 0 <= w < model.world_count:
        raise IndexError(f"world {w} of a model with {model.world_count} worlds")
    walls = model.world_wall_count
    return {
        "block": (int(h["world_block_start"][w]), int(h["world_block_start"][w + 1])),
        "beam": (int(h["world_beam_start"][w]), int(h["world_beam_start"][w + 1])),
        "grain": (int(h["world_grain_start"][w]), int(h["world_grain_start"][w + 1])),
        "wall": (w * walls, (w + 1) * walls),
        "measure": (int(h["world_measure_start"][w]), int(h["world_measure_start"][w + 1])),
    }


def world_model(model: Model, w: int) -> Model:
    """World ``w`` of ``model`` as a one-world :class:`granwarp.Model` (views; see the module)."""
    if model.world_count == 1:
        return model
    r = world_ranges(model, w)
    (b0, b1), (e0, e1), (g0, g1), (k0, k1), (m0, m1) = r["block"], r["beam"], r["grain"], r["wall"], r["measure"]
    dev = model.device
    view = copy.copy(model)
    view.block_count, view.beam_count, view.grain_count = b1 - b0, e1 - e0, g1 - g0
    view.wall_count, view.measure_count, view.world_count = k1 - k0, m1 - m0, 1
    _take_parts(model, view, [(_BLOCK, b0, b1), (("block_rest_vertices",), 4 * b0, 4 * b1), (_BEAM, e0, e1), (_WALL, k0, k1), (_MEASURE, m0, m1)])
    h = model.host
    grain = h["block_grain"][b0:b1] - g0
    beams = np.asarray(h["beam_blocks"][e0:e1], dtype=np.int64) - b0
    root = model.block_grain_root.numpy()[b0:b1] - b0

    def arr(a, dtype):
        return wp.array(np.ascontiguousarray(a), dtype=dtype, device=dev)

    view.block_grain = arr(grain.astype(np.int32), wp.int32)
    view.block_grain_root = arr(root.astype(np.int32), wp.int32)
    view.beam_blocks = arr(beams.astype(np.int32), wp.vec2i)
    view.block_world = arr(np.zeros(b1 - b0, np.int32), wp.int32)
    view.wall_world = arr(np.zeros(k1 - k0, np.int32), wp.int32)
    view.measure_world = arr(np.zeros(m1 - m0, np.int32), wp.int32)
    view.measure_wall = arr((model.measure_wall.numpy()[m0:m1] - k0).astype(np.int32), wp.int32)
    plate, base = int(h["world_plate_wall"][w]), int(h["world_base_wall"][w])
    view.plate_wall = plate - k0 if plate >= 0 else -1
    view.base_wall = base - k0 if base >= 0 else -1
    view.world_plate_wall = arr(np.array([view.plate_wall], np.int32), wp.int32)
    view.world_base_wall = arr(np.array([view.base_wall], np.int32), wp.int32)
    kn = model.world_contact_normal_stiffness.numpy()[w : w + 1]
    ks = model.world_contact_shear_stiffness.numpy()[w : w + 1]
    view.world_contact_normal_stiffness = arr(kn, float)
    view.world_contact_shear_stiffness = arr(ks, float)
    view.contact_normal_stiffness, view.contact_shear_stiffness = float(kn[0]), float(ks[0])
    view.wall_names = list(model.wall_names[k0:k1])
    view.measure_names = list(model.measure_names[m0:m1])
    tets = np.asarray(h["tets"][b0:b1], dtype=np.int64)
    p0, p1 = (int(tets.min()), int(tets.max()) + 1) if len(tets) else (0, 0)
    host = dict(h)
    for name in _HOST_BLOCK:
        host[name] = h[name][b0:b1]
    for name in _HOST_BEAM:
        host[name] = h[name][e0:e1]
    for name in _HOST_GRAIN:
        host[name] = h[name][g0:g1]
    for name in _HOST_WALL:
        host[name] = h[name][k0:k1]
    host.update(points=h["points"][p0:p1], tets=tets - p0, block_grain=grain, beam_blocks=beams, block_world=np.zeros(b1 - b0, np.int32))
    host.update(world_block_start=np.array([0, b1 - b0]), world_beam_start=np.array([0, e1 - e0]), world_grain_start=np.array([0, g1 - g0]),
                world_measure_start=np.array([0, m1 - m0]), world_plate_wall=np.array([view.plate_wall]), world_base_wall=np.array([view.base_wall]),
                world_contact_normal_stiffness=h["world_contact_normal_stiffness"][w : w + 1])
    view.host = host
    return view


def world_state(model: Model, state: State, w: int) -> State:
    """World ``w``'s part of an ensemble ``state`` as a State of :func:`world_model` (views: it reads and
    writes the ensemble's arrays)."""
    if model.world_count == 1:
        return state
    r = world_ranges(model, w)
    (b0, b1), (e0, e1), (k0, k1) = r["block"], r["beam"], r["wall"]
    m0, m1 = r["measure"]
    slots = model.wall_slot_count
    view = State.__new__(State)
    _take_parts(state, view, [(_STATE_BLOCK, b0, b1), (_STATE_BEAM, e0, e1), (_STATE_WALL, k0, k1),
                              (_STATE_SLOT, b0 * slots, b1 * slots), (_STATE_WORLD, w, w + 1), (("measure_force",), m0, m1)])
    view.step_counter = state.step_counter
    return view


class WorldContacts:
    """The block-block contacts of one world of an ensemble's :class:`granwarp.Contacts` (what the
    recorder reads of them: statistics, held energy, the broad phase's skin)."""

    def __init__(self, contacts, world: int):
        self.contacts = contacts
        self.world = world
        self.broad = contacts.broad

    def read_stats(self):
        """``(active contacts, deepest overlap in m)`` of the world's last step."""
        return self.contacts.read_stats(self.world)

    def held_energy(self) -> float:
        """Energy (J) the springs of the world's touching block pairs hold."""
        return self.contacts.held_energy(self.world)
