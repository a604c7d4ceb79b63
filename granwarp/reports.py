"""Report files of a run: ``fragments.csv``, ``sieve.csv``, ``sieve.png`` and ``load_displacement.png``.

Every file is written atomically (:func:`granwarp.output.atomic_write_bytes`). matplotlib is imported
only by the functions that draw, and draws through its Agg canvas (no global backend switch).
"""

from __future__ import annotations

import io

import numpy as np

from .fragments import Fragments, SieveResult
from .output import atomic_write_bytes


def _csv_text(header, columns, fmts):
    """Rows of ``columns`` (list of (K,) arrays) formatted with ``fmts``, as bytes.

    Formatting text is inherently per row; a ``%`` format over zipped Python lists is
    the fastest pure-Python way (about 3 s for 10^6 fragments).
    """
    row_fmt = ",".join(fmts)
    lists = [np.asarray(c).tolist() for c in columns]
    lines = [",".join(header)]
    lines.extend(row_fmt % row for row in zip(*lists))
    return ("\n".join(lines) + "\n").encode()


FRAGMENT_CSV_COLUMNS = (
    "id", "block_count", "volume", "mass", "centroid_x", "centroid_y", "centroid_z",
    "L", "I", "S", "grain", "grain_count", "layer",
)


def write_fragments_csv(path, fragments: Fragments) -> None:
    """Write ``fragments.csv``: one row per fragment (SI units: m^3, kg, m)."""
    k = fragments.count
    c = np.asarray(fragments.centroid).reshape(-1, 3)
    d = np.asarray(fragments.dimensions).reshape(-1, 3)
    columns = [
        np.arange(k), fragments.block_count, fragments.volume, fragments.mass,
        c[:, 0], c[:, 1], c[:, 2], d[:, 0], d[:, 1], d[:, 2],
        fragments.grain, fragments.grain_count, fragments.layer,
    ]
    fmts = ["%d", "%d"] + ["%.10g"] * 8 + ["%d", "%d", "%d"]
    data = _csv_text(FRAGMENT_CSV_COLUMNS, columns, fmts)
    atomic_write_bytes(path, data)


def write_sieve_csv(path, result: SieveResult) -> None:
    """Write ``sieve.csv``: aperture_mm, percent_passing, percent_passing_layer_0, ...

    Layer columns go bottom layer first; a layer without mass reads ``nan``.
    """
    layers = np.asarray(result.percent_passing_layer).reshape(-1, len(result.aperture_mm))
    header = ["aperture_mm", "percent_passing"] + [f"percent_passing_layer_{i}" for i in range(layers.shape[0])]
    columns = [result.aperture_mm, result.percent_passing] + [layers[i] for i in range(layers.shape[0])]
    data = _csv_text(header, columns, ["%.6g"] + ["%.8g"] * (len(columns) - 1))
    atomic_write_bytes(path, data)


def plot_sieve(path, result: SieveResult) -> None:
    """Plot the cumulative passing curves (``sieve.png``): log aperture axis in mm, one
    curve overall and one per initial layer, as in a laboratory sieve analysis.

    Uses the Agg canvas directly (no global matplotlib backend switch).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.4), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    a = np.asarray(result.aperture_mm)
    ax.plot(a, result.percent_passing, "k-o", lw=2, ms=4, label="all fragments")
    layers = np.asarray(result.percent_passing_layer).reshape(-1, len(a))
    if layers.shape[0] > 1:
        for i in range(layers.shape[0]):
            name = "bottom" if i == 0 else ("top" if i == layers.shape[0] - 1 else "middle")
            ax.plot(a, layers[i], "--s", lw=1.2, ms=3, label=f"layer {i} ({name})")
    ax.set_xscale("log")
    ax.set_xlabel("sieve aperture (mm)")
    ax.set_ylabel("cumulative passing by mass (%)")
    ax.set_ylim(-2, 102)
    if a.size:
        ax.set_xticks(a)
        ax.set_xticklabels([f"{x:g}" for x in a], rotation=90, fontsize=7)
        ax.minorticks_off()
    ax.grid(True, which="major", alpha=0.3)
    title = f"Sieve analysis ({result.fragment_count} fragments, rule: {result.rule})"
    if np.isfinite(result.t10):
        title += f", t10 = {result.t10:.1f}%"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


def _write_png(fig, path, dpi=110) -> None:
    """Lay out ``fig`` and write it to ``path`` as a PNG, atomically."""
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    atomic_write_bytes(path, buf.getvalue())


def plot_load_displacement(history: dict, path, title: str = "") -> None:
    """Write the load-displacement picture: plate force (kN) against plate displacement (mm), and
    the measuring points' forces beside it when there are any."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = [c for c in history if c.startswith("force_")]
    disp = history["plate_displacement"] * 1e3
    fig = Figure(figsize=(11 if names else 6, 4.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2 if names else 1, squeeze=False)
    ax = axes[0, 0]
    ax.plot(disp, history["plate_force"] * 1e-3, color="C0", lw=1.2, label="plate")
    if "base_force" in history:
        ax.plot(disp, history["base_force"] * 1e-3, color="C1", lw=0.8, alpha=0.7, label="base")
    ax.set_xlabel("plate displacement (mm)")
    ax.set_ylabel("force (kN)")
    ax.set_title(title or "load-displacement")
    ax.grid(alpha=0.3)
    ax.legend()
    if names:
        ax2 = axes[0, 1]
        for k, c in enumerate(names):
            ax2.plot(disp, history[c] * 1e-3, lw=1.0, color=f"C{k}", label=c[len("force_"):])
        ax2.set_xlabel("plate displacement (mm)")
        ax2.set_ylabel("force (kN)")
        ax2.set_title("measuring points on the base")
        ax2.grid(alpha=0.3)
        ax2.legend()
    _write_png(fig, path)


def plot_ensemble_load_displacement(histories: list, path, title: str = "") -> None:
    """Write the load-displacement picture of an ensemble: every world's plate force (kN) against its
    plate displacement (mm), and the mean with the band of +- one standard deviation on a common grid."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    travel = [np.asarray(h["plate_displacement"], dtype=np.float64) * 1e3 for h in histories]
    force = [np.asarray(h["plate_force"], dtype=np.float64) * 1e-3 for h in histories]
    for k, (x, y) in enumerate(zip(travel, force)):
        ax.plot(x, y, color="0.6", lw=0.6, label="worlds" if k == 0 else None)
    top = max(float(np.nanmax(x)) for x in travel)
    grid = np.linspace(0.0, top, 400)
    rows = np.array([np.interp(grid, x, y, left=np.nan, right=np.nan) for x, y in zip(travel, force)])
    with np.errstate(invalid="ignore"):
        count = np.isfinite(rows).sum(axis=0)
        mean = np.nanmean(np.where(count > 0, rows, 0.0), axis=0)
        std = np.nanstd(np.where(count > 0, rows, 0.0), axis=0)
    ax.fill_between(grid, mean - std, mean + std, color="C0", alpha=0.25, label="mean +- std")
    ax.plot(grid, mean, color="C0", lw=1.5, label=f"mean of {len(histories)}")
    ax.set_xlabel("plate displacement (mm)")
    ax.set_ylabel("plate force (kN)")
    ax.set_title(title or "load-displacement")
    ax.grid(alpha=0.3)
    ax.legend()
    _write_png(fig, path)
