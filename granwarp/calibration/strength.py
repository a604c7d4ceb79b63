"""Strength calibration of the beams: single spheres crushed between two platens.

Strength (:func:`crush_sphere`, :func:`calibrate_strength`)
    A single sphere crushed between the floor and a plate moving down at constant speed
    (:meth:`granwarp.model.Control.set_wall_velocity`); the load is the plate's wall force, the run
    stops once the load has fallen below ``stop_fraction`` of its peak (the floor moves up at the
    same speed, so the grain's centre stays put). Hiramatsu & Oka (1966):
    ``sigma_t = 2.8 F / (pi d^2)``. The beam tensile strength (shear/tensile ratio kept) is found by
    a secant iteration on the mean peak over a few random orientations.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .. import config as config_mod
from ..diagnostics import diagnostics, energy_budget, energy_reference
from ..errors import GranwarpError
from ..fragments import fragment_labels
from ..scene import build_grains, build_worlds
from ..simulation import Simulation
from ..warp_config import quiet_warp
from ..worlds import WorldContacts, world_model, world_state
from .cache import cache_file, grain_diameter, lookup, strength_params, write_result
from .stiffness import calibrate_stiffness


# --------------------------------------------------------------------------- crushing
def hiramatsu_oka_strength(force: float, diameter: float) -> float:
    """Tensile strength (Pa) of a sphere of ``diameter`` (m) crushed at ``force`` (N) between two
    plates, Hiramatsu & Oka (1966): ``sigma_t = 2.8 F / (pi d^2)``."""
    return 2.8 * force / (math.pi * diameter**2)


def hiramatsu_oka_force(strength: float, diameter: float) -> float:
    """Crushing force (N) of a sphere of ``diameter`` (m) and tensile strength ``strength`` (Pa)."""
    return strength * math.pi * diameter**2 / 2.8


@dataclass
class CrushResult:
    """One crushing run: ``peak_force`` (N) on the plate, ``peak_displacement`` (m of plate travel
    at the peak), ``strength`` (Pa, Hiramatsu-Oka of the peak), the sampled ``displacement`` and
    ``force`` curves (m, N), ``broken_fraction`` at the end, ``steps``, ``dt`` (s), ``wall_seconds``
    and why it ``stopped`` ("drop": the load fell below ``stop_fraction`` of its peak; "split": that,
    and the largest fragment below ``split_fraction`` of the grain; or "travel": the plate reached
    ``max_travel``). ``energy`` holds per-sample energies (J) of the
    budget (:func:`granwarp.diagnostics.energy_budget`): ``plate_work`` (both platens' work, booked on
    the device), ``kinetic`` (inertial), ``beam_elastic``, ``contact_elastic``, ``broken``,
    ``friction``, ``damping`` (local), ``beam_damping``, ``dashpot``, ``contact_nonconservative``,
    ``damping_reference`` and ``gravity`` (works), and the relative ``balance_error``.
    ``floor_force`` (N) is the floor's load at the same samples (equal to the plate's in
    quasi-static loading)."""

    peak_force: float
    peak_displacement: float
    strength: float
    displacement: np.ndarray
    force: np.ndarray
    broken_fraction: float
    steps: int
    dt: float
    wall_seconds: float
    stopped: str
    energy: dict = field(default_factory=dict)
    floor_force: np.ndarray = field(default=None)


#: defaults of the crushing rig (SI); see :func:`crush_sphere`
CRUSH_DEFAULTS = {
    "plate_speed": 0.25,  # m/s closing speed; halving it changed the peak by a few percent (docs/validation.md)
    "local_damping": 0.5,  # Cundall alpha
    "mass_scaling": 1.0,
    "plate_friction": 0.5,
    "stop_fraction": 0.5,
    "split_fraction": None,  # None: stop at the first drop; else also wait until the grain has split
    "max_travel_fraction": 0.1,  # of the diameter
    "samples_per_mm": 4000.0,  # load samples per mm of plate travel
}


def crush_config(material: dict, diameter: float, mesh_size: float, seed: int = 0, device: str = "cpu", dt_safety: float = 0.5, **rig) -> tuple[dict, dict]:
    """The resolved run configuration of a crushing test and the rig parameters (defaults filled).

    ``material``: a ``[material]`` table (raw or resolved). The sphere (random orientation from
    ``seed``) sits on the floor ``z = z_min`` with the plate touching its top ``z = z_max``; no
    gravity (the weight is 1e-4 of the crushing load)."""
    unknown = set(rig) - set(CRUSH_DEFAULTS)
    if unknown:
        raise GranwarpError(f"unknown crushing rig parameter(s) {sorted(unknown)}; known: {sorted(CRUSH_DEFAULTS)}")
    rig = {**CRUSH_DEFAULTS, **rig}
    mat = {k: v for k, v in material.items() if v is not None and k != "calibrated"}
    raw = {
        "simulation": {
            "device": device,
            "duration": 1.0,
            "gravity": [0.0, 0.0, 0.0],
            "seed": int(seed),
            "damping": float(rig["local_damping"]),
            "mass_scaling": float(rig["mass_scaling"]),
            "dt_safety": float(dt_safety),
        },
        "material": mat,
        "grains": {"shape": "sphere", "diameter": float(diameter), "mesh_size": float(mesh_size), "centers": [[0.0, 0.0, 0.0]], "orientation": "random"},
        "output": {"frames": 0},
    }
    cfg = config_mod.validate(raw)
    points = build_grains(cfg)[0]
    lo, hi = float(points[:, 2].min()), float(points[:, 2].max())
    cfg.walls = [
        config_mod.WallConfig(point=[0.0, 0.0, lo], normal=[0.0, 0.0, 1.0], friction=rig["plate_friction"], name="floor"),
        config_mod.WallConfig(point=[0.0, 0.0, hi], normal=[0.0, 0.0, -1.0], friction=rig["plate_friction"], name="plate"),
    ]
    return cfg, rig


#: diagnostics keys of a crushing's energy samples and the names :class:`CrushResult` gives them
_ENERGY_KEYS = (
    "work_walls",
    "kinetic_energy_inertial",
    "beam_energy",
    "energy_contact_elastic",
    "energy_broken",
    "energy_friction",
    "energy_damping",
    "energy_beam_damping",
    "energy_dashpot",
    "energy_contact_nonconservative",
    "work_damping_reference",
)
_ENERGY_NAMES = (
    "plate_work",
    "kinetic",
    "beam_elastic",
    "contact_elastic",
    "broken",
    "friction",
    "damping",
    "beam_damping",
    "dashpot",
    "contact_nonconservative",
    "damping_reference",
)


def crush_sphere(material: dict, diameter: float, mesh_size: float, seed: int = 0, device: str = "cpu", log=None, dt_safety: float = 0.5, dt=None, **rig) -> CrushResult:
    """Crush one sphere between the floor and a plate closing at ``plate_speed`` (m/s: each moves
    at half of it, symmetrically, so the grain's rigid-body mode is not driven).

    ``material``: the ``[material]`` table; ``diameter``, ``mesh_size`` m; ``seed`` picks the
    orientation; ``dt`` (s, None: ``dt_safety`` times the critical step). Rig parameters
    (:data:`CRUSH_DEFAULTS`): ``plate_speed`` m/s, ``local_damping``
    (Cundall alpha: it acts on each block's net force, which quasi-static equilibrium keeps near
    zero, so it damps the vibrations without loading the grain), ``mass_scaling``,
    ``plate_friction``, ``stop_fraction`` (stop once the load is below this fraction of its peak,
    after at least one beam broke), ``split_fraction`` (None, or stop only once, besides, the largest
    fragment holds less than this fraction of the grain's mass: the grain has split, so that a load
    drop from local crushing under a contact does not end the test), ``max_travel_fraction`` (of the
    diameter), ``samples_per_mm``.
    """
    return crush_spheres(material, diameter, mesh_size, [seed], device=device, log=log, dt_safety=dt_safety, dt=dt, **rig)[0]


def crush_spheres(material: dict, diameter: float, mesh_size: float, seeds, device: str = "cpu", log=None, dt_safety: float = 0.5, dt=None, **rig) -> list:
    """:func:`crush_sphere` for each orientation of ``seeds``, the spheres crushed side by side as the
    worlds of one model (one launch per stage for all: on a GPU about the time of one). Each world
    stops on its own rule and then stands still; the step is the smallest of the worlds' (give
    ``dt`` to fix it: world ``k`` is then bit-identical on the CPU to ``crush_sphere(seed_k)`` with
    that ``dt``). Returns one :class:`CrushResult` per seed, in order."""
    split = rig.get("split_fraction")
    if split is not None and not 0.0 < split < 1.0:
        raise GranwarpError(f"split_fraction must lie in (0, 1), a share of the grain's mass (got {split}); None stops at the first drop")
    seeds = [int(x) for x in seeds]
    if not seeds:
        raise GranwarpError("crush_spheres needs at least one seed")
    configs = []
    for seed in seeds:
        cfg, rig_full = crush_config(material, diameter, mesh_size, seed=seed, device=device, dt_safety=dt_safety, **rig)
        if dt is not None:
            cfg.simulation.dt = float(dt)
        configs.append(cfg)
    rig = rig_full
    speed = float(rig["plate_speed"])
    if not speed > 0.0:
        raise GranwarpError(f"plate_speed must be positive in m/s (got {speed})")
    scene = build_worlds(configs, device)
    sim = Simulation(scene.config, device=device, scene=scene)
    model = sim.model
    count = len(seeds)
    # both platens move, at half the speed each: the grain's centre then stays at rest, and the plate
    # never drives the grain onto the floor through its rigid-body mode (on the soft vertex
    # contacts of a faceted sphere that mode has a period of milliseconds, as long as the test)
    v = np.zeros((model.wall_count, 3), dtype=np.float32)
    v[0::2, 2] = 0.5 * speed  # each world's floor (its wall 0) and plate (its wall 1)
    v[1::2, 2] = -0.5 * speed
    sim.control.wall_velocity.assign(v)
    chunk = max(1, round(1.0e-3 / rig["samples_per_mm"] / (speed * sim.dt)))
    max_travel = rig["max_travel_fraction"] * diameter
    worlds = [world_model(model, k) for k in range(count)]
    states = [world_state(model, sim.state, k) for k in range(count)]
    contacts = [WorldContacts(sim.contacts, k) if count > 1 else sim.contacts for k in range(count)]
    references = [energy_reference(worlds[k], states[k], sim.dt) for k in range(count)] if count > 1 else [sim.energy_reference]
    curves = [{"disp": [], "force": [], "floor": [], "energy": [], "peak": 0.0, "stopped": "travel", "broken_seen": -1, "largest": 1.0}
              for _ in range(count)]
    active = np.ones(count, dtype=bool)
    steps = [0] * count
    t0 = time.perf_counter()
    last_print = t0
    while active.any():
        sim.advance(chunk)
        wf = sim.state.wall_force.numpy()
        travel = speed * sim.time
        for k in np.flatnonzero(active):
            c = curves[k]
            f = float(wf[2 * k + 1][2])  # the grain pushes the plate up (+z)
            c["floor"].append(-float(wf[2 * k][2]))
            c["disp"].append(travel)
            c["force"].append(f)
            d = diagnostics(worlds[k], states[k], contacts[k])
            b = energy_budget(worlds[k], states[k], sim.dt, references[k], d)
            c["energy"].append([d[n] for n in _ENERGY_KEYS] + [b["work_gravity"], b["energy_balance_error"]])
            c["peak"] = max(c["peak"], f)
            done = None
            if d["broken_beams"] > 0 and f < rig["stop_fraction"] * c["peak"]:
                if split is None:
                    done = "drop"
                else:
                    if d["broken_beams"] != c["broken_seen"]:
                        c["broken_seen"] = d["broken_beams"]
                        mass = worlds[k].host["block_mass"]
                        labels = fragment_labels(worlds[k].block_count, worlds[k].host["beam_blocks"], states[k].beam_intact.numpy())
                        c["largest"] = float(np.bincount(labels, weights=mass).max() / mass.sum())
                    if c["largest"] < split:
                        done = "split"
            if done is None and travel >= max_travel:
                done = "travel"
            if done is not None:
                c["stopped"] = done
                active[k] = False
                steps[k] = sim.step_count
        if count > 1 and not active.all():
            # the worlds that stopped stand still from here on (as a crush of their own would end)
            sim.state.world_active.assign(active.astype(np.int32))
        if log is not None and time.perf_counter() - last_print > 10.0:
            last_print = time.perf_counter()
            peaks = ", ".join(f"{c['peak']:.1f}" for c in curves)
            log(f"crush: travel {travel * 1e3:.4f} mm, peaks {peaks} N, {int(active.sum())} of {count} going, {sim.step_count} steps")
    wp.synchronize_device(model.device)
    wall = time.perf_counter() - t0
    results = []
    names = _ENERGY_NAMES + ("gravity", "balance_error")
    for k, c in enumerate(curves):
        disp = np.asarray(c["disp"])
        force = np.asarray(c["force"])
        i = int(np.argmax(force))
        intact = states[k].beam_intact.numpy()
        e = np.asarray(c["energy"])
        results.append(CrushResult(
            peak_force=float(force[i]),
            peak_displacement=float(disp[i]),
            strength=hiramatsu_oka_strength(float(force[i]), diameter),
            displacement=disp,
            force=force,
            broken_fraction=float(1.0 - intact.mean()),
            steps=steps[k],
            dt=sim.dt,
            wall_seconds=wall,
            stopped=c["stopped"],
            energy={n: e[:, j] for j, n in enumerate(names)},
            floor_force=np.asarray(c["floor"]),
        ))
    return results


def crush_step(material: dict, diameter: float, mesh_size: float, seeds, dt_safety: float = 0.5, **rig) -> float:
    """The step (s) of :func:`crush_spheres` over ``seeds``: ``dt_safety`` times the smallest critical
    step of their models (built on the CPU; nothing is stepped)."""
    configs = [crush_config(material, diameter, mesh_size, seed=int(seed), dt_safety=dt_safety, **rig)[0] for seed in seeds]
    scene = build_worlds(configs, "cpu")
    return float(dt_safety * scene.model.dt_critical)


def _crush_peaks(job) -> list:
    """Worker of :func:`calibrate_strength`: ``[(peak_force N, steps, wall_seconds)]`` of the
    orientations of :func:`crush_spheres` given as ``(material, diameter, mesh_size, seeds, device, dt, rig)``."""
    material, diameter, mesh_size, seeds, device, dt, rig = job
    return [(r.peak_force, r.steps, r.wall_seconds) for r in crush_spheres(material, diameter, mesh_size, seeds, device=device, dt=dt, **rig)]


def calibrate_strength(material: dict, diameter: float, mesh_size: float, orientations: int = 3, tol: float = 0.03, max_iterations: int = 4, device: str = "cpu", cache_dir=None, use_cache=True, log=None, start=None, jobs: int = 1, **rig) -> dict:
    """Beam tensile strength (Pa; the beam shear strength keeps the material's shear/tensile ratio)
    whose sphere of ``diameter`` (m) meshed at ``mesh_size`` crushes at the Hiramatsu-Oka force of
    ``material["tensile_strength"]``.

    Secant iteration on the mean peak force over ``orientations`` random orientations (seeds 0..n-1),
    started from the proportional guess (the peak is nearly linear in the beam strength at fixed
    stiffness), until the mean is within ``tol`` of the target. The orientations are crushed as the
    worlds of one model (:func:`crush_spheres`), all at the smallest of their steps. ``material`` should already hold the
    stiffness calibration (``beam_young``, ``beam_poisson``). Returns ``beam_tensile_strength``,
    ``beam_shear_strength``, ``target_force`` (N), ``peak_forces`` (N, per orientation, last
    iteration), ``mean_force``, ``scatter`` (std/mean), ``history`` [(beam strength, mean force)] and
    the rig. ``start``: the first beam strength tried (Pa; default the material's). ``jobs``: how
    many processes share the orientations, each crushing its share as worlds (Warp's CPU device runs
    a process on one core, so on the CPU this divides the wall time by up to ``min(jobs,
    orientations)``; the results are the same as with ``jobs = 1``). Cached as JSON."""
    say = log or (lambda msg: None)
    if int(jobs) < 1:
        raise GranwarpError(f"jobs must be at least 1 (got {jobs})")
    params = strength_params(material, diameter, mesh_size)
    path, key = cache_file("strength", params, cache_dir)
    if use_cache:
        cached = lookup("strength", params, cache_dir)
        if cached is not None and cached.get("orientations", 0) >= orientations:
            return cached
    target = hiramatsu_oka_force(material["tensile_strength"], diameter)
    ratio = material["shear_strength"] / material["tensile_strength"]

    # one step for every orientation (the smallest of theirs), so that the orientations crushed as the
    # worlds of one model and those crushed in separate processes give the same peaks
    seeds = list(range(orientations))
    dt = crush_step(material, diameter, mesh_size, seeds, **rig)

    def mean_peak(strength):
        mat = dict(material, beam_tensile_strength=strength, beam_shear_strength=ratio * strength)
        workers = min(int(jobs), orientations)
        parts = [seeds[w::workers] for w in range(workers)]
        runs = [(mat, diameter, mesh_size, part, str(device), dt, rig) for part in parts]
        if workers > 1:
            with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=quiet_warp) as pool:
                done = list(pool.map(_crush_peaks, runs))
        else:
            done = [_crush_peaks(runs[0])]
        by_seed = {seed: out for part, outs in zip(parts, done) for seed, out in zip(part, outs)}
        results = [by_seed[seed] for seed in seeds]
        peaks = []
        for seed, (peak, steps, wall) in enumerate(results):
            peaks.append(peak)
            say(f"calibrate: beam tensile strength {strength / 1e6:.4g} MPa, orientation {seed}: peak {peak:.1f} N "
                f"(target {target:.1f} N), {steps} steps, {wall:.0f} s")
        return float(np.mean(peaks)), peaks

    s0 = start or material.get("beam_tensile_strength") or material["tensile_strength"]
    f0, peaks = mean_peak(s0)
    history = [(s0, f0)]
    s1 = s0 * target / f0
    for _ in range(max_iterations):
        if abs(history[-1][1] / target - 1.0) < tol:
            break
        f1, peaks = mean_peak(s1)
        history.append((s1, f1))
        (sa, fa), (sb, fb) = history[-2], history[-1]
        s1 = sb + (target - fb) * (sb - sa) / (fb - fa) if fb != fa else sb * target / fb
        if not s1 > 0.0:
            s1 = sb * target / fb
    best_s, best_f = min(history, key=lambda p: abs(p[1] / target - 1.0))
    if best_s != history[-1][0]:  # report the scatter of the accepted strength
        best_f, peaks = mean_peak(best_s)
    result = {
        "beam_tensile_strength": float(best_s),
        "beam_shear_strength": float(ratio * best_s),
        "target_force": float(target),
        "mean_force": float(best_f),
        "peak_forces": [float(p) for p in peaks],
        "scatter": float(np.std(peaks) / np.mean(peaks)),
        "history": [[float(s), float(f)] for s, f in history],
        "orientations": int(orientations),
        "rig": {**CRUSH_DEFAULTS, **rig},
        "diameter": float(diameter),
        "mesh_size": float(mesh_size),
    }
    if abs(best_f / target - 1.0) >= tol:
        warnings.warn(f"strength calibration stopped {abs(best_f / target - 1.0):.1%} from the target after {len(history)} iterations", stacklevel=2)
    write_result(path, key, result)
    return result


def calibrate_config(cfg: dict, strength: bool = True, orientations: int = 3, device: str | None = None, log=None, use_cache=True, jobs: int = 1, start=None, **rig) -> dict:
    """Run the stiffness (and strength) calibration for a resolved configuration; return the
    ``[material]`` table with ``beam_young``, ``beam_poisson``, ``beam_tensile_strength``,
    ``beam_shear_strength`` and ``calibrated = true`` filled in, plus a report dict under
    the key ``"report"`` (removed from the table before writing). ``jobs`` and ``start`` (Pa) go to
    :func:`calibrate_strength`."""
    mat = dataclasses.asdict(cfg.material)
    h = cfg.grains.mesh_size
    stiff = calibrate_stiffness(mat["young"], mat["poisson"], h, log=log, use_cache=use_cache)
    mat["beam_young"] = stiff["beam_young"]
    mat["beam_poisson"] = stiff["beam_poisson"]
    report = {"stiffness": stiff}
    if strength:
        mat["beam_tensile_strength"] = None
        mat["beam_shear_strength"] = None
        st = calibrate_strength(mat, grain_diameter(cfg), h, orientations=orientations, device=device or cfg.simulation.device, log=log, use_cache=use_cache, jobs=jobs, start=start, **rig)
        mat["beam_tensile_strength"] = st["beam_tensile_strength"]
        mat["beam_shear_strength"] = st["beam_shear_strength"]
        report["strength"] = st
    mat["calibrated"] = True
    return mat, report


