"""Command line: ``granwarp run CONFIG --out DIR``, ``granwarp run --resume DIR``, ``granwarp sieve DIR``,
``granwarp render DIR``, ``granwarp calibrate CONFIG``, ``granwarp info``.

A user mistake (bad config, unreadable mesh, unstable dt, unknown device, damaged checkpoint) prints
one line ``granwarp: error: ...`` on stderr and exits with code 2, never a traceback. Ctrl-C or
SIGTERM during ``run`` stops at the end of the current chunk of steps, writes ``DIR/checkpoint.npz``,
prints how to resume and exits with code 130.
"""

from __future__ import annotations

import argparse
import sys


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"granwarp: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser():
    p = _Parser(prog="granwarp", description="Flow and fracture of granular materials (bonded tetrahedral blocks on NVIDIA Warp).")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a simulation from a TOML config")
    run.add_argument("config", nargs="?", help="TOML configuration file")
    run.add_argument("--out", help="output folder (created)")
    run.add_argument("--resume", metavar="DIR", help="continue the run in DIR from DIR/checkpoint.npz (config: DIR/config.toml and --set)")
    run.add_argument("--device", help="cpu or cuda:0 (overrides simulation.device)")
    run.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    run.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sub.add_parser("info", help="versions and devices")
    from .postprocess import add_sieve_parser

    add_sieve_parser(sub)
    from .render import add_render_parser

    add_render_parser(sub)
    from .calibrate_cli import add_calibrate_parser

    add_calibrate_parser(sub)
    return p


def _quiet_warp():
    import warp as wp

    wp.config.quiet = True
    if hasattr(wp, "LOG_ERROR"):  # Warp >= 1.19 logs by level
        wp.config.log_level = wp.LOG_ERROR
    return wp


def cmd_info(args):
    wp = _quiet_warp()
    from . import __version__

    wp.init()
    print(f"granwarp {__version__}")
    print(f"warp {wp.config.version}")
    for d in wp.get_devices():
        print(f"device {d.alias}: {d.name}")
    return 0


class _StopOnSignal:
    """SIGINT / SIGTERM handlers for one run: the first signal asks the simulation to stop at the end of
    its current chunk (nothing is raised inside a Warp launch); a second one, or one that comes before
    the simulation exists, interrupts at once (exit 130 without a new checkpoint)."""

    def __init__(self):
        import signal

        self.signal = signal
        self.sim = None
        self.previous = {}

    def __enter__(self):
        for sig in (self.signal.SIGINT, self.signal.SIGTERM):
            try:
                self.previous[sig] = self.signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: no handlers, Ctrl-C acts as usual
                pass
        return self

    def _handle(self, signum, frame):
        if self.sim is None or self.sim.stop_requested:
            raise KeyboardInterrupt
        self.sim.stop_requested = True

    def __exit__(self, *exc):
        for sig, handler in self.previous.items():
            self.signal.signal(sig, handler)
        return False


def cmd_run(args):
    _quiet_warp()
    from .config import load_config
    from .errors import GranwarpError
    from .simulation import Simulation

    overrides = list(args.set)
    if args.device:
        overrides.append(f'simulation.device="{args.device}"')
    if args.resume is None and (args.config is None or args.out is None):
        raise GranwarpError("run needs CONFIG and --out DIR (or --resume DIR to continue a run)")
    if args.resume is not None and args.config is not None:
        raise GranwarpError(f"run --resume takes no CONFIG (it reads {args.resume}/config.toml; change values with --set)")
    with _StopOnSignal() as stop:
        if args.resume is not None:
            from pathlib import Path

            from .checkpoint import resume_simulation

            if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
                raise GranwarpError("run --resume DIR writes into DIR: leave out --out (or give the same folder)")
            sim = resume_simulation(args.resume, overrides, quiet=args.quiet)
        else:
            cfg = load_config(args.config, overrides)
            sim = Simulation(cfg, out_dir=args.out, quiet=args.quiet)
        stop.sim = sim
        return _run(sim, args)


def _run(sim, args):
    if not args.quiet:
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
    print(
        f"granwarp: done: {s['steps']} steps, {s['broken_beams']} of {s['beam_count']} beams broken, "
        f"{s['tet_steps_per_second']:.3g} tet-steps/s; outputs in {result.out_dir}",
        file=sys.stderr,
    )
    return 0


def main(argv=None):
    from .errors import GranwarpError

    args = _parser().parse_args(argv)
    try:
        if args.command == "info":
            return cmd_info(args)
        if args.command == "sieve":
            from .postprocess import cmd_sieve

            return cmd_sieve(args)
        if args.command == "render":
            from .render import cmd_render

            return cmd_render(args)
        if args.command == "calibrate":
            _quiet_warp()
            from .calibrate_cli import cmd_calibrate

            return cmd_calibrate(args)
        return cmd_run(args)
    except GranwarpError as exc:
        print(f"granwarp: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("granwarp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
