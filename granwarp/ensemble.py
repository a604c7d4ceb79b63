"""An ensemble run: the realisations of a scene stepped as the worlds of one model, each recorded as a run.

A configuration with an ``[ensemble]`` section (``count = N``: seeds ``simulation.seed + k``, or
``seeds = [...]``) builds one :class:`granwarp.Model` holding every realisation as a world
(:func:`granwarp.scene.build_scene`): the same kernel launches step them all, no contact crosses
worlds, and each world stops on its own rule (``plate.stop_force``, ``plate.stop_displacement``)
and then stays as it was while the others go on. On the CPU world ``k`` is bit-identical to the
single run of its seed at the ensemble's time step (the smallest of the worlds' with
``dt = "auto"``).

Python API::

    import granwarp as gw
    cfg = gw.load_config("examples/crush_single.toml", overrides=["ensemble.count=4"])
    result = gw.Ensemble(cfg, out_dir="out/crush4").run()
    print(result.summary["peak_plate_force"])        # mean, std, ci95 and the per-world values

Outputs in ``DIR``: ``world_NNN/`` with the files of a run of its own (history, frames, fragments,
sieves, summary), ``ensemble.csv`` (every history column's mean, standard deviation and 95%
interval of the mean across the worlds, on a common plate-displacement grid for plate runs, else
on the rows' times), ``ensemble_sieve.csv`` and ``ensemble_sieve_by_height.csv`` (the same of the
worlds' sieve curves, by parent-grain layer and by height, per aperture), ``ensemble_summary.json`` (``world_count``, the seeds, and each numeric figure
of the worlds' summaries with its mean, standard deviation, 95% interval and values) and, for a
plate run, ``ensemble_load_displacement.png`` (every world and the band).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from . import config as config_mod
from .checkpoint import CHECKPOINT_NAME, check_resume_config, load_checkpoint, read_checkpoint, save_checkpoint
from .config import Config, load_config
from .crush import PlateRig
from .diagnostics import energy_reference
from .errors import ConfigError, GranwarpError
from .output import atomic_write_text, have_matplotlib, read_history, write_json
from .progress import Progress
from .recorder import Recorder, config_header
from .reports import plot_ensemble_load_displacement
from .scene import ensemble_worlds, world_config
from .simulation import Simulation, steps_on_grid
from .worlds import WorldContacts, world_model, world_ranges, world_state

#: two-sided 95% quantiles of Student's t by degrees of freedom (1-30); beyond, interpolated in 1/df to 1.96
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t975(df: int) -> float:
    """The 97.5% quantile of Student's t with ``df`` degrees of freedom (table to 30, then 1/df to 1.960)."""
    if df < 1:
        return float("nan")
    if df <= 30:
        return _T975[df - 1]
    return 1.960 + (2.042 - 1.960) * 30.0 / df


def interval(values) -> dict:
    """Mean, sample standard deviation and 95% interval of the mean (Student's t) of ``values``
    (NaNs left out); ``count`` of those used."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return {"mean": float("nan"), "std": float("nan"), "ci95": [float("nan"), float("nan")], "count": 0}
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    half = t975(n - 1) * std / math.sqrt(n) if n > 1 else float("nan")
    return {"mean": mean, "std": std, "ci95": [mean - half, mean + half], "count": n}


class WorldRun:
    """One world of an ensemble as the recorder sees a run: the world's model and state views, its
    contacts, plate rig, configuration (its seed), output folder and frame list; ``step_count`` and
    ``time`` stop at the world's last step."""

    def __init__(self, sim: Simulation, world: int, seed: int, out_dir, overrides: dict | None = None):
        self.sim = sim
        self.world = world
        self.seed = seed
        #: the world's varied values (``ensemble.vary``: ``section.key`` -> value; empty without)
        self.overrides = dict(overrides or {})
        self.model = world_model(sim.model, world)
        varied = {k.split(".", 1)[1]: v for k, v in self.overrides.items() if k.startswith("material.")}
        if varied:  # the world's own material, as a run of its own has it
            self.model.material = dataclasses.replace(self.model.material, **varied)
        self.state = world_state(sim.model, sim.state, world)
        self.contacts = WorldContacts(sim.contacts, world) if sim.contacts is not None else None
        self.control = sim.control
        self.cfg = world_config(sim.cfg, seed, self.overrides)
        g0, g1 = world_ranges(sim.model, world)["grain"]
        self.rig = PlateRig(self.cfg, self.model, sim.grain_diameter[g0:g1])
        self.dt = sim.dt
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.material_source = sim.material_source
        self.deposit = sim.world_deposits[world] if sim.world_deposits else None
        self.energy_reference = energy_reference(self.model, self.state, sim.dt)
        self.resumed = False
        self.pvd = []
        self.frame_index = 0
        #: the world's last step once it stopped (None while it steps), and why it stopped
        self.final_step = None
        self.stop_reason = None
        #: True once its last history row is written
        self.finished = False

    @property
    def step_count(self) -> int:
        return self.sim.step_count if self.final_step is None else self.final_step

    @property
    def time(self) -> float:
        return self.step_count * self.dt

    @property
    def stepping_seconds(self) -> float:
        return self.sim.stepping_seconds

    @property
    def rebuilds(self) -> int:
        return self.sim.rebuilds

    @property
    def freezes(self) -> int:
        return self.sim.freezes


@dataclass
class EnsembleResult:
    """What a finished ensemble leaves: its folder, the per-world summaries and the ensemble's summary."""

    out_dir: Path | None
    summary: dict
    world_summaries: list
    #: True when the run stopped early on request (Ctrl-C / SIGTERM): the worlds' histories and frames so
    #: far and the checkpoint are written, no summaries (:func:`resume_ensemble` goes on)
    interrupted: bool = False


class Ensemble:
    """The worlds of one ``[ensemble]`` configuration, stepped together (see the module).

    ``sim``: the :class:`granwarp.Simulation` that steps the ensemble's model; ``worlds``: one
    :class:`WorldRun` per world, in world order."""

    def __init__(self, cfg: Config, out_dir=None, device: str | None = None, quiet: bool = True):
        if cfg.ensemble is None:
            raise ConfigError("granwarp.Ensemble needs an [ensemble] section (ensemble.count or ensemble.seeds)")
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.quiet = quiet
        self.sim = Simulation(cfg, out_dir=None, device=device, quiet=quiet)
        self.cfg = self.sim.cfg
        layout = ensemble_worlds(self.cfg)
        self.seeds = [seed for seed, _ in layout]
        out = self.out_dir
        self.worlds = [
            WorldRun(self.sim, k, seed, out / f"world_{k:03d}" if out is not None else None, over) for k, (seed, over) in enumerate(layout)
        ]
        self.sim.ensemble = self
        #: True when the state came from a checkpoint (:func:`resume_ensemble`)
        self.resumed = False

    def world_extra(self) -> list:
        """The worlds' bookkeeping a checkpoint keeps (JSON-able)."""
        return [
            {"final_step": w.final_step, "stop_reason": w.stop_reason, "finished": w.finished, "pvd": [[t, n] for t, n in w.pvd],
             "frame_index": w.frame_index, "rig_warned": w.rig.warned, "energy_reference": dict(w.energy_reference)}
            for w in self.worlds
        ]

    def set_world_extra(self, worlds: list):
        """Put back what :meth:`world_extra` returned."""
        if len(worlds) != len(self.worlds):
            raise ConfigError(f"the checkpoint holds {len(worlds)} worlds, the ensemble {len(self.worlds)}: resume with the same [ensemble]")
        for w, e in zip(self.worlds, worlds):
            w.final_step = e["final_step"]
            w.stop_reason = e["stop_reason"]
            w.finished = bool(e["finished"])
            w.pvd = [(float(t), str(n)) for t, n in e["pvd"]]
            w.frame_index = int(e["frame_index"])
            w.rig.warned = bool(e["rig_warned"])
            w.energy_reference = {k: float(v) for k, v in e["energy_reference"].items()}
            w.resumed = True

    def _update_stops(self):
        """Mark the worlds that stopped in the last chunk: their last step and the reason."""
        active = self.sim.state.world_active.numpy()
        stop = self.sim.state.stop_step.numpy()
        limit = self.sim.control.world_step_limit.numpy()
        for k, run in enumerate(self.worlds):
            if run.final_step is None and active[k] == 0:
                if stop[k] >= 0:
                    run.final_step, run.stop_reason = int(stop[k]), "stop_force"
                else:
                    run.final_step, run.stop_reason = int(limit[k]), "stop_displacement"

    def run(self) -> EnsembleResult:
        """Run every world to its stop or ``simulation.duration``; write the outputs (see the module)."""
        sim = self.sim
        total = sim.total_steps()
        last_reason = "stop_displacement" if sim._stops_on_travel() else "duration"
        every = sim.history_every()
        frames = self.cfg.output.frames
        frame_every = steps_on_grid(total / frames, every) if frames else 0
        if self.resumed and all(run.finished for run in self.worlds):
            raise ConfigError("every world of this ensemble has stopped already (at its stop rule): there is nothing to go on with")
        if self.resumed and sim.step_count >= total:
            raise ConfigError(
                f"simulation.duration = {self.cfg.simulation.duration:g} s: the ensemble already reached t = {sim.time:.6g} s "
                f"(step {sim.step_count}); pass --set simulation.duration=... beyond it to go on"
            )
        out = self.out_dir
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            atomic_write_text(out / "config.toml", config_header(sim.material_source) + config_mod.dumps(self.cfg))
        recorders = [Recorder(run) for run in self.worlds]
        for rec in recorders:
            rec.open()
        interval = self.cfg.output.checkpoint_interval
        checkpoint_every = steps_on_grid(interval / sim.dt, every) if interval else 0
        wall_interval = float(self.cfg.output.checkpoint_wall_interval or 0.0)
        last_checkpoint = time.monotonic()
        progress = Progress(sim.model.block_count, sim.stop_fraction, quiet=self.quiet)

        def broken():
            return int(sim.model.beam_count - sim.state.beam_intact.numpy().sum())

        def record(run, rec, last):
            for r in self.worlds:
                r.rig.current_speed = float(sim.world_current_speed[r.world])
            rec.row()
            if frame_every and (run.step_count % frame_every == 0 or last):
                if not run.pvd or run.pvd[-1][0] != run.time:
                    rec.frame()

        interrupted = False
        try:
            if not self.resumed:
                for run, rec in zip(self.worlds, recorders):
                    record(run, rec, False)
            progress.start(sim.step_count)
            while sim.step_count < total and not sim.stopped:
                target = min(total, (sim.step_count // every + 1) * every)
                t0 = time.perf_counter()
                sim.advance(target - sim.step_count)
                wp.synchronize_device(sim.model.device)
                sim.stepping_seconds += time.perf_counter() - t0
                self._update_stops()
                for run, rec in zip(self.worlds, recorders):
                    if run.finished:
                        continue
                    if run.final_step is not None:
                        record(run, rec, True)
                        run.finished = True
                    elif sim.step_count == target:
                        record(run, rec, sim.step_count == total)
                if out is not None and sim.step_count == target and sim.step_count < total and not sim.stopped:
                    on_interval = checkpoint_every and sim.step_count % checkpoint_every == 0
                    if on_interval or (wall_interval > 0.0 and time.monotonic() - last_checkpoint >= wall_interval):
                        save_checkpoint(out / CHECKPOINT_NAME, sim)
                        last_checkpoint = time.monotonic()
                progress.update(sim.step_count, sim.time, sim.stepping_seconds, broken)
                if sim.stop_requested and sim.step_count < total and not sim.stopped:
                    interrupted = True
                    break
            progress.update(sim.step_count, sim.time, sim.stepping_seconds, broken, force=True)
        finally:
            for rec in recorders:
                rec.close()
            progress.close()
        if out is not None:
            save_checkpoint(out / CHECKPOINT_NAME, sim)
        if interrupted:
            return EnsembleResult(self.out_dir, {"steps": sim.step_count, "world_count": len(self.worlds)}, [], interrupted=True)
        summaries = []
        for run, rec in zip(self.worlds, recorders):
            if run.final_step is None:
                run.stop_reason = last_reason
            summary = rec.finish(run.stop_reason)
            summary["seed"] = run.seed
            if run.out_dir is not None:
                write_json(run.out_dir / "summary.json", summary)
            summaries.append(summary)
        groups = self.groups()
        summary = grouped_summary(summaries, self.seeds, run_figures(sim), groups, self.cfg.ensemble.vary or {})
        if self.out_dir is not None:
            write_json(self.out_dir / "ensemble_summary.json", summary)
            for g, (_, members) in enumerate(groups):
                self._write_group(members, "" if len(groups) == 1 else f"_{g:02d}")
        return EnsembleResult(self.out_dir, summary, summaries)

    def groups(self) -> list:
        """:func:`world_groups` of this ensemble's worlds."""
        return world_groups([(run.seed, run.overrides) for run in self.worlds])

    def _write_group(self, members: list, suffix: str):
        """The ensemble tables and picture of the worlds ``members``, their names ending in ``suffix``."""
        worlds = [self.worlds[k] for k in members]
        write_group_files(self.out_dir, [run.out_dir for run in worlds], worlds[0].overrides, self.sim.rig.active, suffix)


def world_groups(layout: list) -> list:
    """``(overrides, world indices)`` per group of the worlds ``layout`` (``(seed, overrides)`` each,
    :func:`granwarp.scene.ensemble_worlds`): one group of all without ``ensemble.vary``, else one per
    varied value (in the order of its values)."""
    groups = {}
    for k, (_, over) in enumerate(layout):
        groups.setdefault(tuple(sorted(over.items())), []).append(k)
    return [(dict(key), members) for key, members in groups.items()]


def write_group_files(out: Path, world_dirs: list, overrides: dict, plate_run: bool, suffix: str = ""):
    """Write ``ensemble{suffix}.csv``, the sieve bands and, for a plate run, the load-displacement
    band picture into ``out`` from the run folders ``world_dirs`` of one group of worlds (their
    varied values ``overrides``, named in the picture's title when ``suffix`` is set)."""
    histories = [read_history(Path(d) / "history.csv") for d in world_dirs]
    write_ensemble_csv(out / f"ensemble{suffix}.csv", histories)
    for name in ("sieve", "sieve_by_height"):
        tables = [Path(d) / f"{name}.csv" for d in world_dirs]
        if all(t.is_file() for t in tables):
            write_ensemble_csv(out / f"ensemble_{name}{suffix}.csv", [read_history(t) for t in tables], axis="aperture_mm")
    if plate_run and have_matplotlib():
        title = out.name + (f" ({', '.join(f'{k} = {v:g}' for k, v in overrides.items())})" if suffix else "")
        plot_ensemble_load_displacement(histories, out / f"ensemble_load_displacement{suffix}.png", title=title)


def run_figures(sim) -> dict:
    """The ensemble-wide figures of ``ensemble_summary.json`` for the model ``sim`` steps: its size,
    step, steps and timing."""
    model = sim.model
    return {
        "block_count": model.block_count,
        "beam_count": model.beam_count,
        "dt": sim.dt,
        "steps": sim.step_count,
        "wall_seconds": sim.stepping_seconds,
        "tet_steps_per_second": model.block_count * sim.step_count / sim.stepping_seconds if sim.stepping_seconds > 0 else 0.0,
    }


def grouped_summary(summaries: list, seeds: list, figures: dict, groups: list, vary: dict) -> dict:
    """``ensemble_summary.json`` of worlds with the per-world ``summaries`` and ``seeds``: one
    :func:`ensemble_summary` of all, or with ``ensemble.vary`` (``groups``: ``(overrides, world
    indices)`` per varied value, more than one) one per group under ``groups``."""
    if len(groups) == 1:
        return ensemble_summary(summaries, seeds, figures)
    summary = ensemble_summary([], seeds, figures)
    summary["world_count"] = len(summaries)
    summary["vary"] = dict(vary)
    summary["groups"] = [
        dict(ensemble_summary([summaries[k] for k in members], [seeds[k] for k in members], figures), vary=value, worlds=members)
        for value, members in groups
    ]
    return summary


def is_ensemble_folder(run_dir) -> bool:
    """True when ``run_dir`` holds an ensemble's outputs (its ``config.toml`` has an ``[ensemble]``)."""
    path = Path(run_dir) / "config.toml"
    if not path.is_file():
        return False
    try:
        return load_config(path).ensemble is not None
    except GranwarpError:
        return False


def resume_ensemble(run_dir, overrides=(), quiet=True) -> Ensemble:
    """An :class:`Ensemble` ready to continue the ensemble in ``run_dir`` from its checkpoint (the
    config is ``run_dir/config.toml`` with ``overrides``, which may change only what a resume may,
    :data:`granwarp.checkpoint.RESUME_FREE_KEYS`); ``run()`` then appends to the worlds' outputs."""
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT_NAME
    data = read_checkpoint(path)
    cfg = load_config(run_dir / "config.toml", overrides)
    check_resume_config(str(data["config"]), cfg, path)
    ensemble = Ensemble(cfg, out_dir=run_dir, quiet=quiet)
    load_checkpoint(path, ensemble.sim, data)
    ensemble.sim.resumed = True
    ensemble.resumed = True
    return ensemble


def ensemble_summary(summaries: list, seeds: list, figures: dict) -> dict:
    """``ensemble_summary.json``: the worlds' count and seeds, the ensemble-wide ``figures`` (size and
    timing, :func:`run_figures`), and each numeric figure of the worlds' summaries (top level and one
    level of nesting, ``a.b``) with its :func:`interval` and per-world ``values``."""
    out = {"world_count": len(summaries), "seeds": list(seeds), **figures, "figures": {}}
    flat = [_flatten(s) for s in summaries]
    keys = [k for k in flat[0] if all(k in f for f in flat)] if flat else []
    for key in keys:
        values = [f[key] for f in flat]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            out["figures"][key] = dict(interval(values), values=values)
    return out


def _flatten(summary: dict) -> dict:
    out = {}
    for k, v in summary.items():
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            out[k] = v
    return out


def write_ensemble_csv(path, histories: list, axis: str | None = None):
    """``ensemble.csv``: each history column's ``_mean``, ``_std``, ``_ci95_low`` and ``_ci95_high``
    across the worlds (``histories``: one dict of column arrays per world), with ``world_count`` (the
    worlds that reached the row). Plate runs are put on a common grid of plate displacement (m, the
    rows' mean spacing, up to the largest travel; each world linearly interpolated within its own
    travel), other runs on the rows' times; ``axis``: another column the tables share exactly (for
    the sieve tables, ``aperture_mm``)."""
    plate = axis is None and all("plate_displacement" in h for h in histories)
    axis = axis or ("plate_displacement" if plate else "time")
    columns = [c for c in histories[0] if c != axis and all(c in h for h in histories)]
    if plate:
        travel = [np.asarray(h[axis], dtype=np.float64) for h in histories]
        spacing = np.nanmedian([np.median(np.diff(t)) for t in travel if len(t) > 1] or [0.0])
        top = max(float(np.nanmax(t)) for t in travel)
        grid = np.arange(0.0, top + 0.5 * spacing, spacing) if spacing > 0 else np.array([0.0])
        values = {}
        for c in columns:
            rows = []
            for t, h in zip(travel, histories):
                order = np.argsort(t, kind="stable")
                y = np.interp(grid, t[order], np.asarray(h[c], dtype=np.float64)[order], left=np.nan, right=np.nan)
                rows.append(y)
            values[c] = np.array(rows)
    else:
        times = [np.asarray(h[axis], dtype=np.float64) for h in histories]
        grid = np.unique(np.concatenate(times))
        values = {}
        for c in columns:
            rows = []
            for t, h in zip(times, histories):
                y = np.full(len(grid), np.nan)
                y[np.searchsorted(grid, t)] = np.asarray(h[c], dtype=np.float64)
                rows.append(y)
            values[c] = np.array(rows)
    header = [axis, "world_count"] + [f"{c}_{s}" for c in columns for s in ("mean", "std", "ci95_low", "ci95_high")]
    lines = [",".join(header)]
    for r, x in enumerate(grid):
        stats = [interval(values[c][:, r]) for c in columns]
        count = stats[0]["count"] if stats else len(histories)
        cells = [repr(float(x)), str(count)]
        for st in stats:
            cells += [repr(st["mean"]), repr(st["std"]), repr(st["ci95"][0]), repr(st["ci95"][1])]
        lines.append(",".join(cells))
    atomic_write_text(path, "\n".join(lines) + "\n")
