"""A run from a resolved configuration: build the scene, step it, write the outputs.

Python API::

    import granwarp as gw
    cfg = gw.load_config("examples/drop_20cm.toml", overrides=["simulation.duration=2e-4"])
    sim = gw.Simulation(cfg, out_dir="out/drop")
    result = sim.run()
    print(result.summary["broken_beams"], result.summary["tet_steps_per_second"])
    history = gw.read_history(result.out_dir / "history.csv")

A run writes ``DIR/checkpoint.npz`` at its end, every ``output.checkpoint_interval`` (simulated
time) and every ``output.checkpoint_wall_interval`` (wall-clock time, default 10 minutes);
:func:`granwarp.checkpoint.resume_simulation` continues it exactly. Setting
:attr:`Simulation.stop_requested` (the CLI's SIGINT/SIGTERM handler does) stops a run at the end of
its current chunk of steps, with a checkpoint.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from . import config as config_mod
from .builder import ModelBuilder, initial_block_velocities
from .calibration.cache import resolve_material
from .errors import ConfigError
from .fpu import flush_subnormals
from .geometry import block_world_vertices as world_vertices
from .mesh import instance_grains, load_mesh, mesh_sphere, random_quaternions
from .output import (
    HistoryWriter,
    atomic_write_text,
    have_matplotlib,
    write_frame,
    write_json,
    write_pvd,
)
from .progress import Progress
from .reports import plot_load_displacement
from .scene_checks import GrainShape, check_block_budget, check_scene
from .solver import Solver
from .version import __version__

HISTORY_COLUMNS = [
    "time",
    "step",
    "kinetic_energy",
    "broken_beams",
    "center_x",
    "center_y",
    "center_z",
    "velocity_x",
    "velocity_y",
    "velocity_z",
    "angular_velocity_x",
    "angular_velocity_y",
    "angular_velocity_z",
    "beam_energy",
    "energy_broken",
    "energy_friction",
    "contacts",
    "max_overlap",
    "kinetic_energy_inertial",
    "energy_damping",
    "energy_beam_damping",
    "energy_dashpot",
    "energy_contact_elastic",
    "energy_contact_nonconservative",
    "work_plate",
    "work_walls",
    "work_gravity",
    "work_damping_reference",
    "energy_balance_error",
]


@dataclass
class RunResult:
    """What a finished run leaves: the output folder and the summary dict (also in summary.json)."""

    out_dir: Path | None
    summary: dict
    #: True when the run stopped early on request (Ctrl-C / SIGTERM): a checkpoint was written and
    #: ``summary`` holds only ``steps``, ``simulated_time``, ``duration`` and ``checkpoint``
    interrupted: bool = False


def grain_layout(cfg: dict):
    """Centers (G, 3) m and diameters (G,) m of the grains: the explicit ``grains.centers``, or a
    deposit into the container when ``[packing]`` is given. Returns ``(centers, diameters, info)``
    with ``info`` the deposit's figures (None for explicit centers)."""
    g, pk, sim = cfg.grains, cfg.packing, cfg.simulation
    if pk is None:
        centers = np.asarray(g.centers, dtype=np.float64)
        return centers, np.full(len(centers), g.diameter), None
    from .packing import assign_diameters, deposit_spheres

    rng = np.random.default_rng([sim.seed, 1])
    diameters = assign_diameters(pk.diameters if pk.diameters is not None else g.diameter, pk.count, rng)
    box = cfg.container
    centers, info = deposit_spheres(
        diameters,
        box.lower,
        box.upper,
        cfg.material.density,
        gravity=sim.gravity,
        seed=sim.seed,
        friction=pk.friction,
        restitution=pk.restitution,
        settle_energy=pk.settle_energy,
        max_time=pk.max_time,
        device=sim.device,
    )
    return centers, diameters, info


def build_grains(cfg: dict):
    """Mesh the template grain(s) and instance them at every center.

    Refuses first, before any deposit or meshing, a model above ``simulation.max_blocks``
    (:func:`granwarp.scene_checks.check_block_budget`). Returns numpy ``points, tets, tet_grain``,
    the list of one grain id per distinct template (the grains whose beam spectrum stands for all,
    see :func:`granwarp.builder.critical_time_step`) and the layout dict (``centers``, ``diameters``,
    ``deposit``: the deposit's figures or None; for :func:`granwarp.scene_checks.check_scene`:
    ``positions`` (G, 3) m, the grains' volume centroids after ``grains.settle``, ``quats`` (G, 4),
    ``shapes`` (one :class:`granwarp.scene_checks.GrainShape` per template) and ``grain_shape`` (G,))."""
    g = cfg.grains
    check_block_budget(cfg)
    centers, diameters, info = grain_layout(cfg)
    count = len(centers)
    rng = np.random.default_rng(cfg.simulation.seed)
    if g.orientation == "random":
        quats = random_quaternions(count, rng)
    else:
        quats = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1))
    if g.shape != "sphere":
        templates = [(load_mesh(g.mesh_file), np.arange(count))]
    else:
        templates = [(mesh_sphere(float(d), g.mesh_size), np.flatnonzero(diameters == d)) for d in np.unique(diameters)]
    parts, representatives, shapes, offset = [], [], [], 0
    grain_shape = np.zeros(count, dtype=np.int64)
    first_point = np.zeros(count, dtype=np.int64)  # one vertex of each grain: how far settling moved it
    for k, (mesh, ids) in enumerate(templates):
        p, t, tg = instance_grains(mesh, centers[ids], np.ones(len(ids)), quats[ids])
        parts.append((p, t + offset, ids[tg]))
        grain_shape[ids] = k
        first_point[ids] = offset + np.arange(len(ids)) * mesh.point_count
        offset += len(p)
        representatives.append(int(ids[0]))
        shapes.append(GrainShape.of(mesh))
    points = np.concatenate([p for p, _, _ in parts])
    tets = np.concatenate([t for _, t, _ in parts])
    tet_grain = np.concatenate([tg for _, _, tg in parts])
    placed = points
    if g.settle:
        from .packing import settle_grains

        if cfg.container is not None:
            floor = cfg.container.lower[2]
        else:
            floor = max(w.point[2] for w in cfg.walls if w.normal[2] > 0 and w.normal[0] == 0 and w.normal[1] == 0)
        points = settle_grains(points, tets, tet_grain, floor)
    layout = {"centers": centers, "diameters": diameters, "deposit": info, "quats": quats, "shapes": shapes,
              "grain_shape": grain_shape, "positions": centers + (points[first_point] - placed[first_point])}
    return points, tets, tet_grain, representatives, layout


def _per_grain(value, count):
    arr = np.asarray(value, dtype=np.float64)
    return np.broadcast_to(arr, (count, 3)) if arr.ndim == 1 else arr


AXES = {"x": 0, "y": 1, "z": 2}


def build_model(cfg: dict, device: str):
    """Build the Model of a resolved configuration on ``device``.

    Walls are added in this order: the ``[[walls]]`` entries, the container's base and four sides
    (:data:`granwarp.packing.BOX_WALL_NAMES`), then the plate (named ``plate``). ``model.plate_wall``
    and ``model.base_wall`` index them (-1 when absent)."""
    from .packing import BOX_WALL_NAMES, box_walls

    points, tets, tet_grain, representatives, layout = build_grains(cfg)
    sim = cfg.simulation
    material, material_source = resolve_material(cfg)  # beam parameters left unset come from the calibration cache
    builder = ModelBuilder(material, gravity=sim.gravity)
    builder.mass_scaling = sim.mass_scaling
    builder.local_damping = sim.damping
    builder.spectrum_grains = representatives  # all grains of one diameter are instances of one template
    count = int(tet_grain.max()) + 1
    builder.add_grains(
        points,
        tets,
        tet_grain,
        velocity=_per_grain(cfg.grains.velocity, count),
        angular_velocity=_per_grain(cfg.grains.angular_velocity, count),
    )
    names = []
    for k, w in enumerate(cfg.walls):
        names.append(w.name or f"walls[{k}]")
        builder.add_wall(w.point, w.normal, w.friction, name=names[-1], stiffness=w.stiffness)
    box = cfg.container
    if box is not None:
        for name, point, normal in box_walls(box.lower, box.upper):
            names.append(name)
            builder.add_wall(point, normal, box.friction, name=name, stiffness=box.stiffness)
    plate = cfg.plate
    plate_wall = -1
    if plate is not None:
        axis = AXES[plate.axis]
        position = plate.position
        if position == "auto":
            position = float(points[:, axis].max())
        elif position < float(points[:, axis].max()) - 1e-12:
            raise ConfigError(
                f"plate.position ({position:g} m) cuts into the grains (highest block at {points[:, axis].max():g} m); "
                'raise it or use "auto"'
            )
        point = np.zeros(3)
        point[axis] = position
        normal = np.zeros(3)
        normal[axis] = -1.0
        plate_wall = builder.add_wall(point, normal, plate.friction, name="plate", stiffness=plate.stiffness)
        names.append("plate")
    check_scene(points, tets, tet_grain, layout, [(w.name, w.point, w.normal) for w in builder.walls],
                named=cfg.packing is None, container=BOX_WALL_NAMES if box is not None else ())
    base_wall = -1
    if "base" in names:
        base_wall = names.index("base")
    elif plate is not None:
        # the wall facing the plate: its normal is the plate axis
        for k, w in enumerate(builder.walls):
            if k != plate_wall and w.normal[AXES[plate.axis]] > 0.999:
                base_wall = k
                break
    for mp in cfg.measuring_points:
        builder.add_measuring_point(names.index(mp.wall), mp.center, mp.radius, mp.name)
    model = builder.finalize(device)
    model.plate_wall = plate_wall
    model.base_wall = base_wall
    model.deposit_info = layout["deposit"]
    model.host["grain_diameter"] = layout["diameters"]
    if plate is not None and plate.stop_force is not None:
        model.plate_stop_force = float(plate.stop_force)
    return model


def choose_dt(cfg: dict, model) -> float:
    """The step (s): ``dt_safety * dt_critical`` for "auto"; a user value above the critical step is refused."""
    sim = cfg.simulation
    crit = model.dt_critical
    if sim.dt == "auto":
        if sim.dt_safety >= 1.0:
            raise ConfigError(f"simulation.dt_safety must be below 1 (got {sim.dt_safety:g})")
        return sim.dt_safety * crit
    dt = sim.dt
    if dt > crit:
        raise ConfigError(
            f"simulation.dt = {dt:.3g} s exceeds the stable time step {crit:.3g} s of this model; "
            f"use dt = \"auto\" or at most {crit:.3g}"
        )
    return dt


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
    from .kernels.beam import launch_beam_measure

    energy = wp.zeros(1, dtype=wp.float64, device=model.device)
    stress = wp.zeros(model.beam_count, dtype=wp.vec2, device=model.device)
    launch_beam_measure(model, state, energy, stress)
    return float(energy.numpy()[0]), stress.numpy()


def block_damage(model, beam_intact) -> np.ndarray:
    """(N,) float32: the fraction of each block's beams that are broken (0 for a block without beams)."""
    bb = np.asarray(model.host["beam_blocks"], dtype=np.int64).reshape(-1, 2)
    n = model.block_count
    beams = np.bincount(bb.ravel(), minlength=n)
    broken = np.bincount(bb[np.asarray(beam_intact) == 0].ravel(), minlength=n)
    return (broken / np.maximum(beams, 1)).astype(np.float32)


def _on_grid(steps: float, every: int) -> int:
    """``steps`` rounded up to a whole number (>= 1) of ``every`` steps."""
    return every * max(1, math.ceil(steps / every - 1e-9))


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


class Simulation:
    """One run of a resolved configuration (see :func:`granwarp.load_config`)."""

    def __init__(self, cfg: dict, out_dir=None, device: str | None = None, quiet: bool = True):
        self.cfg = cfg
        if device is not None:
            cfg.simulation.device = device
        self.device = cfg.simulation.device
        try:
            wp.get_device(self.device)
        except Exception:
            raise ConfigError(
                f"simulation.device '{self.device}' is not available here (devices: "
                f"{', '.join(d.alias for d in wp.get_devices())})"
            ) from None
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.quiet = quiet
        if wp.get_device(self.device).is_cpu:
            flush_subnormals()  # subnormal operands slow the CPU kernels ~10x (granwarp/fpu.py)
        self.model = build_model(cfg, self.device)
        self.dt = choose_dt(cfg, self.model)
        self.solver = Solver(self.model)
        self.state = self.model.state()
        self.control = self.model.control()
        v, w = initial_block_velocities(self.model)
        self.state.set_velocities(self.model, v, w)
        #: the start state's terms of the energy budget (:func:`energy_reference`)
        self.energy_reference = energy_reference(self.model, self.state, self.dt)
        from .crush import PlateRig

        self.rig = PlateRig(cfg, self.model, self.model.host["grain_diameter"])
        #: the control's plate velocity may differ from ``rig.current_speed`` (m/s, the one value of the
        #: plate speed); during ``plate.ramp_time`` the speed is set before each chunk of steps (chunks
        #: then last at most 1/32 of the ramp), from the chunk's mid time
        self._plate_speed_stale = True
        if self.rig.active:
            self._set_plate_speed(self.rig.speed_at(0.0))  # the full speed without a ramp
        #: the plate load reached plate.stop_force (the run ends)
        self.stopped = False
        self._use_graph = bool(cfg.simulation.cuda_graph) and self.model.device.is_cuda
        self._graph = None
        self._graph_key = None
        self._stop_watch = self.model.plate_stop_force < 1.0e38
        self._backup = self.model.state()
        #: steps a chunk may take before the skin (and the stop force) is checked
        self._chunk_limit = 64
        self.contacts = None
        if cfg.simulation.block_contact:
            from .contacts import Contacts

            self.contacts = Contacts(self.model)
            self.contacts.build(self.state)
        self.rebuilds = 0
        self.redos = 0
        self.step_count = 0
        self.time = 0.0
        #: set (e.g. by a signal handler) to stop the run at the end of the current chunk of steps
        self.stop_requested = False
        #: True when the state came from a checkpoint (:func:`granwarp.checkpoint.resume_simulation`)
        self.resumed = False
        #: wall seconds spent stepping, over every part of a resumed run
        self.stepping_seconds = 0.0
        self.frame_index = 0
        self._pvd = []
        self._history_every = None
        self._total_steps = None

    # ------------------------------------------------------------------ run bookkeeping
    def extra_state(self) -> dict:
        """Scalar bookkeeping of the run (JSON-able dict) that a checkpoint saves next to the arrays and
        :meth:`set_extra_state` puts back. Add keys here for new bookkeeping (both methods)."""
        return {
            "step": self.step_count,
            "time": self.time,
            "dt": self.dt,
            "block_count": self.model.block_count,
            "beam_count": self.model.beam_count,
            "wall_count": self.model.wall_count,
            "rebuilds": self.rebuilds,
            "redos": self.redos,
            "chunk_limit": getattr(self, "_chunk_limit", None),
            "history_every": self._history_every,
            "frame_index": self.frame_index,
            "pvd": [[t, name] for t, name in self._pvd],
            "stepping_seconds": self.stepping_seconds,
            "stopped": self.stopped,
            "rig_warned": self.rig.warned,
            "energy_reference": dict(self.energy_reference),
        }

    def set_extra_state(self, extra: dict):
        """Restore what :meth:`extra_state` returned (the checkpoint loader calls it last)."""
        self.step_count = int(extra["step"])
        self.time = self.step_count * self.dt
        self.rebuilds = int(extra["rebuilds"])
        self.redos = int(extra["redos"])
        if extra.get("chunk_limit") is not None:
            self._chunk_limit = int(extra["chunk_limit"])
        self._history_every = extra.get("history_every")
        self.frame_index = int(extra["frame_index"])
        self._pvd = [(float(t), str(name)) for t, name in extra["pvd"]]
        self.stepping_seconds = float(extra["stepping_seconds"])
        self.stopped = bool(extra["stopped"])
        # the control's plate velocity came from the checkpoint: let the next chunk set it afresh
        self._plate_speed_stale = True
        self.rig.warned = bool(extra["rig_warned"])
        self.energy_reference = {k: float(v) for k, v in extra["energy_reference"].items()}

    def stop_fraction(self) -> float:
        """How far the run is toward its stop criterion, 0..1 (the progress bar shows it): the
        largest of the fraction of the steps to run (duration or plate.stop_displacement) and the
        plate's peak load over ``plate.stop_force``."""
        total = self._total_steps or max(1, math.ceil(self.cfg.simulation.duration / self.dt - 1e-9))
        fraction = self.step_count / total
        if self._stop_watch:
            fraction = max(fraction, float(self.state.plate_peak_force.numpy()[0]) / self.model.plate_stop_force)
        return min(1.0, fraction)

    # ------------------------------------------------------------------ stepping
    #: steps per captured CUDA graph (the graph is replayed; the remainder runs uncaptured)
    graph_steps = 32

    def _steps(self, steps: int):
        """``steps`` solver steps in place; on a CUDA device as replays of a captured graph of
        :attr:`graph_steps` steps (captured again whenever the contact arrays were reallocated)."""
        if steps <= 0:
            return
        if self._use_graph and steps >= self.graph_steps:
            key = self.contacts.layout_version if self.contacts is not None else 0
            if self._graph is None or self._graph_key != key:
                with wp.ScopedCapture(device=self.model.device) as capture:
                    for _ in range(self.graph_steps):
                        self.solver.step(self.state, self.state, self.control, self.contacts, self.dt)
                self._graph, self._graph_key = capture.graph, key
            for _ in range(steps // self.graph_steps):
                wp.capture_launch(self._graph)
            steps = steps % self.graph_steps
        for _ in range(steps):
            self.solver.step(self.state, self.state, self.control, self.contacts, self.dt)

    def _set_plate_speed(self, speed: float):
        if self._plate_speed_stale or speed != self.rig.current_speed:
            plate = self.model.plate_wall
            self.control.set_wall_velocity(plate, self.model.host["wall_normal"][plate] * speed)
            self.rig.current_speed = speed
            self._plate_speed_stale = False

    def _ramp(self, n: int) -> int:
        """Before a chunk of ``n`` steps from ``self.step_count``: set the plate speed of the chunk
        (``plate.ramp_time``; the speed at the chunk's middle, so that the travel is exact to second
        order) and return the chunk length, capped at 1/32 of the ramp while it lasts."""
        if not self.rig.active or self.rig.ramp_time <= 0.0:
            return n
        t = self.step_count * self.dt
        if t >= self.rig.ramp_time:
            self._set_plate_speed(self.rig.speed)
            return n
        # no chunk crosses the end of the ramp (the speed is linear within each chunk)
        left = int(math.ceil((self.rig.ramp_time - t) / self.dt - 1e-9))
        n = max(1, min(n, int(self.rig.ramp_time / (32.0 * self.dt)), left))
        self._set_plate_speed(self.rig.speed_at(t + 0.5 * n * self.dt))
        return n

    def advance(self, steps: int) -> int:
        """Advance up to ``steps`` steps of ``self.dt``; return the steps taken.

        Without block contact and stop force this is a plain loop with no host reads. Otherwise the
        steps run in chunks from a saved state, and after each chunk the broad phase's motion watch
        and the plate's stop trigger are read once:
          - if some vertex may have moved more than half the skin, the chunk is redone after a
            rebuild with a shorter chunk (no contact is missed);
          - if the plate load reached ``plate.stop_force`` inside the chunk, the chunk is redone up
            to the step where it first did, ``self.stopped`` is set and fewer steps are returned;
          - if a beam broke or the motion passed a quarter skin, the candidates are rebuilt.

        When :attr:`stop_requested` is set the advance ends after the current accepted chunk (where
        an uninterrupted run would go on with the same state and chunk length).
        """
        if self.contacts is None and not self._stop_watch:
            done = 0
            start = self.step_count
            while done < steps and not self.stop_requested:
                self.step_count = start + done
                n = self._ramp(min(steps - done, 4096))
                self._steps(n)
                done += n
            self.step_count = start + done
            self.time = self.step_count * self.dt
            return done
        broad = self.contacts.broad if self.contacts is not None else None
        done = 0
        while done < steps and not self.stopped:
            n = self._ramp(min(steps - done, self._chunk_limit))
            start = self.step_count
            self._save()
            self._steps(n)
            motion, beams_changed = broad.read_watch() if broad is not None else (0.0, False)
            if broad is not None and motion > 0.5 * broad.skin and n > 1:
                self._restore()
                self.redos += 1
                self._chunk_limit = max(1, n // 2)
                continue
            if self._stop_watch:
                stop = int(self.state.stop_step.numpy()[0])
                if stop >= 0:
                    # redo the chunk up to the first step whose load reached stop_force
                    self._restore()
                    keep = stop - start
                    self._steps(keep)
                    while keep < n and int(self.state.stop_step.numpy()[0]) < 0:
                        self._steps(1)
                        keep += 1
                    n = keep
                    self.stopped = True
            done += n
            self.step_count = start + n
            self.time = self.step_count * self.dt
            if broad is None:
                self._chunk_limit = min(4096, 2 * self._chunk_limit)
                if self.stop_requested:
                    break
                continue
            rate = motion / max(n, 1)
            if motion > 0.25 * broad.skin or beams_changed:
                # the chunk backup is stale now: the rebuild keeps the old slots in it, not in copies
                self.contacts.build(self.state, scratch=getattr(self, "_history_backup", None))
                self.rebuilds += 1
            if rate > 0.0:
                self._chunk_limit = int(max(1, min(4096, 0.4 * broad.skin / rate)))
            else:
                self._chunk_limit = min(4096, 2 * self._chunk_limit)
            if self.stop_requested:
                break
        return done

    def _save(self):
        self._backup.assign(self.state)
        if self.contacts is not None:
            self._history_backup = self.contacts.save(getattr(self, "_history_backup", None))

    def _restore(self):
        self.state.assign(self._backup)
        if self.contacts is not None:
            self.contacts.restore(self._history_backup)
            self.contacts.build(self.state, scratch=self._history_backup)
            self.rebuilds += 1

    # ------------------------------------------------------------------ outputs
    def _frame(self, index):
        model, state = self.model, self.state
        u = state.block_displacement.numpy()
        q = state.block_orientation.numpy()
        verts = block_world_vertices(model, u, q)
        from .postprocess import fragment_labels

        intact = state.beam_intact.numpy().astype(bool)
        data = {
            "grain": model.host["block_grain"].astype(np.int32),
            "fragment": fragment_labels(model.block_count, model.host["beam_blocks"], intact).astype(np.int32),
            "velocity": state.block_velocity.numpy().astype(np.float64),
            "damage": block_damage(model, intact),
        }
        lines = points = None
        if self.cfg.output.beams_in_frames and model.beam_count:
            lines = model.host["beam_blocks"][intact]
            points = model.host["block_rest_position"] + u
        name = f"frames/frame_{index:05d}.vtu"
        write_frame(self.out_dir / name, verts, data, lines, points)
        self._pvd = [e for e in self._pvd if e[1] != name] + [(self.time, name)]
        write_pvd(self.out_dir / "frames.pvd", self._pvd)

    def run(self) -> RunResult:
        """Run to ``simulation.duration``; write outputs into ``out_dir`` when given.

        A resumed simulation (:func:`granwarp.checkpoint.resume_simulation`) appends to
        ``history.csv`` and ``frames.pvd``. ``DIR/checkpoint.npz`` is written every
        ``output.checkpoint_interval`` s of simulated time, at the first history row after every
        ``output.checkpoint_wall_interval`` s of wall-clock time (default 600; 0 or None: off) since the
        last one (or the run's start), and at the end; when :attr:`stop_requested` is set the run stops
        at the end of the current chunk, writes the checkpoint and returns ``interrupted=True``.
        Frames and checkpoints fall on history rows (whole numbers of output intervals), so they
        never change where the contact chunks end (see :mod:`granwarp.checkpoint`).
        """
        from .checkpoint import (
            CHECKPOINT_NAME,
            remove_stale_temporaries,
            save_checkpoint,
            trim_history,
        )

        cfg, model = self.cfg, self.model
        sim = cfg.simulation
        dt = self.dt
        total = max(1, int(math.ceil(sim.duration / dt - 1e-9)))
        stop_reason = "duration"
        plate = cfg.plate
        if self.rig.active and plate.stop_displacement is not None:
            travel = self.rig.steps_to_travel(plate.stop_displacement, dt)
            if travel <= total:
                total, stop_reason = max(1, travel), "stop_displacement"
        self._total_steps = total
        if self.resumed and self.stopped:
            peak = float(self.state.plate_peak_force.numpy()[0])
            if peak >= self.model.plate_stop_force:
                raise ConfigError(
                    f"the run stopped when the plate load reached plate.stop_force ({peak:.6g} N); "
                    "pass --set plate.stop_force=... above it to go on"
                )
            self.stopped = False
            self.state.stop_step.fill_(-1)
        if self.resumed and self.step_count >= total and stop_reason == "stop_displacement":
            raise ConfigError(
                f"the plate already travelled plate.stop_displacement = {plate.stop_displacement:g} m "
                f"(step {self.step_count}); pass --set plate.stop_displacement=... beyond it to go on"
            )
        if self.resumed and self.step_count >= total:
            raise ConfigError(
                f"simulation.duration = {sim.duration:g} s: the run already reached t = {self.time:.6g} s "
                f"(step {self.step_count}); pass --set simulation.duration=... beyond it to go on"
            )
        if sim.output_interval is not None or self._history_every is None:
            interval = sim.output_interval or sim.duration / 100.0
            self._history_every = max(1, int(round(interval / dt)))
        every = self._history_every
        frames = cfg.output.frames
        frame_every = _on_grid(total / frames, every) if frames else 0
        interval = cfg.output.checkpoint_interval
        checkpoint_every = _on_grid(interval / dt, every) if interval else 0
        wall_interval = float(cfg.output.checkpoint_wall_interval or 0.0)
        out = self.out_dir
        history = None
        columns = HISTORY_COLUMNS + self.rig.columns()
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "frames").mkdir(exist_ok=True)
            if self.resumed:
                trim_history(out / "history.csv", self.step_count, columns)
                remove_stale_temporaries(out)
                if self._pvd or (out / "frames.pvd").exists():
                    write_pvd(out / "frames.pvd", self._pvd)
            atomic_write_text(out / "config.toml", config_mod.dumps(cfg))
            history = HistoryWriter(out / "history.csv", columns, append=self.resumed)

        def record():
            if history is not None:
                row = {"time": self.time, "step": self.step_count}
                row.update(diagnostics(model, self.state, self.contacts))
                row.update(energy_budget(model, self.state, dt, self.energy_reference, row))
                if self.contacts is not None:
                    row["contacts"], row["max_overlap"] = self.contacts.read_stats()
                row.update(self.rig.readings(self.state, row["kinetic_energy_inertial"]))
                history.write(row)

        def broken():
            return int(model.beam_count - self.state.beam_intact.numpy().sum())

        progress = Progress(model.block_count, self.stop_fraction, quiet=self.quiet)
        if not self.resumed:
            self._pvd = []
            self.frame_index = 0
            record()
            if out is not None and frames:
                self._frame(self.frame_index)
                self.frame_index += 1
        session_start = self.stepping_seconds
        progress.start(self.step_count)
        last_checkpoint = time.monotonic()
        interrupted = False
        try:
            while self.step_count < total:
                target = min(total, (self.step_count // every + 1) * every)
                t0 = time.perf_counter()
                self.advance(target - self.step_count)
                wp.synchronize_device(model.device)
                self.stepping_seconds += time.perf_counter() - t0
                if self.stopped:
                    stop_reason = "stop_force"
                if self.step_count == target or self.stopped:
                    record()
                    last = self.stopped or self.step_count == total
                    if out is not None and frame_every and (self.step_count % frame_every == 0 or last):
                        if not self._pvd or self._pvd[-1][0] != self.time:
                            self._frame(self.frame_index)
                            self.frame_index += 1
                    on_interval = checkpoint_every and self.step_count % checkpoint_every == 0
                    on_wall = wall_interval > 0.0 and time.monotonic() - last_checkpoint >= wall_interval
                    if out is not None and not last and (on_interval or on_wall):
                        save_checkpoint(out / CHECKPOINT_NAME, self)
                        last_checkpoint = time.monotonic()
                progress.update(self.step_count, self.time, self.stepping_seconds - session_start, broken)
                if self.stopped:
                    break
                if self.stop_requested and self.step_count < total:
                    interrupted = True
                    break
            progress.update(self.step_count, self.time, self.stepping_seconds - session_start, broken, force=True)
        finally:
            if history is not None:
                history.close()
            progress.close()
        if history is not None and self.rig.active and have_matplotlib():
            from .output import read_history

            plot_load_displacement(read_history(out / "history.csv"), out / "load_displacement.png", title=f"{out.name}")
        if out is not None:
            save_checkpoint(out / CHECKPOINT_NAME, self)
        if interrupted:
            summary = {"steps": self.step_count, "simulated_time": self.time, "duration": sim.duration,
                       "checkpoint": str(out / CHECKPOINT_NAME) if out is not None else None}
            return RunResult(out, summary, interrupted=True)
        stepping = self.stepping_seconds
        intact = self.state.beam_intact.numpy()
        summary = {
            "version": __version__,
            "warp_version": wp.config.version,
            "device": str(model.device),
            "block_count": model.block_count,
            "beam_count": model.beam_count,
            "grain_count": model.grain_count,
            "total_volume": float(model.host["block_volume"].sum()),
            "dt": dt,
            "dt_critical": model.dt_critical,
            "steps": self.step_count,
            "simulated_time": self.time,
            "wall_seconds": stepping,
            "tet_steps_per_second": model.block_count * self.step_count / stepping if stepping > 0 else 0.0,
            "broken_beams": int(model.beam_count - intact.sum()),
            "broken_fraction": float(1.0 - intact.mean()) if model.beam_count else 0.0,
            "broken_fraction_by_height": broken_fraction_by_height(model, intact),
        }
        end = diagnostics(model, self.state, self.contacts)
        summary.update({k: v for k, v in end.items() if k.startswith(("energy", "work", "kinetic", "beam_energy"))})
        summary.update(energy_budget(model, self.state, dt, self.energy_reference, end))
        summary["stop_reason"] = stop_reason
        summary["max_wall_overlap"] = wall_overlap(model, self.state)
        if self.rig.active:
            final = self.rig.readings(self.state, 0.0)
            summary.update(
                {
                    "peak_plate_force": float(self.state.plate_peak_force.numpy()[0]),
                    "final_plate_force": final["plate_force"],
                    "final_plate_displacement": final["plate_displacement"],
                    "final_base_force": final["base_force"],
                    "final_side_force": final["side_force"],
                    "plate_work": float(self.state.plate_work.numpy()[0]),
                    "bed_weight": self.rig.weight,
                    "plate_area": self.rig.area,
                }
            )
        if model.deposit_info is not None:
            summary["deposit"] = {k: float(v) for k, v in model.deposit_info.items()}
        if self.contacts is not None:
            active, deepest = self.contacts.read_stats()
            summary.update(
                {
                    "block_contacts": active,
                    "max_block_overlap": deepest,
                    "contact_rebuilds": self.rebuilds,
                    "contact_redos": self.redos,
                    "contact_skin": self.contacts.broad.skin,
                }
            )
        from .postprocess import postprocess_run

        fragment_summary, _ = postprocess_run(self)
        summary.update(fragment_summary)
        if out is not None:
            write_json(out / "summary.json", summary)
        return RunResult(out, summary)
