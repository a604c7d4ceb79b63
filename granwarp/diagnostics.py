"""Host-side diagnostics of a state: energies, the energy budget, damage and overlaps.

Every function reads the device arrays once (``.numpy()``) and reduces them in float64; they run
between chunks of steps (history rows, the summary), never inside the step.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .geometry import block_world_vertices as world_vertices
from .kernels.beam import launch_beam_measure


def block_world_vertices(model, u, q):
    """World vertices (N,4,3) float64 of the blocks for displacements ``u`` and orientations ``q``."""
    return world_vertices(model.host["block_rest_position"], model.host["block_rest_vertices"], u, q)


def diagnostics(model, state, contacts=None) -> dict:
    """Host-side scalar diagnostics of a state (float64): energies and mass-weighted means.

    The kinetic energy is the physical one (``0.5 m v^2 + 0.5 w.L`` divided back by the mass scaling
    for the rotational part, since ``L`` carries the scaled inertia); ``kinetic_energy_inertial`` is
    the one the integrated dynamics has (``0.5 S m v^2 + 0.5 w.L``, S = mass scaling), the one the
    energy budget balances. The booked channels (J, sums of the device's per-block, per-beam and
    per-wall bins): ``energy_damping`` (Cundall local damping, about the rig's reference field) and
    ``work_damping_reference`` (the local damping force's work along that field: it holds the blocks
    to the field, so it moves with it; any sign, 0 without a plate rig), ``energy_beam_damping`` (beam
    dashpots), ``energy_dashpot`` (contact dashpots), ``energy_friction``, ``energy_broken``,
    ``energy_contact_elastic`` (what the springs of the touching contacts hold: the work done on them
    since each closed; block pairs only when ``contacts``, the run's
    :class:`granwarp.contacts.Contacts`, is given) and ``energy_contact_nonconservative`` (the work
    left in contacts when they opened: the contact law's area depends on the pose, so it is not the
    gradient of a potential; negative when it gave back more than it took); ``work_plate`` (the
    plate's work on the blocks, 0 without a plate) and ``work_walls`` (all walls', the plate's
    included)."""
    h = model.host
    u = state.block_displacement.numpy().astype(np.float64)
    v = state.block_velocity.numpy().astype(np.float64)
    w = state.block_angular_velocity.numpy().astype(np.float64)
    momentum = state.block_angular_momentum.numpy().astype(np.float64)
    m = h["block_mass"]
    scaling = model.mass_scaling
    translation = 0.5 * np.sum(m * np.einsum("ni,ni->n", v, v))
    rotation = 0.5 * np.sum(np.einsum("ni,ni->n", w, momentum))
    ke = translation + rotation / scaling
    total = m.sum()
    x = h["block_rest_position"] + u
    intact = state.beam_intact.numpy()
    energy, _ = beam_measures(model, state)
    wall_work = state.wall_work.numpy()
    out = {
        "kinetic_energy": float(ke),
        "kinetic_energy_inertial": float(scaling * translation + rotation),
        "broken_beams": int(model.beam_count - intact.sum()),
        "beam_energy": energy,
        "energy_broken": float(state.energy_broken.numpy()[0]),
        "energy_friction": float(state.energy_friction.numpy()[0]),
        "energy_damping": float(state.block_energy_damping.numpy().sum()),
        "work_damping_reference": float(state.block_work_damping_reference.numpy().sum()),
        "energy_beam_damping": float(state.beam_energy_damping.numpy().sum()),
        "energy_dashpot": float(state.block_energy_dashpot.numpy().sum()),
        "energy_contact_elastic": float(state.wall_contact_work.numpy().sum()) + (contacts.held_energy() if contacts is not None else 0.0),
        "energy_contact_nonconservative": float(state.block_energy_contact_loss.numpy().sum()),
        "work_plate": float(wall_work[model.plate_wall]) if model.plate_wall >= 0 else 0.0,
        "work_walls": float(wall_work.sum()),
    }
    for k, axis in enumerate("xyz"):
        out[f"center_{axis}"] = float(np.sum(m * x[:, k]) / total)
        out[f"velocity_{axis}"] = float(np.sum(m * v[:, k]) / total)
        out[f"angular_velocity_{axis}"] = float(np.sum(m * w[:, k]) / total)
    return out


#: the stored and dissipated terms of the energy budget (keys of :func:`diagnostics`)
BUDGET_TERMS = (
    "kinetic_energy_inertial",
    "beam_energy",
    "energy_contact_elastic",
    "energy_contact_nonconservative",
    "energy_damping",
    "energy_beam_damping",
    "energy_dashpot",
    "energy_friction",
    "energy_broken",
)


def _gravity_power_terms(model, state):
    """``sum m g . u`` and ``sum m g . v`` (float64) with the physical masses gravity acts on."""
    h = model.host
    g = np.asarray(h.get("gravity", (0.0, 0.0, 0.0)), dtype=np.float64).reshape(3)
    mg = h["block_mass"][:, None] * g[None, :]
    u = state.block_displacement.numpy().astype(np.float64)
    v = state.block_velocity.numpy().astype(np.float64)
    return float(np.sum(mg * u)), float(np.sum(mg * v))


def energy_reference(model, state, dt: float, contacts=None) -> dict:
    """What the energy budget of a run needs from its start ``state`` (J): ``kinetic`` (inertial
    kinetic energy), ``beam`` (beam elastic energy) and ``gravity_offset`` (``sum m g . v0 dt / 2``,
    see :func:`energy_budget`)."""
    d = diagnostics(model, state, contacts)
    gu, gv = _gravity_power_terms(model, state)
    return {"kinetic": d["kinetic_energy_inertial"], "beam": d["beam_energy"], "gravity_offset": 0.5 * gv * dt - gu}


def energy_budget(model, state, dt: float, reference: dict, diag: dict | None = None, contacts=None) -> dict:
    """Energy budget of ``state`` since the start state ``reference`` (:func:`energy_reference`).

    Returns (J) ``work_gravity`` and the relative ``energy_balance_error`` =
    ``(E0 + W - sum(BUDGET_TERMS)) / (|E0| + |work_walls| + |work_gravity| + |work_damping_reference|)``
    with the work put in ``W = work_walls + work_gravity + work_damping_reference`` and ``E0`` the
    start's kinetic plus beam energy: positive when energy went in that no channel booked, negative
    when energy came out of nowhere (NaN while nothing went in).

    Gravity's work is ``sum m g . (u - (v - v0) dt / 2)`` with the physical masses ``m`` gravity acts
    on (mass scaling enlarges only the inertia, so the kinetic term is the inertial one): symplectic
    Euler's velocity ``v`` belongs half a step before the positions, and at the matching position
    ``u - v dt / 2`` the work equals the kinetic energy a free fall gains to round-off (the plain
    ``m g . u`` is ahead by ``m g^2 t dt / 2``)."""
    d = diagnostics(model, state, contacts) if diag is None else diag
    gu, gv = _gravity_power_terms(model, state)
    work_gravity = gu - 0.5 * gv * dt + reference["gravity_offset"]
    start = reference["kinetic"] + reference["beam"]
    accounted = sum(d[k] for k in BUDGET_TERMS)
    works = (d["work_walls"], work_gravity, d["work_damping_reference"])
    scale = abs(start) + sum(abs(x) for x in works)
    entered = start + sum(works)
    error = (entered - accounted) / scale if scale > 0.0 else float("nan")
    return {"work_gravity": work_gravity, "energy_balance_error": error}


def wall_overlap(model, state) -> float:
    """Deepest penetration (m) of any block vertex into any wall plane of a state (0 when none)."""
    if model.wall_count == 0:
        return 0.0
    verts = block_world_vertices(model, state.block_displacement.numpy(), state.block_orientation.numpy()).reshape(-1, 3)
    points = state.wall_position.numpy().astype(np.float64)
    normals = model.host["wall_normal"]
    signed = np.einsum("vk,wk->vw", verts, normals) - np.einsum("wk,wk->w", points, normals)[None, :]
    return float(max(0.0, -signed.min()))


def beam_measures(model, state):
    """Elastic energy of the intact beams (J) and (B,2) numpy (tensile, shear) stress per beam (Pa)."""
    energy = wp.zeros(model.beam_count, dtype=wp.float64, device=model.device)
    stress = wp.zeros(model.beam_count, dtype=wp.vec2, device=model.device)
    launch_beam_measure(model, state, energy, stress)
    return math.fsum(energy.numpy()), stress.numpy()


def block_damage(model, beam_intact) -> np.ndarray:
    """(N,) float32: the fraction of each block's beams that are broken (0 for a block without beams)."""
    bb = np.asarray(model.host["beam_blocks"], dtype=np.int64).reshape(-1, 2)
    n = model.block_count
    beams = np.bincount(bb.ravel(), minlength=n)
    broken = np.bincount(bb[np.asarray(beam_intact) == 0].ravel(), minlength=n)
    return (broken / np.maximum(beams, 1)).astype(np.float32)


def broken_fraction_by_height(model, beam_intact) -> dict:
    """Broken fraction of the beams whose rest midpoint lies in the bottom, middle, top third of the bed."""
    h = model.host
    z = h["points"][:, 2]
    lo, hi = z.min(), z.max()
    mid = h["beam_rest_midpoint"][:, 2]
    band = np.clip(((mid - lo) / max(hi - lo, 1e-300) * 3).astype(int), 0, 2)
    broken = beam_intact == 0
    out = {}
    for k, name in enumerate(("bottom", "middle", "top")):
        sel = band == k
        out[name] = float(broken[sel].mean()) if sel.any() else 0.0
    return out
