"""A run: step a scene, record it, checkpoint it, resume it.

Python API::

    import granwarp as gw
    cfg = gw.load_config("examples/drop_20cm.toml", overrides=["simulation.duration=2e-4"])
    sim = gw.Simulation(cfg, out_dir="out/drop")
    result = sim.run()
    print(result.summary["broken_beams"], result.summary["tet_steps_per_second"])
    history = gw.read_history(result.out_dir / "history.csv")

The scene comes from :func:`granwarp.scene.build_scene`, the outputs go through
:class:`granwarp.recorder.Recorder`. A run writes ``DIR/checkpoint.npz`` at its end, every
``output.checkpoint_interval`` (simulated time) and every ``output.checkpoint_wall_interval``
(wall-clock time, default 10 minutes); :func:`resume_simulation` continues it exactly. Setting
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

from .checkpoint import (
    CHECKPOINT_NAME,
    check_resume_config,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from .config import Config, load_config
from .contacts import Contacts
from .crush import PlateRig
from .diagnostics import energy_reference
from .errors import ConfigError, GranwarpError
from .fpu import flush_subnormals
from .model import NO_STEP_LIMIT
from .progress import Progress
from .recorder import Recorder
from .scene import build_scene, choose_dt, ensemble_worlds
from .solver import Solver


@dataclass
class RunResult:
    """What a finished run leaves: the output folder and the summary dict (also in summary.json)."""

    out_dir: Path | None
    summary: dict
    #: True when the run stopped early on request (Ctrl-C / SIGTERM): a checkpoint was written and
    #: ``summary`` holds only ``steps``, ``simulated_time``, ``duration`` and ``checkpoint``
    interrupted: bool = False


def steps_on_grid(steps: float, every: int) -> int:
    """``steps`` rounded up to a whole number (>= 1) of ``every`` steps."""
    return every * max(1, math.ceil(steps / every - 1e-9))


class Simulation:
    """One run of a resolved configuration (see :func:`granwarp.load_config`)."""

    def __init__(self, cfg: Config, out_dir=None, device: str | None = None, quiet: bool = True, scene=None):
        """``scene``: a :class:`granwarp.Scene` built already on the device (for instance by
        :func:`granwarp.scene.build_worlds`: worlds of configurations that differ in more than the
        seed), instead of the one of ``cfg``; ``cfg`` is then its ``config``."""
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
        if scene is None:
            scene = build_scene(cfg, self.device)
        #: the configuration as run: the beam parameters resolved (:attr:`granwarp.scene.Scene.config`)
        self.cfg = cfg = scene.config
        self.model = scene.model
        #: where the beam parameters came from, and the deposit's figures (None without a deposit)
        self.material_source = scene.material_source
        self.deposit = scene.deposit
        #: the scene's per-world figures: deposits (one per world) and the grains' diameters (G,) m
        self.world_deposits = scene.world_deposits
        self.grain_diameter = scene.grain_diameter
        self.dt = choose_dt(cfg, self.model)
        self.solver = Solver(self.model)
        self.state = self.model.state()  # with the grains' initial velocities
        self.control = self.model.control()
        #: the start state's terms of the energy budget (:func:`granwarp.diagnostics.energy_reference`)
        self.energy_reference = energy_reference(self.model, self.state, self.dt)
        self.rig = PlateRig(cfg, self.model, scene.grain_diameter)
        #: the control's plate velocity may differ from ``rig.current_speed`` (m/s, the one value of the
        #: plate speed); during ``plate.ramp_time`` the speed is set before each chunk of steps (chunks
        #: then last at most 1/32 of the ramp), from the chunk's mid time
        self._plate_speed_stale = True
        #: each world's plate speed at full speed (m/s: its plate.velocity, ``ensemble.vary``), and now
        worlds = ensemble_worlds(cfg)
        if self.rig.active and len(worlds) == self.model.world_count:
            self.world_plate_speed = np.array([float(over.get("plate.velocity", self.rig.speed)) for _, over in worlds])
        else:
            self.world_plate_speed = np.full(self.model.world_count, self.rig.speed if self.rig.active else 0.0)
        self.world_current_speed = np.zeros(self.model.world_count)
        if self.rig.active:
            self._set_plate_speed(self.rig.speed_at(0.0))  # the full speed without a ramp
        #: the plate load reached plate.stop_force (the run ends)
        self.stopped = False
        self._use_graph = bool(cfg.simulation.cuda_graph) and self.model.device.is_cuda
        self._graph = None
        self._graph_key = None
        # an ensemble reads its worlds' stops after every chunk (each world freezes on the device)
        self._stop_watch = self.model.plate_stop_force < 1.0e38 or self.model.world_count > 1
        if self.model.world_count > 1 and self.rig.active and cfg.plate.stop_displacement is not None:
            limits = [max(1, min(travel, NO_STEP_LIMIT)) for travel in self._world_travel_steps()]
            self.control.world_step_limit.assign(np.array(limits, dtype=np.int32))
        #: steps a chunk may take before the skin (and the stop force) is checked
        self._chunk_limit = 64
        self.contacts = None
        if cfg.simulation.block_contact:
            self.contacts = Contacts(self.model)
            self.contacts.build(self.state)
        self.rebuilds = 0
        self.freezes = 0
        self.step_count = 0
        self.time = 0.0
        #: set (e.g. by a signal handler) to stop the run at the end of the current chunk of steps
        self.stop_requested = False
        #: True when the state came from a checkpoint (:func:`resume_simulation`)
        self.resumed = False
        #: wall seconds spent stepping, over every part of a resumed run
        self.stepping_seconds = 0.0
        #: frames written so far, and the ``frames.pvd`` entries [(time s, file)]
        self.frame_index = 0
        self.pvd = []
        self._history_every = None
        self._total_steps = None
        #: the :class:`granwarp.Ensemble` recording this simulation's worlds (None: a run of its own):
        #: checkpoints keep its worlds' bookkeeping (``world_extra`` / ``set_world_extra``)
        self.ensemble = None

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
            "freezes": self.freezes,
            "chunk_limit": getattr(self, "_chunk_limit", None),
            "history_every": self._history_every,
            "frame_index": self.frame_index,
            "pvd": [[t, name] for t, name in self.pvd],
            "stepping_seconds": self.stepping_seconds,
            "stopped": self.stopped,
            "rig_warned": self.rig.warned,
            "energy_reference": dict(self.energy_reference),
            "worlds": self.ensemble.world_extra() if self.ensemble is not None else None,
        }

    def set_extra_state(self, extra: dict):
        """Restore what :meth:`extra_state` returned (the checkpoint loader calls it last)."""
        self.step_count = int(extra["step"])
        self.time = self.step_count * self.dt
        self.rebuilds = int(extra["rebuilds"])
        self.freezes = int(extra.get("freezes", extra.get("redos", 0)))
        if extra.get("chunk_limit") is not None:
            self._chunk_limit = int(extra["chunk_limit"])
        self._history_every = extra.get("history_every")
        self.frame_index = int(extra["frame_index"])
        self.pvd = [(float(t), str(name)) for t, name in extra["pvd"]]
        self.stepping_seconds = float(extra["stepping_seconds"])
        self.stopped = bool(extra["stopped"])
        # the control's plate velocity came from the checkpoint: let the next chunk set it afresh
        self._plate_speed_stale = True
        self.rig.warned = bool(extra["rig_warned"])
        self.energy_reference = {k: float(v) for k, v in extra["energy_reference"].items()}
        if self.ensemble is not None:
            if not extra.get("worlds"):
                raise ConfigError("the checkpoint is of a single run, not of an ensemble: resume it without [ensemble]")
            self.ensemble.set_world_extra(extra["worlds"])

    def stop_fraction(self) -> float:
        """How far the run is toward its stop criterion, 0..1 (the progress bar shows it): the
        largest of the fraction of the steps to run (duration or plate.stop_displacement) and the
        plate's peak load over ``plate.stop_force``."""
        total = self._total_steps or max(1, math.ceil(self.cfg.simulation.duration / self.dt - 1e-9))
        fraction = self.step_count / total
        if self._stop_watch:
            # an ensemble stops with its last world: the least loaded one
            fraction = max(fraction, float(self.state.plate_peak_force.numpy().min()) / self.model.plate_stop_force)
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
                self.solver.prepare(self.contacts)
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
        """Set the plate to move at ``speed`` (m/s, a value of ``rig.speed_at``) along its normal; every
        world's plate at its own speed scaled alike (:attr:`world_plate_speed`)."""
        if self._plate_speed_stale or speed != self.rig.current_speed:
            plates = self.model.host["world_plate_wall"]
            own = self.world_plate_speed
            # full speed: each world's own value, exactly; in the ramp the worlds at the base speed take
            # ``speed`` itself, the others theirs scaled alike
            speeds = own if speed == self.rig.speed else np.where(own == self.rig.speed, speed, own * (speed / self.rig.speed))
            v = self.control.wall_velocity.numpy()
            v[plates] = self.model.host["wall_normal"][plates] * speeds[:, None]
            self.control.wall_velocity.assign(v)
            self.rig.current_speed = speed
            self.world_current_speed = np.asarray(speeds, dtype=np.float64)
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
        steps run in chunks, and after each chunk the device's step counter, the broad phase's motion
        watch and the worlds' stops are read once:
          - the step itself freezes every world once some vertex may have moved more than half the
            skin since the last build (no step runs on a list that may miss a contact): the chunk
            then took fewer steps, the candidates are rebuilt (which lets the worlds step again) and
            the next chunk is shorter;
          - a world whose plate load reached ``plate.stop_force`` stopped on the device at that step,
            and the step counter counts only steps that some world took: a one-world run ends at its
            stop step (``self.stopped``), an ensemble when its last world stopped;
          - if a beam broke or the motion passed a quarter skin, the candidates are rebuilt.

        When :attr:`stop_requested` is set the advance ends after the current chunk (where an
        uninterrupted run would go on with the same state and chunk length).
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
        # the device's step counter, read once here and after each chunk (the steps some world took)
        counted = int(self.state.step_counter.numpy()[0])
        while done < steps and not self.stopped:
            n = self._ramp(min(steps - done, self._chunk_limit))
            start = self.step_count
            self._steps(n)
            now = int(self.state.step_counter.numpy()[0])
            taken, counted = now - counted, now
            motion, beams_changed = broad.read_watch() if broad is not None else (0.0, False)
            frozen = broad is not None and motion > 0.5 * broad.skin
            done += taken
            self.step_count = start + taken
            self.time = self.step_count * self.dt
            if broad is not None and (motion > 0.25 * broad.skin or beams_changed):
                # also lets the worlds the skin watch froze step again
                self.contacts.build(self.state)
                self.rebuilds += 1
            if frozen:
                self.freezes += 1
                self._chunk_limit = max(1, n // 2)
            elif broad is None:
                self._chunk_limit = min(4096, 2 * self._chunk_limit)
            else:
                rate = motion / max(taken, 1)
                self._chunk_limit = int(max(1, min(4096, 0.4 * broad.skin / rate))) if rate > 0.0 else min(4096, 2 * self._chunk_limit)
            if self._stop_watch and self.model.world_count > 1:
                # each world froze at its own stop on the device: the ensemble stops with the last
                if not self.state.world_active.numpy().any():
                    self.stopped = True
            elif self._stop_watch and int(self.state.stop_step.numpy()[0]) >= 0:
                self.stopped = True
            if self.stop_requested:
                break
        return done

    def _world_travel_steps(self) -> list:
        """Steps each world's plate takes to travel ``plate.stop_displacement`` at its own speed."""
        distance = self.cfg.plate.stop_displacement
        return [self.rig.steps_to_travel(distance, self.dt, speed=float(v)) for v in self.world_plate_speed]

    def release_stop(self):
        """Clear the stop-force trigger of a run that stopped at it (``stopped``, the state's
        ``stop_step`` and ``world_active``), so that it steps on (after ``plate.stop_force`` was raised)."""
        self.stopped = False
        self.state.stop_step.fill_(-1)
        self.state.world_active.fill_(1)

    def _stops_on_travel(self) -> bool:
        """True when ``plate.stop_displacement`` ends the run (every world's plate) before ``simulation.duration``."""
        plate = self.cfg.plate
        if not self.rig.active or plate.stop_displacement is None:
            return False
        return max(self._world_travel_steps()) <= math.ceil(self.cfg.simulation.duration / self.dt - 1e-9)

    def total_steps(self) -> int:
        """Steps of the whole run: ``simulation.duration``, or fewer to ``plate.stop_displacement`` (the
        slowest world's); also what :meth:`stop_fraction` measures the progress against."""
        total = max(1, int(math.ceil(self.cfg.simulation.duration / self.dt - 1e-9)))
        if self._stops_on_travel():
            total = max(1, max(self._world_travel_steps()))
        self._total_steps = total
        return total

    def history_every(self) -> int:
        """Steps between history rows (``simulation.output_interval``, default a hundredth of the duration)."""
        sim = self.cfg.simulation
        if sim.output_interval is not None or self._history_every is None:
            interval = sim.output_interval or sim.duration / 100.0
            self._history_every = max(1, int(round(interval / self.dt)))
        return self._history_every

    def run(self) -> RunResult:
        """Run to ``simulation.duration``; write outputs into ``out_dir`` when given.

        A resumed simulation (:func:`resume_simulation`) appends to
        ``history.csv`` and ``frames.pvd``. ``DIR/checkpoint.npz`` is written every
        ``output.checkpoint_interval`` s of simulated time, at the first history row after every
        ``output.checkpoint_wall_interval`` s of wall-clock time (default 600; 0 or None: off) since the
        last one (or the run's start), and at the end; when :attr:`stop_requested` is set the run stops
        at the end of the current chunk, writes the checkpoint and returns ``interrupted=True``.
        Frames and checkpoints fall on history rows (whole numbers of output intervals), so they
        never change where the contact chunks end (see :mod:`granwarp.checkpoint`).
        """
        cfg, model = self.cfg, self.model
        if model.world_count > 1:
            raise GranwarpError("this simulation holds an ensemble: run it with granwarp.Ensemble (granwarp run does)")
        sim = cfg.simulation
        dt = self.dt
        total = self.total_steps()
        stop_reason = "stop_displacement" if self._stops_on_travel() else "duration"
        plate = cfg.plate
        self._total_steps = total
        if self.resumed and self.stopped:
            peak = float(self.state.plate_peak_force.numpy()[0])
            if peak >= self.model.plate_stop_force:
                raise ConfigError(
                    f"the run stopped when the plate load reached plate.stop_force ({peak:.6g} N); "
                    "pass --set plate.stop_force=... above it to go on"
                )
            self.release_stop()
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
        every = self.history_every()
        frames = cfg.output.frames
        frame_every = steps_on_grid(total / frames, every) if frames else 0
        interval = cfg.output.checkpoint_interval
        checkpoint_every = steps_on_grid(interval / dt, every) if interval else 0
        wall_interval = float(cfg.output.checkpoint_wall_interval or 0.0)
        out = self.out_dir
        recorder = Recorder(self)
        recorder.open()

        def broken():
            return int(model.beam_count - self.state.beam_intact.numpy().sum())

        progress = Progress(model.block_count, self.stop_fraction, quiet=self.quiet)
        if not self.resumed:
            self.pvd = []
            self.frame_index = 0
            recorder.row()
            if frames:
                recorder.frame()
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
                    recorder.row()
                    last = self.stopped or self.step_count == total
                    if frame_every and (self.step_count % frame_every == 0 or last):
                        if not self.pvd or self.pvd[-1][0] != self.time:
                            recorder.frame()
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
            recorder.close()
            progress.close()
        if out is not None:
            save_checkpoint(out / CHECKPOINT_NAME, self)
        if interrupted:
            summary = {"steps": self.step_count, "simulated_time": self.time, "duration": sim.duration,
                       "checkpoint": str(out / CHECKPOINT_NAME) if out is not None else None}
            return RunResult(out, summary, interrupted=True)
        return RunResult(out, recorder.finish(stop_reason))


def resume_simulation(run_dir, overrides=(), quiet=True) -> Simulation:
    """A :class:`Simulation` ready to continue the run in ``run_dir``.

    The config is ``run_dir/config.toml`` with ``overrides`` (``section.key=value``) applied; it must
    match the checkpoint's except for :data:`granwarp.checkpoint.RESUME_FREE_KEYS`. The model is
    rebuilt from it (same seed and mesh, so the same blocks and beams) and the checkpoint is loaded
    into it; ``sim.run()`` then appends to ``history.csv`` and ``frames.pvd``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise GranwarpError(f"--resume: run folder not found: {run_dir}")
    if not (run_dir / "config.toml").is_file():
        raise GranwarpError(f"--resume: {run_dir} is not a granwarp run folder (config.toml not found)")
    path = run_dir / CHECKPOINT_NAME
    data = read_checkpoint(path)
    cfg = load_config(run_dir / "config.toml", overrides)
    check_resume_config(str(data["config"]), cfg, path)
    sim = Simulation(cfg, out_dir=run_dir, quiet=quiet)
    load_checkpoint(path, sim, data)
    sim.resumed = True
    return sim
