"""Command line: ``granwarp run CONFIG --out DIR``, ``granwarp sieve DIR``, ``granwarp calibrate CONFIG``, ``granwarp info``.

A user mistake (bad config, unreadable mesh, unstable dt, unknown device) prints one line
``granwarp: error: ...`` on stderr and exits with code 2, never a traceback.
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
    run.add_argument("config", help="TOML configuration file")
    run.add_argument("--out", required=True, help="output folder (created)")
    run.add_argument("--device", help="cpu or cuda:0 (overrides simulation.device)")
    run.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    run.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sub.add_parser("info", help="versions and devices")
    from .postprocess import add_sieve_parser

    add_sieve_parser(sub)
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


def cmd_run(args):
    _quiet_warp()
    from .config import load_config
    from .simulation import Simulation

    overrides = list(args.set)
    if args.device:
        overrides.append(f'simulation.device="{args.device}"')
    cfg = load_config(args.config, overrides)
    sim = Simulation(cfg, out_dir=args.out, quiet=args.quiet)
    if not args.quiet:
        m = sim.model
        print(
            f"granwarp: {m.block_count} blocks, {m.beam_count} beams, {m.grain_count} grains on {m.device}; "
            f"dt {sim.dt:.3g} s (critical {m.dt_critical:.3g} s)",
            file=sys.stderr,
        )
    result = sim.run()
    s = result.summary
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
