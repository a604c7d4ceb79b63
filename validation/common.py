"""Shared helpers of the validation scripts: where results go, quiet Warp, JSON output."""

import sys
from pathlib import Path

from granwarp.output import strict_json

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "validation" / "results"
IMAGES = ROOT / "docs" / "images"


def setup():
    """Quiet Warp, the Agg backend where matplotlib is installed (the scripts that plot need it; the
    others also run where it is not, e.g. a GPU machine), and the output folders."""
    try:
        import matplotlib
    except ImportError:
        pass
    else:
        matplotlib.use("Agg")
    import warp as wp

    wp.config.quiet = True
    if hasattr(wp, "LOG_ERROR"):
        wp.config.log_level = wp.LOG_ERROR
    RESULTS.mkdir(parents=True, exist_ok=True)
    IMAGES.mkdir(parents=True, exist_ok=True)


def save(name, data):
    path = RESULTS / f"{name}.json"
    path.write_text(strict_json(data, indent=1, default=float))  # NaN / inf as null
    print(f"wrote {path}", file=sys.stderr)


def log(msg):
    print(msg, file=sys.stderr, flush=True)
