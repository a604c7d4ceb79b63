"""Speed and memory of one crush-bed step: tet-steps per second, ms per step by stage,
device memory per block.

A bed of ``--grains`` spheres of ``--diameter`` m meshed at ``--mesh-size`` m is deposited into a
square box (``ceil(sqrt(N / 4))`` grains wide, so about four layers), lowered onto itself
(``grains.settle``) and loaded by a plate moving down at ``--plate-velocity`` m/s (mass scaling 100,
local damping 0.3, concrete, breakable beams, block contact on). After ``--warmup`` steps (the plate
is then pressing on the bed) ``--steps`` steps are timed as a run takes them (``Simulation.advance``:
contact chunks, rebuilds, CUDA graph replay on cuda), then a separate instrumented pass of the same
length synchronizes around every kernel launch and every contact rebuild for the breakdown.

    python benchmarks/bench.py --device cpu --grains 3 --mesh-size 0.005 --steps 100 --json out/bench.json
    python benchmarks/bench.py --device cuda:0 --grains 1000 --mesh-size 0.005 --steps 500
    python benchmarks/bench.py --device cuda:0 --resume out/crush12 --steps 500   # deep in a crush

``--resume DIR`` times the steps from a run's checkpoint (``DIR/checkpoint.npz``, written at the end
of a run, on an interrupt, every ``output.checkpoint_interval`` and every
``output.checkpoint_wall_interval``) instead of a fresh bed: the state of a bed deep in a crush, with
its contacts, broken beams and fragments, which a warm-up from an intact bed does not reach. The
run's config is used as it is (its stop force and stop displacement lifted so that the timed steps
are all taken, also from a run that ended at its stop force); ``--warmup`` defaults to 0 then, and
``--grains``, ``--mesh-size``, ``--diameter``, ``--plate-velocity`` and ``--seed`` are the run's.

``--worlds N`` builds N beds (seeds ``--seed + k``) as the worlds of one ensemble model
(:mod:`granwarp.ensemble`) and times their steps together: the tet-steps per second and the bytes
per block are those of all the worlds' blocks (compare with ``--worlds 1`` on the same card).

    python benchmarks/bench.py --device cuda:0 --grains 12 --worlds 64 --steps 500

``--crushed STRAIN`` times the bed of ``--grains`` etc. crushed to that strain first (the plate's
travel over the bed's height, from the plate's start on the highest block to the base): the run that
gets there is kept in ``$GRANWARP_CACHE/bench/crushed_<key>`` (the key covers the bed's config, the
strain and the granwarp version, not the device), and the timing resumes from its checkpoint as
``--resume`` does; a later call with the same bed and strain reuses it. Anyone can reproduce a
crushed-bed figure this way without a saved run.

    python benchmarks/bench.py --device cuda:0 --grains 1000 --mesh-size 0.005 --crushed 0.1 --steps 500

Meshes come from the mesh cache (``$GRANWARP_CACHE``, default ``~/.cache/granwarp``) when gmsh is
absent. Nothing is written but the optional JSON file. Exit code 2 on a bad argument.
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

wp.config.quiet = True
if hasattr(wp, "LOG_ERROR"):  # Warp >= 1.19 logs by level
    wp.config.log_level = wp.LOG_ERROR

#: kernel name (``kernel.key``) -> stage of the table
KERNEL_STAGE = {
    "beam_forces_kernel": "beams",
    "wall_contact_kernel": "wall_contact",
    "contact_filter_kernel": "narrow_filter",
    "block_contact_kernel": "narrow_common_plane",
    "wall_contact_overlap_kernel": "wall_contact",
    "block_contact_overlap_kernel": "narrow_common_plane",
    "motion_kernel": "skin_watch",
    "beam_change_kernel": "skin_watch",
    "freeze_kernel": "skin_watch",
    "step_gate_kernel": "plate_walls",
    "integrate_blocks_kernel": "integration",
    "fragment_motion": "fragment_motion",
    "plate_monitor_kernel": "plate_walls",
    "count_step_kernel": "plate_walls",
    "advance_walls_kernel": "plate_walls",
    "reset_loads_kernel": "load_reset",
    "reset_stats_kernel": "load_reset",
    "read_loads_kernel": "load_reset",
}

#: (key in stage_ms, label in the table); "narrow_phase" is the sum of its two parts
STAGES = [
    ("broad_phase", "broad phase (contact rebuilds)"),
    ("skin_watch", "broad phase: skin watch (every step)"),
    ("narrow_phase", "narrow phase (filter + common plane)"),
    ("narrow_filter", "  contact filter"),
    ("narrow_common_plane", "  common plane + contact law"),
    ("contact_forces", "contact forces"),
    ("beams", "beams"),
    ("wall_contact", "wall contact"),
    ("fragment_motion", "fragment motion (contact dashpot)"),
    ("integration", "integration"),
    ("plate_walls", "plate monitor + wall motion + step gate"),
    ("load_reset", "load sums: reset and readout; contact-statistics reset"),
    ("bookkeeping", "bookkeeping (saves, host reads, memsets)"),
]


class UsageError(Exception):
    """A bad command-line argument (exit code 2)."""


def box_for(grains: int, diameter: float):
    """Inner bounds ``(lower, upper)`` (m) of the square box for ``grains`` spheres of ``diameter`` m:
    ``ceil(sqrt(grains / 4))`` grains wide (plus 2%), as high as the loose lattice plus two grains."""
    across = max(1, math.ceil(math.sqrt(grains / 4.0)))
    side = across * diameter * 1.02
    layers = math.ceil(grains / across**2)
    return [0.0, 0.0, 0.0], [side, side, (1.15 * layers + 2.0) * diameter]


def bed_config(grains: int, diameter: float, mesh_size: float, device: str, plate_velocity: float = 0.5, seed: int = 1, worlds: int = 1) -> dict:
    """The raw (unvalidated) configuration dict of the benchmark bed (``worlds`` > 1: an ensemble of
    that many beds, seeds ``seed + k``, in one model)."""
    lower, upper = box_for(grains, diameter)
    extra = {"ensemble": {"count": worlds}} if worlds > 1 else {}
    return extra | {
        "simulation": {
            "device": device,
            "dt": "auto",
            "duration": 1.0,  # s: never reached, the harness calls advance() itself
            "mass_scaling": 100.0,
            "damping": 0.3,
            "seed": seed,
        },
        "material": {"density": 2400.0, "young": 30.0e9, "poisson": 0.2, "tensile_strength": 3.0e6,
                     "shear_strength": 9.0e6, "friction": 0.5, "restitution": 0.5},
        "grains": {"shape": "sphere", "diameter": diameter, "mesh_size": mesh_size, "settle": True},
        "container": {"kind": "box", "lower": lower, "upper": upper, "friction": 0.3},
        "packing": {"kind": "deposit", "count": grains},
        "plate": {"axis": "z", "velocity": plate_velocity, "friction": 0.3},
        "output": {"frames": 0},
    }


def _arrays_of(obj):
    """Warp arrays held as attributes of ``obj`` (one level into lists, tuples and dicts)."""
    for value in vars(obj).values():
        items = value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple)) else (value,)
        for a in items:
            if isinstance(a, wp.array):
                yield a


def held_array_bytes(sim) -> int:
    """Bytes of every Warp array held by the model, state, control, solver, fragment motion and
    numbering, the solver's fixed-point sums, contacts and broad phase of ``sim`` (views counted once:
    the union of the address ranges). The broad phase's hash grid and Warp's own scratch are native
    allocations, not counted."""
    solver = sim.solver
    owners = [sim.model, sim.state, sim.control, sim, solver, solver.fragments, solver.sums, solver.grain_fragments]
    if sim.contacts is not None:
        owners += [sim.contacts, sim.contacts.broad, sim.contacts.broad.fragment_index]
    spans = sorted({(a.ptr, a.ptr + a.capacity) for o in owners for a in _arrays_of(o) if a.ptr})
    total, end = 0, 0
    for lo, hi in spans:
        if hi > end:
            total += hi - max(lo, end)
            end = hi
    return int(total)


def plate_load(sim) -> float:
    """Force of the bed on the plate (N) in the last step (one host read)."""
    k = sim.model.plate_wall
    if k < 0:
        return 0.0
    force = sim.state.wall_force.numpy()[k].astype(np.float64)
    return float(-np.dot(force, sim.model.host["wall_normal"][k]))


def auto_warmup(cfg, sim) -> int:
    """Warm-up steps for the plate's load to reach the base: the time a compression wave
    (speed ``sqrt(E / (rho mass_scaling))``) takes to cross the bed height 1.5 times, at least 50."""
    m = cfg.material
    speed = math.sqrt(m.young / (m.density * cfg.simulation.mass_scaling))
    height = float(np.ptp(sim.model.host["points"][:, 2]))
    return max(50, math.ceil(1.5 * height / speed / sim.dt))


def timed_pass(sim, steps: int):
    """``steps`` steps of ``sim.advance`` without CUDA graphs, synchronizing around every kernel
    launch and every contact rebuild. Returns ``(seconds, {kernel: s}, {kernel: launches},
    rebuild seconds, contact samples)``; a rebuild's kernels count as the rebuild."""
    dev = sim.model.device
    per_kernel = collections.defaultdict(float)
    launches = collections.Counter()
    rebuild = [0.0]
    samples = []
    inside_build = [False]
    orig_launch = wp.launch
    contacts = sim.contacts

    def launch(kernel, *args, **kw):
        if inside_build[0]:
            return orig_launch(kernel, *args, **kw)
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        r = orig_launch(kernel, *args, **kw)
        wp.synchronize_device(dev)
        per_kernel[kernel.key] += time.perf_counter() - t0
        launches[kernel.key] += 1
        return r

    # every launch through wp.launch, to time it (the solver replays recorded launches otherwise)
    sim.solver.record_launches = False
    patched = []
    if contacts is not None:
        orig_build = contacts.build
        orig_watch = contacts.broad.read_watch

        def build(state):
            wp.synchronize_device(dev)
            inside_build[0] = True
            t0 = time.perf_counter()
            try:
                return orig_build(state)
            finally:
                wp.synchronize_device(dev)
                rebuild[0] += time.perf_counter() - t0
                inside_build[0] = False

        def read_watch():
            out = orig_watch()
            samples.append(contacts.read_stats()[0])
            return out

        contacts.build = build
        contacts.broad.read_watch = read_watch
        patched = [(contacts, "build"), (contacts.broad, "read_watch")]
    # the fragment motion replays recorded launches (no wp.launch): time the whole update
    fragments = sim.solver.fragments
    orig_update = fragments.update

    def update(model, state, index):
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        orig_update(model, state, index)
        wp.synchronize_device(dev)
        per_kernel["fragment_motion"] += time.perf_counter() - t0
        launches["fragment_motion"] += 1

    fragments.update = update
    patched.append((fragments, "update"))
    use_graph = sim._use_graph
    sim._use_graph = False
    wp.launch = launch
    try:
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        done = sim.advance(steps)
        wp.synchronize_device(dev)
        seconds = time.perf_counter() - t0
    finally:
        wp.launch = orig_launch
        sim._use_graph = use_graph
        sim.solver.record_launches = True
        for obj, name in patched:
            delattr(obj, name)  # back to the class's method
    if done != steps:
        raise RuntimeError(f"the instrumented pass took {done} of {steps} steps")
    return seconds, dict(per_kernel), dict(launches), rebuild[0], samples


def stage_breakdown(steps, seconds, per_kernel, rebuild_s):
    """ms per step by stage (dict, keys of :data:`STAGES`; ``contact_forces`` is None: the contact
    law is fused into the common-plane kernel) and the per-kernel ms per step."""
    ms = {key: 0.0 for key, _ in STAGES}
    ms["contact_forces"] = None
    kernels = {}
    other = 0.0
    for key, s in per_kernel.items():
        kernels[key] = s / steps * 1e3
        stage = KERNEL_STAGE.get(key)
        if stage is None:
            other += s
        else:
            ms[stage] += s / steps * 1e3
    ms["broad_phase"] = rebuild_s / steps * 1e3
    ms["narrow_phase"] = ms["narrow_filter"] + ms["narrow_common_plane"]
    attributed = sum(v for k, v in ms.items() if v is not None and k not in ("narrow_phase", "bookkeeping"))
    ms["bookkeeping"] = max(0.0, seconds / steps * 1e3 - attributed)
    ms["unmapped_kernels"] = other / steps * 1e3
    return ms, kernels


def device_memory(dev):
    """``(current, high)`` bytes of the CUDA memory pool, or None where there is no pool."""
    if not dev.is_cuda:
        return None
    if not wp.is_mempool_enabled(dev):
        return None
    return int(wp.get_mempool_used_mem_current(dev)), int(wp.get_mempool_used_mem_high(dev))


def resumed_simulation(run_dir, device):
    """A Simulation continuing the run in ``run_dir`` from its checkpoint on ``device``, with the plate's
    stop rules lifted (a resume-free change); raises UsageError for a folder that is not a run."""
    from granwarp.checkpoint import CHECKPOINT_NAME
    from granwarp.config import load_config
    from granwarp.simulation import resume_simulation

    run_dir = Path(run_dir)
    if not (run_dir / "config.toml").is_file() or not (run_dir / CHECKPOINT_NAME).is_file():
        raise UsageError(f"--resume: {run_dir} holds no config.toml and {CHECKPOINT_NAME} of a granwarp run")
    overrides = [f"simulation.device={device}"]
    if load_config(run_dir / "config.toml").plate is not None:
        overrides += ["plate.stop_force=1.0e30", "plate.stop_displacement=1.0e3"]
    sim = resume_simulation(run_dir, overrides, quiet=True)
    if sim.stopped:
        # the run ended at its stop force: the checkpoint holds the trigger (``stopped``, the state's
        # stop_step and the frozen world), which ``advance`` and the kernels obey; clear it as
        # ``Simulation.run`` does once the force is raised
        sim.release_stop()
    return sim


def crushed_run(grains, mesh_size, strain, device="cpu", diameter=0.04, plate_velocity=0.5, seed=1, log=print, cache_root=None):
    """The run folder of the benchmark bed crushed to ``strain`` (plate travel over the bed's height),
    made on ``device`` or reused from ``cache_root`` (default ``$GRANWARP_CACHE/bench``). The run
    goes to a temporary folder first and is renamed when it has ended, so a folder in the cache is
    always a whole run."""
    import granwarp as gw
    from granwarp import config as config_mod
    from granwarp.mesh import default_cache_dir

    raw = bed_config(grains, diameter, mesh_size, device, plate_velocity, seed)
    keyed = json.loads(json.dumps(raw))
    keyed["simulation"].pop("device")
    text = json.dumps({"bed": keyed, "strain": float(strain), "granwarp": gw.__version__}, sort_keys=True)
    key = hashlib.sha256(text.encode()).hexdigest()[:16]
    root = Path(cache_root) if cache_root is not None else Path(default_cache_dir()) / "bench"
    folder = root / f"crushed_{key}"
    if (folder / "summary.json").is_file():
        log(f"reusing the bed crushed to strain {strain:g}: {folder}")
        return folder
    tmp = root / f".crushed_{key}.{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    root.mkdir(parents=True, exist_ok=True)
    sim = gw.Simulation(config_mod.validate(raw), out_dir=tmp)
    base = float(sim.cfg.container.lower[2])
    height = float(sim.model.host["points"][:, 2].max()) - base
    sim.cfg.plate.stop_displacement = float(strain) * height
    log(f"crushing the bed to strain {strain:g} ({sim.cfg.plate.stop_displacement * 1e3:.3g} mm of a {height * 1e3:.3g} mm bed) on {device}")
    t0 = time.perf_counter()
    sim.run()
    log(f"crushed in {time.perf_counter() - t0:.0f} s ({sim.step_count} steps); kept in {folder}")
    os.replace(tmp, folder)
    return folder


def measure(grains, mesh_size, steps, warmup, device="cpu", diameter=0.04, plate_velocity=0.5, seed=1, log=print,
            resume=None, worlds=1):
    """Build the bed (or continue the run in the folder ``resume`` from its checkpoint), warm up, time
    ``steps`` steps and break them down. Returns the result dict (the JSON's content)."""
    import granwarp as gw
    from granwarp import config as config_mod

    dev = wp.get_device(device)
    wp.synchronize_device(dev)
    mem_before = device_memory(dev)
    t0 = time.perf_counter()
    if resume is None:
        cfg = config_mod.validate(bed_config(grains, diameter, mesh_size, device, plate_velocity, seed, worlds))
        sim = gw.Simulation(cfg)
    else:
        sim = resumed_simulation(resume, device)
        cfg = sim.cfg
        grains = sim.model.grain_count
        diameters = config_mod.grain_diameters(cfg)
        diameter = diameters[0] if len(diameters) == 1 else diameters
        mesh_size, seed = cfg.grains.mesh_size, cfg.simulation.seed
        plate_velocity = cfg.plate.velocity if cfg.plate is not None else None
    setup_s = time.perf_counter() - t0
    model = sim.model
    start_step = sim.step_count
    if warmup == "auto":
        warmup = auto_warmup(cfg, sim) if resume is None else 0
    start = f"from {resume} at step {start_step}" if resume is not None else f"of {grains} grains"
    log(f"built {model.block_count} blocks, {model.beam_count} beams {start} in {setup_s:.1f} s "
        f"(dt {sim.dt:.3g} s); warm-up {warmup} steps")
    t0 = time.perf_counter()
    sim.advance(warmup)
    wp.synchronize_device(dev)
    warm_s = time.perf_counter() - t0
    load_start = plate_load(sim)
    if load_start <= 0.0:
        log("warning: the plate does not press on the bed yet after the warm-up; raise --warmup")
    rebuilds0, freezes0 = sim.rebuilds, sim.freezes
    t0 = time.perf_counter()
    done = sim.advance(steps)
    wp.synchronize_device(dev)
    wall = time.perf_counter() - t0
    if done != steps:
        raise RuntimeError(f"the timed pass took {done} of {steps} steps")
    rebuilds, freezes = sim.rebuilds - rebuilds0, sim.freezes - freezes0
    active_end = sim.contacts.read_stats()[0] if sim.contacts is not None else 0
    mem_after = device_memory(dev)
    held = held_array_bytes(sim)
    rebuilds_i = sim.rebuilds
    seconds, per_kernel, launches, rebuild_s, samples = timed_pass(sim, steps)
    rebuilds_i = sim.rebuilds - rebuilds_i
    rebuild_ms = None
    if sim.contacts is not None:  # one more build from the current state (the list stays valid)
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        sim.contacts.build(sim.state)
        wp.synchronize_device(dev)
        rebuild_ms = (time.perf_counter() - t0) * 1e3
    stage_ms, kernel_ms = stage_breakdown(steps, seconds, per_kernel, rebuild_s)
    contacts = samples + [active_end]
    n = model.block_count
    if mem_before is not None and mem_after is not None:
        peak = mem_after[1] - mem_before[0]
        memory_kind = "cuda mempool high-water mark since before the build"
    else:
        peak = held
        memory_kind = "sum of the Warp arrays held (model, state, control, fixed-point sums, fragments, contacts, broad phase)"
    result = {
        "device": str(dev),
        "device_name": dev.name,
        "warp_version": wp.config.version,
        "grains": grains,
        "worlds": model.world_count,
        "resumed_from": None if resume is None else str(resume),
        "start_step": start_step,
        "broken_beams": int(model.beam_count - sim.state.beam_intact.numpy().sum()),
        "diameter": diameter,
        "mesh_size": mesh_size,
        "block_count": n,
        "beam_count": model.beam_count,
        "dt": sim.dt,
        "steps": steps,
        "warmup": warmup,
        "setup_seconds": setup_s,
        "warmup_seconds": warm_s,
        "wall_seconds": wall,
        "ms_per_step": wall / steps * 1e3,
        "tet_steps_per_second": n * steps / wall if wall > 0 else 0.0,
        "block_contacts": int(contacts[-1]),
        "mean_active_contacts": float(np.mean(contacts)),
        "contact_rebuilds": rebuilds,
        "contact_freezes": freezes,
        "max_candidates": sim.contacts.broad.max_candidates if sim.contacts is not None else 0,
        "candidate_pairs": sim.contacts.broad.total if sim.contacts is not None else 0,
        "candidate_capacity": sim.contacts.broad.capacity if sim.contacts is not None else 0,
        "plate_force_start": load_start,
        "plate_force_end": plate_load(sim),
        "ms_per_rebuild": rebuild_ms,
        "instrumented_rebuilds": rebuilds_i,
        "cuda_graph": bool(sim._use_graph),
        "instrumented_ms_per_step": seconds / steps * 1e3,
        "stage_ms": stage_ms,
        "contact_forces_note": "fused into block_contact_kernel (common plane + contact law in one pass)",
        "kernel_ms": kernel_ms,
        "kernel_launches_per_step": {k: v / steps for k, v in launches.items()},
        "bytes_per_block": peak / n,
        "memory_kind": memory_kind,
        "array_bytes_per_block": held / n,
    }
    if dev.is_cuda:
        result["resident_bytes_per_block"] = (mem_after[0] - mem_before[0]) / n if mem_after and mem_before else None
        result["device_total_memory"] = int(dev.total_memory)
    return result


def table(r) -> str:
    """The printed table of a result dict."""
    lines = [
        (f"device {r['device']} ({r['device_name']}), warp {r['warp_version']}, {r['grains']} grains of "
         + " and ".join(f"{d * 1e3:g}" for d in np.atleast_1d(r["diameter"]))
         + f" mm at mesh {r['mesh_size'] * 1e3:g} mm, dt {r['dt']:.3g} s"
         + (f", {r['worlds']} worlds" if r.get("worlds", 1) > 1 else "")
         + (f", from {r['resumed_from']} at step {r['start_step']} ({r['broken_beams']:,} beams broken at the end)"
            if r["resumed_from"] else "")),
        f"{'block_count':<42}{r['block_count']:>14,}",
        f"{'beam_count':<42}{r['beam_count']:>14,}",
        f"{'mean active contacts':<42}{r['mean_active_contacts']:>14,.0f}",
        f"{'contact rebuilds / freezes in the timed steps':<42}{r['contact_rebuilds']:>9} / {r['contact_freezes']:<3}",
        f"{'ms per contact rebuild':<42}{r['ms_per_rebuild'] or 0.0:>14.3f}",
        f"{'plate load at start / end of timing (N)':<42}{r['plate_force_start']:>9.3g} / {r['plate_force_end']:.3g}",
        f"{'timed steps':<42}{r['steps']:>14}",
        f"{'ms per step (cuda graphs ' + ('on' if r['cuda_graph'] else 'off') + ')':<42}{r['ms_per_step']:>14.3f}",
        f"{'tet-steps per second':<42}{r['tet_steps_per_second']:>14.4g}",
        (f"{'bytes per block (' + ('pool peak' if r['memory_kind'].startswith('cuda') else 'arrays held') + ')':<42}"
         f"{r['bytes_per_block']:>14,.0f}"),
        (f"stage breakdown, instrumented pass (sync per launch, {r['instrumented_rebuilds']} rebuilds): "
         f"{r['instrumented_ms_per_step']:.3f} ms/step"),
    ]
    total = r["instrumented_ms_per_step"]
    for key, label in STAGES:
        v = r["stage_ms"][key]
        if v is None:
            lines.append(f"  {label:<40}{'fused in common plane':>22}")
        else:
            lines.append(f"  {label:<40}{v:>10.3f} ms {100 * v / total if total else 0:>6.1f}%")
    if r["stage_ms"]["unmapped_kernels"] > 0:
        lines.append(f"  (of the bookkeeping, unmapped kernels: {r['stage_ms']['unmapped_kernels']:.3f} ms)")
    return "\n".join(lines)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", help="Warp device: cpu, cuda:0, ...")
    p.add_argument("--grains", type=int, default=1, help="number of grains N (1 to ~1000)")
    p.add_argument("--mesh-size", type=float, default=0.005, help="gmsh element size (m)")
    p.add_argument("--diameter", type=float, default=0.04, help="grain diameter (m)")
    p.add_argument("--steps", type=int, default=100, help="timed steps K")
    p.add_argument("--warmup", default="auto",
                   help="steps W before the timing, or 'auto': until the plate's load wave has crossed the bed 1.5 times")
    p.add_argument("--plate-velocity", type=float, default=0.5, help="plate speed (m/s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", type=Path, default=None, help="write the figures to this JSON file")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="time the steps from the checkpoint of the run in DIR (a bed deep in a crush) instead of a fresh bed")
    p.add_argument("--worlds", type=int, default=1, metavar="N",
                   help="step N beds (seeds --seed + k) as the worlds of one ensemble model; the figures are of all of them")
    p.add_argument("--crushed", type=float, default=None, metavar="STRAIN",
                   help="time the bed crushed to this strain (plate travel over bed height, 0 to 1), made first or reused from the cache")
    a = p.parse_args(argv)
    if a.crushed is not None:
        if not (math.isfinite(a.crushed) and 0.0 < a.crushed < 1.0):
            raise UsageError(f"--crushed must be a strain between 0 and 1 (got {a.crushed})")
        if a.resume is not None:
            raise UsageError("--crushed and --resume both say where the bed comes from: give one")
    if a.worlds < 1:
        raise UsageError(f"--worlds must be at least 1 (got {a.worlds})")
    if a.worlds > 1 and (a.resume is not None or a.crushed is not None):
        raise UsageError("--worlds builds fresh beds: leave out --resume and --crushed")
    if a.grains < 1:
        raise UsageError(f"--grains must be at least 1 (got {a.grains})")
    if a.steps < 1:
        raise UsageError(f"--steps must be at least 1 (got {a.steps})")
    if a.warmup != "auto":
        try:
            a.warmup = int(a.warmup)
        except ValueError:
            raise UsageError(f"--warmup must be a whole number of steps or 'auto' (got {a.warmup!r})") from None
        if a.warmup < 0:
            raise UsageError(f"--warmup must be 0 or more (got {a.warmup})")
    for name in ("mesh_size", "diameter", "plate_velocity"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0.0):
            raise UsageError(f"--{name.replace('_', '-')} must be a positive number (got {v})")
    if a.mesh_size >= a.diameter:
        raise UsageError(f"--mesh-size ({a.mesh_size:g} m) must be smaller than --diameter ({a.diameter:g} m)")
    try:
        wp.get_device(a.device)
    except (ValueError, RuntimeError):
        raise UsageError(f"--device '{a.device}' is not available here (devices: {', '.join(d.alias for d in wp.get_devices())})") from None
    return a


def main(argv=None) -> int:
    """Run the benchmark; return the exit code (0, or 2 for a bad argument or configuration)."""
    from granwarp.errors import GranwarpError

    try:
        a = parse_args(argv)
        log = lambda s: print(s, file=sys.stderr)  # noqa: E731
        resume = a.resume
        if a.crushed is not None:
            resume = crushed_run(a.grains, a.mesh_size, a.crushed, a.device, a.diameter, a.plate_velocity, a.seed, log=log)
        r = measure(a.grains, a.mesh_size, a.steps, a.warmup, a.device, a.diameter, a.plate_velocity, a.seed,
                    log=log, resume=resume, worlds=a.worlds)
        r["crushed_strain"] = a.crushed
    except (UsageError, GranwarpError) as e:
        print(f"bench: {e}", file=sys.stderr)
        return 2
    print(table(r))
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
