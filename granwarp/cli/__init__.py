"""Command line: ``granwarp run CONFIG --out DIR``, ``granwarp run --resume DIR``, ``granwarp sieve DIR``,
``granwarp render DIR``, ``granwarp calibrate CONFIG``, ``granwarp info``.

One module per command (:mod:`.run`, :mod:`.info`, :mod:`.sieve`, :mod:`.render`, :mod:`.calibrate`),
each with its ``add_*_parser`` and ``cmd_*``; this one holds the parser and :func:`main`. The library
never imports this package.

A user mistake (bad config, unreadable mesh, unstable dt, unknown device, damaged checkpoint, an
``--out`` folder that cannot be written or already holds a run) and a failed write (a full disk)
print one line ``granwarp: error: ...`` on stderr and exit with code 2, never a traceback. Ctrl-C or
SIGTERM during ``run`` stops at the end of the current chunk of steps, writes ``DIR/checkpoint.npz``,
prints how to resume and exits with code 130. ``--quiet`` prints errors only.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version

from ..errors import GranwarpError
from ..output import describe_os_error
from ..version import __version__
from .calibrate import add_calibrate_parser
from .info import add_info_parser
from .render import add_render_parser
from .run import add_run_parser
from .sieve import add_sieve_parser

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"granwarp: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser():
    p = _Parser(prog="granwarp", description="Flow and fracture of granular materials (bonded tetrahedral blocks on NVIDIA Warp).")
    p.add_argument("--version", action="version", version=_version_text(), help="print the granwarp and Warp versions")
    sub = p.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_info_parser(sub)
    add_sieve_parser(sub)
    add_render_parser(sub)
    add_calibrate_parser(sub)
    return p


def _version_text() -> str:
    """``granwarp X.Y.Z (warp A.B.C)``, without initializing Warp."""
    try:
        warp = version("warp-lang")
    except PackageNotFoundError:
        return f"granwarp {__version__}"
    return f"granwarp {__version__} (warp {warp})"


def main(argv=None):
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return the exit code (0, 2 on a user
    mistake or a failed write, 130 when interrupted; ``--help`` and ``--version`` return 0)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) and usage mistakes (2): a code, not an exception
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args)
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
