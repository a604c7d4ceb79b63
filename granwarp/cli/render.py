"""``granwarp render DIR [--frame N | --all] [--color ...] [--beams] [--view V] [--out PNG_OR_DIR] [--size WxH]``:
PNG pictures of saved frames (:func:`granwarp.render.render_frame`, :func:`granwarp.render.render_run`)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import GranwarpError
from ..render import COLORS, VIEWS, render_frame, render_run


def _parse_size(text):
    """``(width, height)`` in pixels from ``--size`` text ``WIDTHxHEIGHT``."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise GranwarpError(f"--size must be WIDTHxHEIGHT in pixels, e.g. 1200x900 (got {text!r})") from None
    return w, h


def add_render_parser(subparsers):
    """Add the ``render`` subcommand to an argparse ``subparsers`` object; returns its parser."""
    p = subparsers.add_parser(
        "render",
        help="PNG pictures of saved frames",
        description="Draw the blocks of saved frames (frames.pvd) as PNG images: fragment surfaces and crack "
        "faces, coloured by grain, fragment, damage or speed; --all writes a sequence (and an MP4 with ffmpeg).",
    )
    p.add_argument("dir", help="run folder written by 'granwarp run'")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--frame", type=int, default=None, metavar="N", help="frame index in frames.pvd (default: last; -1 = last)")
    which.add_argument("--all", action="store_true", help="every frame, with one camera and colour scale")
    p.add_argument("--color", "--colour", default="grain", choices=COLORS, help="what the colour shows (default grain)")
    p.add_argument("--beams", action="store_true", help="overlay the intact beams")
    p.add_argument("--view", default="iso", choices=tuple(VIEWS), help="camera (default iso)")
    p.add_argument("--out", default=None, metavar="PNG_OR_DIR",
                   help="PNG file or folder (default DIR/render; with --all DIR/render/COLOR)")
    p.add_argument("--size", default="1200x900", metavar="WxH", help="image size in pixels (default 1200x900)")
    p.set_defaults(func=cmd_render)
    return p


def cmd_render(args) -> int:
    """Run ``granwarp render``; user mistakes raise :class:`GranwarpError` (one line)."""
    run_dir = Path(args.dir)
    if not run_dir.is_dir():
        raise GranwarpError(f"DIR: run folder not found: {run_dir}")
    size = _parse_size(args.size)

    def log(text):
        print(text, file=sys.stderr)

    if args.all:
        paths, video = render_run(run_dir, args.color, args.beams, args.view, args.out, size, log=log)
        log(f"granwarp: {len(paths)} images in {paths[0].parent if paths else args.out}" + (f", video {video}" if video else ""))
    else:
        path = render_frame(run_dir, args.frame, args.color, args.beams, args.view, args.out, size)
        log(f"granwarp: wrote {path}")
    return 0
