"""Command line: ``granwarp run CONFIG --out DIR``, ``granwarp run --resume DIR``, ``granwarp sieve DIR``,
``granwarp render DIR``, ``granwarp calibrate CONFIG``, ``granwarp info``.

A user mistake (bad config, unreadable mesh, unstable dt, unknown device, damaged checkpoint, an
``--out`` folder that cannot be written or already holds a run) and a failed write (a full disk)
print one line ``granwarp: error: ...`` on stderr and exit with code 2, never a traceback. Ctrl-C or
SIGTERM during ``run`` stops at the end of the current chunk of steps, writes ``DIR/checkpoint.npz``,
prints how to resume and exits with code 130. ``--quiet`` prints errors only.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

from . import __version__

#: what Warp's native library prints on stderr when a machine has no CUDA driver (every command would
#: show it; the device list of ``granwarp info`` says the same)
_NO_CUDA_DRIVER = "Could not find or load the NVIDIA CUDA driver"


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"granwarp: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser():
    p = _Parser(prog="granwarp", description="Flow and fracture of granular materials (bonded tetrahedral blocks on NVIDIA Warp).")
    p.add_argument("--version", action="version", version=_version_text(), help="print the granwarp and Warp versions")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a simulation from a TOML config")
    run.add_argument("config", nargs="?", help="TOML configuration file")
    run.add_argument("--out", help="output folder (created; refused when it already holds a run)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace the run already in --out (its outputs are removed once the new model is built)")
    run.add_argument("--resume", metavar="DIR", help="continue the run in DIR from DIR/checkpoint.npz (config: DIR/config.toml and --set)")
    run.add_argument("--device", help="cpu or cuda:0 (overrides simulation.device)")
    run.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    run.add_argument("--quiet", action="store_true", help="print errors only (no progress, no summary line)")
    sub.add_parser("info", help="versions and devices")
    from .postprocess import add_sieve_parser

    add_sieve_parser(sub)
    from .render import add_render_parser

    add_render_parser(sub)
    from .calibrate_cli import add_calibrate_parser

    add_calibrate_parser(sub)
    return p


def _version_text() -> str:
    """``granwarp X.Y.Z (warp A.B.C)``, without importing or initializing Warp."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        warp = version("warp-lang")
    except PackageNotFoundError:
        return f"granwarp {__version__}"
    return f"granwarp {__version__} (warp {warp})"


def _quiet_warp(quiet=True):
    """Initialize Warp without its banner, module-load lines or the native library's warning about a
    missing CUDA driver; return the ``warp`` module.

    Warp's Python messages go through its logger (errors only from here on); the CUDA driver probe
    prints from C straight onto file descriptor 2, so it runs with that descriptor sent to a temporary
    file, whose lines are passed on afterwards: all but the no-driver warning, or with ``quiet`` only
    those that report an error.
    """
    import warp as wp

    wp.config.quiet = True  # Warp < 1.19
    if hasattr(wp, "LOG_ERROR"):  # Warp >= 1.19 logs by level
        wp.config.log_level = wp.LOG_ERROR
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable descriptor 2: nothing to keep clean
        wp.init()
        return wp
    with tempfile.TemporaryFile() as sink:
        try:
            os.dup2(sink.fileno(), 2)
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        lines = sink.read().decode(errors="replace").splitlines()
    for line in lines:
        if line.strip() and _NO_CUDA_DRIVER not in line and (not quiet or "error" in line.lower()):
            print(line, file=sys.stderr)
    return wp


def cmd_info(args):
    wp = _quiet_warp(quiet=False)

    print(f"granwarp {__version__}")
    print(f"warp {wp.config.version}")
    for d in wp.get_devices():
        print(f"device {d.alias}: {d.name}")
    if not wp.get_cuda_device_count():
        print("cuda: not available (no NVIDIA CUDA driver or GPU found): CPU only")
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
    from .errors import GranwarpError

    overrides = list(args.set)
    if args.device:
        overrides.append(f'simulation.device="{args.device}"')
    if args.resume is None and (args.config is None or args.out is None):
        raise GranwarpError("run needs CONFIG and --out DIR (or --resume DIR to continue a run)")
    if args.resume is not None and args.config is not None:
        raise GranwarpError(f"run --resume takes no CONFIG (it reads {args.resume}/config.toml; change values with --set)")
    if args.resume is not None and args.overwrite:
        raise GranwarpError("run --resume continues the run in DIR; --overwrite starts a new one: pass one of them")
    if args.quiet:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # --quiet: errors only (mesh and calibration cache notices)
            return _start(args, overrides)
    return _start(args, overrides)


def _start(args, overrides):
    """``cmd_run`` once the arguments are checked: the --out folder, the model, the run."""
    from .config import load_config
    from .errors import GranwarpError
    from .output import check_run_folder, clear_run_outputs

    if args.resume is None:
        cfg = load_config(args.config, overrides)
        keep = [args.config] + ([cfg.grains.mesh_file] if cfg.grains.mesh_file else [])
        check_run_folder(args.out, overwrite=args.overwrite, keep=keep)  # before any meshing
    _quiet_warp(args.quiet)
    from .simulation import Simulation

    with _StopOnSignal() as stop:
        if args.resume is not None:
            from pathlib import Path

            from .checkpoint import resume_simulation

            if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
                raise GranwarpError("run --resume DIR writes into DIR: leave out --out (or give the same folder)")
            sim = resume_simulation(args.resume, overrides, quiet=args.quiet)
        else:
            sim = Simulation(cfg, out_dir=args.out, quiet=args.quiet)
            if args.overwrite:
                clear_run_outputs(args.out)
        stop.sim = sim
        return _run(sim, args)


def _mute(sim):
    """``--quiet``: spend the run's once-only warnings (the plate rig's inertial-number warning, the
    missing-matplotlib notice) before they are given."""
    from . import output

    output._MPL_WARNED = True
    sim.rig.warned = True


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


def main(argv=None):
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return the exit code (0, 2 on a user
    mistake or a failed write, 130 when interrupted; ``--help`` and ``--version`` return 0)."""
    from .errors import GranwarpError
    from .output import describe_os_error

    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) and usage mistakes (2): a code, not an exception
        return exc.code if isinstance(exc.code, int) else 2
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
            _quiet_warp(args.quiet)
            from .calibrate_cli import cmd_calibrate

            return cmd_calibrate(args)
        return cmd_run(args)
    except GranwarpError as exc:
        print(f"granwarp: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        line = describe_os_error(exc)
        if line is None:  # not about a file: a bug, with its traceback
            raise
        print(f"granwarp: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("granwarp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
