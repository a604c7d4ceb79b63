"""``granwarp run CONFIG --out DIR`` and ``granwarp run --resume DIR``: build the model, run it, write the
outputs.

Ctrl-C or SIGTERM stops at the end of the current chunk of steps, writes ``DIR/checkpoint.npz``,
prints how to resume and returns 130 (:class:`_StopOnSignal`). ``--quiet`` prints errors only.
"""

from __future__ import annotations

import signal
import sys
import warnings
from pathlib import Path

from .. import output
from ..cluster import run_cluster
from ..config import load_config
from ..ensemble import Ensemble, is_ensemble_folder, resume_ensemble
from ..errors import GranwarpError
from ..output import check_run_folder, clear_run_outputs
from ..simulation import Simulation, resume_simulation
from ..warp_config import quiet_warp


def add_run_parser(subparsers):
    """Add the ``run`` subcommand to an argparse ``subparsers`` object; returns its parser."""
    run = subparsers.add_parser("run", help="run a simulation from a TOML config")
    run.add_argument("config", nargs="?", help="TOML configuration file")
    run.add_argument("--out", help="output folder (created; refused when it already holds a run)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace the run already in --out (its outputs are removed once the new model is built)")
    run.add_argument("--resume", metavar="DIR", help="continue the run in DIR from DIR/checkpoint.npz (config: DIR/config.toml and --set)")
    run.add_argument("--device", help="cpu or cuda:0 (overrides simulation.device)")
    run.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    run.add_argument("--quiet", action="store_true", help="print errors only (no progress, no summary line)")
    run.add_argument("--cluster", nargs="?", const="local", metavar="ADDRESS",
                     help="run the [ensemble] over the Dask scheduler at ADDRESS, or alone: over a local cluster (one worker per GPU or CPU core)")
    run.add_argument("--workers", type=int, metavar="N", help="workers of the local --cluster")
    run.set_defaults(func=cmd_run)
    return run


class _StopOnSignal:
    """SIGINT / SIGTERM handlers for one run: the first signal asks the simulation to stop at the end of
    its current chunk (nothing is raised inside a Warp launch); a second one, or one that comes before
    the simulation exists, interrupts at once (exit 130 without a new checkpoint)."""

    def __init__(self):
        self.sim = None
        self.previous = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: no handlers, Ctrl-C acts as usual
                pass
        return self

    def _handle(self, signum, frame):
        if self.sim is None or self.sim.stop_requested:
            raise KeyboardInterrupt
        self.sim.stop_requested = True

    def __exit__(self, *exc):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        return False


def cmd_run(args) -> int:
    """Run ``granwarp run``: 0 when done, 130 when interrupted; user mistakes raise :class:`GranwarpError`."""
    overrides = list(args.set)
    if args.device:
        overrides.append(f'simulation.device="{args.device}"')
    if args.resume is None and (args.config is None or args.out is None):
        raise GranwarpError("run needs CONFIG and --out DIR (or --resume DIR to continue a run)")
    if args.resume is not None and args.config is not None:
        raise GranwarpError(f"run --resume takes no CONFIG (it reads {args.resume}/config.toml; change values with --set)")
    if args.resume is not None and args.overwrite:
        raise GranwarpError("run --resume continues the run in DIR; --overwrite starts a new one: pass one of them")
    if args.cluster is not None and args.resume is not None:
        raise GranwarpError("run --cluster starts a new ensemble; resume each part with run --resume DIR/parts/part_PP")
    if args.workers is not None and args.cluster != "local":
        raise GranwarpError("--workers sets the size of a local cluster: pass it with --cluster and no address")
    if args.quiet:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # --quiet: errors only (mesh and calibration cache notices)
            return _start(args, overrides)
    return _start(args, overrides)


def _start(args, overrides):
    """``cmd_run`` once the arguments are checked: the --out folder, the model, the run."""
    if args.resume is None:
        cfg = load_config(args.config, overrides)
        keep = [args.config] + ([cfg.grains.mesh_file] if cfg.grains.mesh_file else [])
        check_run_folder(args.out, overwrite=args.overwrite, keep=keep)  # before any meshing
    quiet_warp(args.quiet)
    if args.cluster is not None:
        return _run_cluster(cfg, args)
    with _StopOnSignal() as stop:
        if args.resume is not None:
            if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
                raise GranwarpError("run --resume DIR writes into DIR: leave out --out (or give the same folder)")
            if is_ensemble_folder(args.resume):
                ensemble = resume_ensemble(args.resume, overrides, quiet=args.quiet)
                stop.sim = ensemble.sim
                return _run_ensemble(ensemble, args)
            sim = resume_simulation(args.resume, overrides, quiet=args.quiet)
        elif cfg.ensemble is not None:
            ensemble = Ensemble(cfg, out_dir=args.out, quiet=args.quiet)
            if args.overwrite:
                clear_run_outputs(args.out)
            stop.sim = ensemble.sim
            return _run_ensemble(ensemble, args)
        else:
            sim = Simulation(cfg, out_dir=args.out, quiet=args.quiet)
            if args.overwrite:
                clear_run_outputs(args.out)
        stop.sim = sim
        return _run(sim, args)


def _run_cluster(cfg, args):
    """``run --cluster``: the ensemble over Dask workers, gathered into ``--out``."""
    if args.overwrite:
        clear_run_outputs(args.out)
    address = None if args.cluster == "local" else args.cluster
    result = run_cluster(cfg, args.out, address=address, workers=args.workers)
    if not args.quiet:
        s = result.summary
        print(f"granwarp: done: {s['world_count']} worlds in {s['parts']} parts, {s['steps']} steps, "
              f"{s['tet_steps_per_second']:.3g} tet-steps/s; outputs in {result.out_dir}", file=sys.stderr)
    return 0


def _mute(sim):
    """``--quiet``: spend the run's once-only warnings (the plate rig's inertial-number warning, the
    missing-matplotlib notice) before they are given."""
    output._MPL_WARNED = True
    sim.rig.warned = True


def _run_ensemble(ensemble, args):
    sim = ensemble.sim
    if args.quiet:
        _mute(sim)
        for world in ensemble.worlds:
            world.rig.warned = True
    else:
        m = sim.model
        if ensemble.resumed:
            print(f"granwarp: resuming the ensemble at t = {sim.time:.6g} s (step {sim.step_count})", file=sys.stderr)
        print(
            f"granwarp: ensemble of {m.world_count} worlds: {m.block_count} blocks, {m.beam_count} beams, "
            f"{m.grain_count} grains on {m.device}; dt {sim.dt:.3g} s (critical {m.dt_critical:.3g} s)",
            file=sys.stderr,
        )
    result = ensemble.run()
    if result.interrupted:
        print(f"granwarp: interrupted at t = {sim.time:.6g} s (step {sim.step_count}); checkpoint written; "
              f"resume with: granwarp run --resume {result.out_dir} --set simulation.duration={sim.cfg.simulation.duration!r}",
              file=sys.stderr)
        return 130
    if not args.quiet:
        s = result.summary
        print(f"granwarp: done: {s['world_count']} worlds, {s['steps']} steps, {s['tet_steps_per_second']:.3g} tet-steps/s; "
              f"outputs in {result.out_dir}", file=sys.stderr)
    return 0


def _run(sim, args):
    if args.quiet:
        _mute(sim)
    else:
        m = sim.model
        print(
            f"granwarp: {m.block_count} blocks, {m.beam_count} beams, {m.grain_count} grains on {m.device}; "
            f"dt {sim.dt:.3g} s (critical {m.dt_critical:.3g} s)",
            file=sys.stderr,
        )
        if sim.resumed:
            print(f"granwarp: resuming at t = {sim.time:.6g} s (step {sim.step_count})", file=sys.stderr)
    result = sim.run()
    s = result.summary
    if result.interrupted:
        print(
            f"granwarp: interrupted at t = {s['simulated_time']:.6g} s (step {s['steps']}); checkpoint written; "
            f"resume with: granwarp run --resume {result.out_dir} --set simulation.duration={s['duration']!r}",
            file=sys.stderr,
        )
        return 130
    if not args.quiet:
        print(
            f"granwarp: done: {s['steps']} steps, {s['broken_beams']} of {s['beam_count']} beams broken, "
            f"{s['tet_steps_per_second']:.3g} tet-steps/s; outputs in {result.out_dir}",
            file=sys.stderr,
        )
    return 0
