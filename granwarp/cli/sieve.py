"""``granwarp sieve DIR [--frame N] [--layers K] [--apertures 1,1.7,...] [--rule R] [--out DIR]``: the
fragments and sieve analysis of a saved frame (:func:`granwarp.postprocess.sieve_frame`)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from ..errors import GranwarpError
from ..fragments import DEFAULT_APERTURES_MM, SIEVE_RULES
from ..postprocess import OUTPUT_FILES, sieve_frame, sieve_out_dir


def _parse_apertures(text):
    """Sizes in mm from ``--apertures`` text ``A1,A2,...`` (None: the default series)."""
    if text is None:
        return None
    try:
        values = [float(s) for s in text.replace(" ", "").split(",") if s != ""]
    except ValueError:
        values = None
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise GranwarpError(
            f"--apertures must be a comma-separated list of positive sizes in mm (e.g. 1,1.7,2.5), got {text!r}"
        )
    return values


def add_sieve_parser(subparsers):
    """Add the ``sieve`` subcommand to an argparse ``subparsers`` object; returns its parser.

    ``granwarp sieve DIR [--frame N] [--layers K] [--apertures 1,1.7,...] [--rule R] [--out DIR]``.
    The parser's defaults carry ``func=cmd_sieve``.
    """
    p = subparsers.add_parser(
        "sieve",
        help="fragments and sieve analysis of a saved run frame",
        description=(
            "Find the fragments of a saved frame (blocks joined by intact beams), sieve them with "
            "square apertures and write fragments.csv, sieve.csv and sieve.png."
        ),
    )
    p.add_argument("dir", help="run folder written by 'granwarp run' (config.toml, frames.pvd)")
    p.add_argument("--frame", type=int, default=None, metavar="N",
                   help="index of the frame in frames.pvd (0 = first, -1 = last; default: last)")
    p.add_argument("--layers", type=int, default=3, metavar="K", help="initial layers, bottom to top (default 3)")
    p.add_argument("--apertures", default=None, metavar="A1,A2,...",
                   help="square apertures in mm (default: " + ",".join(f"{a:g}" for a in DEFAULT_APERTURES_MM) + ")")
    p.add_argument("--rule", default="intermediate", metavar="RULE",
                   help="sieve rule: " + ", ".join(sorted(SIEVE_RULES)) + " (default intermediate: passes when I <= a)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder for the outputs (default: DIR/sieve_frame_N; never the run folder itself)")
    p.set_defaults(func=cmd_sieve)
    return p


def cmd_sieve(args) -> int:
    """Run ``granwarp sieve``; user mistakes raise :class:`GranwarpError` (one line)."""
    apertures = _parse_apertures(args.apertures)
    if args.rule not in SIEVE_RULES:
        raise GranwarpError(f"--rule must be one of {', '.join(sorted(SIEVE_RULES))}, got {args.rule!r}")
    if args.layers is None or args.layers < 1:
        raise GranwarpError(f"--layers must be a positive integer, got {args.layers!r}")
    run_dir = Path(args.dir)
    if not run_dir.is_dir():
        raise GranwarpError(f"DIR: run folder not found: {run_dir}")
    s = sieve_frame(run_dir, frame=args.frame, layers=args.layers, apertures_mm=apertures, rule=args.rule,
                    out_dir=args.out)
    out = Path(args.out) if args.out else sieve_out_dir(run_dir, s["frame"])
    t10 = s.get("t10")
    t10_text = f"t10 = {t10:.1f}%" if t10 is not None else "t10 = n/a"
    t = s["frame_time"]
    t_text = f"t = {t:.4g} s" if t is not None else "t unknown"
    print(
        f"granwarp: frame {s['frame']} ({s['frame_file']}, {t_text}): "
        f"{s['fragment_count']} fragments, {s['broken_grains']} broken grains, {t10_text}; "
        f"wrote {', '.join(os.path.join(str(out), f) for f in OUTPUT_FILES)}",
        file=sys.stderr,
    )
    return 0
