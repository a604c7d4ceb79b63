"""Post-processing of a run: who broke into what, and the size distribution by layer.

Three entry points glue :mod:`granwarp.fragments` (connected components over intact
beams, fragment measures, sieving, writers) to the rest of granwarp:

* :func:`analyze_fragments` works on plain arrays (block vertices, grains, beams) and
  writes ``fragments.csv``, ``sieve.csv``, ``sieve_by_height.csv`` and ``sieve.png``;
* :func:`postprocess_run` does the same for a finished
  :class:`granwarp.simulation.Simulation` and also returns the per-block fragment
  labels (for a ``fragment`` cell field in the frames, see :func:`granwarp.fragments.fragment_labels`);
* :func:`sieve_frame` rebuilds everything from a saved run folder (``config.toml``,
  ``frames.pvd`` and the VTU frames, read by :mod:`granwarp.output`), which is what
  ``granwarp sieve DIR`` runs (:mod:`granwarp.cli.sieve`).

The initial layer of a grain (bottom, middle, top band of the initial grain centers)
and the initial grain size d0 used for t10 always come from the *initial*
configuration: the model's rest state for a simulation, frame 0 for a saved run.
``sieve_by_height.csv`` (and the summary's ``*_height_layer*`` keys) sieve the same fragments in
equal bands of the bed's height as it lies after loading, the layers a laboratory takes apart
(:func:`granwarp.fragments.bed_layers`): there the fines that sifted down count where they lie.

See ``docs/fragments.md`` for the sieve rule and the columns of the outputs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .errors import ConfigError, GranwarpError
from .fragments import (
    DEFAULT_APERTURES_MM,
    SIEVE_RULES,
    bed_layers,
    find_fragments,
    fragment_labels,
    grain_layers,
    sieve,
    sieve_summary,
)
from .geometry import block_world_vertices, tet_volume
from .output import (
    have_matplotlib,
    pvd_entries,
    read_frame,
    read_run_config,
    refuse_run_file,
)
from .reports import plot_sieve, write_fragments_csv, write_sieve_csv

__all__ = [
    "analyze_fragments",
    "fragment_labels",
    "grain_size",
    "postprocess_run",
    "sieve_frame",
    "sieve_out_dir",
]

#: Files written by :func:`analyze_fragments` (and so by the other entry points).
OUTPUT_FILES = ("fragments.csv", "sieve.csv", "sieve_by_height.csv", "sieve.png")


# ----------------------------------------------------------------------------------
# Geometry helpers
# ----------------------------------------------------------------------------------


def _tet_volumes(verts: np.ndarray) -> np.ndarray:
    """(N,) unsigned volumes of (N, 4, 3) tets."""
    return np.abs(tet_volume(verts))


def _grain_centers(verts: np.ndarray, grain: np.ndarray, grain_count: int) -> np.ndarray:
    """(G, 3) volume-weighted centroids of each grain's tets (plain mean for a zero-volume grain)."""
    vol = _tet_volumes(verts)
    cen = verts.mean(axis=1)
    w = np.bincount(grain, weights=vol, minlength=grain_count)
    n = np.bincount(grain, minlength=grain_count).astype(np.float64)
    out = np.zeros((grain_count, 3))
    for k in range(3):
        weighted = np.bincount(grain, weights=vol * cen[:, k], minlength=grain_count)
        plain = np.bincount(grain, weights=cen[:, k], minlength=grain_count)
        out[:, k] = np.where(w > 0, weighted / np.where(w > 0, w, 1.0), plain / np.maximum(n, 1.0))
    return out


def grain_size(block_vertices, block_grain) -> np.ndarray:
    """(G,) size of every grain: its largest principal dimension L, m.

    L is measured exactly as a fragment's (extent of the grain's block vertices along
    the principal axes of its solid volume, see :func:`granwarp.fragments.find_fragments`),
    treating all blocks of a grain as one piece whatever the beams. It is only the
    grain's size while the grain is whole, so pass the *initial* vertices. A grain
    index without blocks reads 0.
    """
    verts = np.asarray(block_vertices, dtype=np.float64)
    grain = np.asarray(block_grain).astype(np.int64, copy=False).reshape(-1)
    n = verts.shape[0]
    if n == 0:
        return np.zeros(0)
    g = int(grain.max()) + 1
    order = np.argsort(grain, kind="stable")
    same = grain[order][1:] == grain[order][:-1]
    chain = np.stack([order[:-1], order[1:]], axis=1)[same]  # links the blocks of each grain
    vol = _tet_volumes(verts)
    frags = find_fragments(verts, vol, vol, grain, np.zeros(g, dtype=np.int64), chain, np.ones(len(chain), bool))
    size = np.zeros(g)
    size[frags.grain] = frags.dimensions[:, 0]
    return size


def _apertures_m(apertures_mm, name="apertures_mm") -> np.ndarray:
    """Validated apertures in m (sorted) from sizes in mm (None: the default series)."""
    if apertures_mm is None:
        return DEFAULT_APERTURES_MM / 1000.0
    try:
        a = np.asarray(apertures_mm, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"sieve {name} must be positive sizes in mm, got {apertures_mm!r}") from None
    if a.size == 0 or not (np.all(np.isfinite(a)) and np.all(a > 0)):
        raise ConfigError(f"sieve {name} must be one or more positive finite sizes in mm, got {a.tolist()}")
    return np.sort(a) / 1000.0


def _check_layers(layers, name="layers") -> int:
    if isinstance(layers, bool) or not isinstance(layers, (int, np.integer)) or int(layers) < 1:
        raise ConfigError(f"sieve {name} must be a positive integer, got {layers!r}")
    return int(layers)


def _check_rule(rule, name="rule"):
    if isinstance(rule, str) and rule not in SIEVE_RULES:
        raise ConfigError(f"sieve {name} must be one of {sorted(SIEVE_RULES)}, got {rule!r}")
    return rule


# ----------------------------------------------------------------------------------
# Arrays -> fragments, sieve, files
# ----------------------------------------------------------------------------------


def _analyze(
    block_vertices,
    block_grain,
    grain_centers,
    density,
    beam_blocks,
    beam_intact,
    out_dir,
    layers=3,
    apertures_mm=None,
    rule="intermediate",
    d0=None,
):
    """:func:`analyze_fragments`, returning ``(summary, fragments)``."""
    verts = np.asarray(block_vertices, dtype=np.float64)
    if verts.ndim != 3 or verts.shape[1:] != (4, 3):
        raise ValueError(f"analyze_fragments: block_vertices must be (N, 4, 3), got {verts.shape}")
    grain = np.asarray(block_grain).astype(np.int64, copy=False).reshape(-1)
    centers = np.asarray(grain_centers, dtype=np.float64).reshape(-1, 3)
    nlayers = _check_layers(layers)
    _check_rule(rule)
    apertures = _apertures_m(apertures_mm)
    density = float(density)
    if not (np.isfinite(density) and density > 0):
        raise ConfigError(f"material.density must be a positive number, got {density!r}")
    if d0 is None:
        d0 = float(grain_size(verts, grain).max()) if len(verts) else float("nan")
    else:
        d0 = float(d0)
        if not (np.isfinite(d0) and d0 > 0):
            raise ConfigError(f"sieve d0 must be a positive length in m, got {d0!r}")

    volume = _tet_volumes(verts)
    mass = density * volume
    layer = grain_layers(centers, nlayers)
    beam_blocks = np.asarray(beam_blocks).reshape(-1, 2)
    frags = find_fragments(verts, volume, mass, grain, layer, beam_blocks, beam_intact)
    d0_arg = d0 if np.isfinite(d0) else None
    result = sieve(frags, apertures, layers=nlayers, rule=rule, d0=d0_arg)

    # the same fragments in bands of the bed's height as it lies (the laboratory's layers)
    z = verts[..., 2]
    in_bed = bed_layers(frags.centroid[:, 2], z.min(), z.max(), nlayers) if len(verts) else np.zeros(0, np.int64)
    by_height = dataclasses.replace(frags, layer=in_bed)
    result_height = sieve(by_height, apertures, layers=nlayers, rule=rule, d0=d0_arg)

    summary = sieve_summary(result, frags, d0_arg)

    def t10_per_layer(fragments):
        """Percent of each layer's mass passing d0/10 (None where unknown)."""
        if d0_arg is None:
            return [None] * nlayers
        per_layer = sieve(fragments, [d0 / 10.0], layers=nlayers, rule=rule).percent_passing_layer[:, 0]
        return [float(x) if np.isfinite(x) else None for x in per_layer]

    t10_layer = t10_per_layer(frags)
    pieces = np.zeros(0, dtype=np.int64)
    if len(grain):
        pairs = np.unique(grain * max(frags.count, 1) + frags.fragment_block)
        pieces = np.bincount(pairs // max(frags.count, 1), minlength=int(grain.max()) + 1)
    summary.update(
        {
            "fragment_count": frags.count,
            "fragment_mass": float(result.total_mass),
            "largest_fragment_mass": float(frags.mass.max()) if frags.count else 0.0,
            "single_block_fragments": int(np.sum(frags.block_count == 1)),
            "broken_grains": int(np.sum(pieces > 1)),
            "sieve_layers": nlayers,
            "sieve_layer_mass": [float(x) for x in result.layer_mass],
            "t10_d0": d0_arg,
            "t10_by_layer": t10_layer,
            "sieve_height_layer_mass": [float(x) for x in result_height.layer_mass],
            "t10_by_height_layer": t10_per_layer(by_height),
        }
    )
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_fragments_csv(out / "fragments.csv", frags)
        write_sieve_csv(out / "sieve.csv", result)
        write_sieve_csv(out / "sieve_by_height.csv", result_height)
        if have_matplotlib():
            plot_sieve(out / "sieve.png", result)
    return summary, frags


def analyze_fragments(
    block_vertices,
    block_grain,
    grain_centers,
    density,
    beam_blocks,
    beam_intact,
    out_dir,
    layers=3,
    apertures_mm=None,
    rule="intermediate",
    d0=None,
) -> dict:
    """Find the fragments, sieve them, write ``fragments.csv``, ``sieve.csv``, ``sieve.png``.

    Parameters
    ----------
    block_vertices: (N, 4, 3) world vertices of the blocks (tets), m.
    block_grain: (N,) parent grain of every block, 0..G-1.
    grain_centers: (G, 3) *initial* grain centers, m: they set each grain's initial
        layer (:func:`granwarp.fragments.grain_layers`, equal bands in z, 0 = bottom).
    density: kg/m^3; a block's mass is density times its volume (from its vertices).
    beam_blocks: (B, 2) blocks glued by each beam; beam_intact: (B,) bool or 0/1.
    out_dir: folder for the three files (created); ``None`` writes nothing.
    layers: number of initial layers.
    apertures_mm: square sieve apertures in mm (default
        :data:`granwarp.fragments.DEFAULT_APERTURES_MM`).
    rule: sieve rule name (``"intermediate"``: passes when I <= a; ``"smallest"``,
        ``"largest"``).
    d0: initial grain size for t10, m. Default: the largest grain's size
        (:func:`grain_size` of the vertices given, which is only right while the
        grains are whole, so pass d0 measured on the initial configuration after
        breakage; :func:`postprocess_run` and :func:`sieve_frame` do).

    Returns
    -------
    The :func:`granwarp.fragments.sieve_summary` dict (``fragment_count``,
    ``largest_fragment_fraction``, ``t10``, ``sieve_rule``, ``percent_passing_<a>mm``)
    plus ``fragment_mass`` (kg), ``largest_fragment_mass`` (kg),
    ``single_block_fragments``, ``broken_grains`` (grains in more than one fragment),
    ``sieve_layers``, ``sieve_layer_mass`` (kg per layer, bottom first), ``t10_d0`` (m)
    and ``t10_by_layer`` (percent of each layer's mass passing d0/10). JSON-ready
    (NaN is ``None``).
    """
    summary, _ = _analyze(
        block_vertices, block_grain, grain_centers, density, beam_blocks, beam_intact,
        out_dir, layers, apertures_mm, rule, d0,
    )
    return summary


# ----------------------------------------------------------------------------------
# A finished simulation
# ----------------------------------------------------------------------------------


def postprocess_run(sim, layers=3, apertures_mm=None, rule="intermediate"):
    """Fragments and sieve analysis of a finished :class:`granwarp.simulation.Simulation`.

    Uses the current state (displacements, orientations, intact beams); the initial
    layers come from the model's rest grain centers and d0 from the rest vertices.
    Writes ``fragments.csv``, ``sieve.csv``, ``sieve.png`` into ``sim.out_dir`` (nothing
    when it is ``None``).

    Returns ``(summary, labels)``: the :func:`analyze_fragments` dict (to merge into
    ``summary.json``) and the (N,) int64 fragment label of every block (the ``id`` column
    of ``fragments.csv``).
    """
    model, state = sim.model, sim.state
    h = model.host
    u = state.block_displacement.numpy()
    q = state.block_orientation.numpy()
    verts = block_world_vertices(h["block_rest_position"], h["block_rest_vertices"], u, q)
    rest = h["block_rest_position"][:, None, :] + h["block_rest_vertices"]
    grain = h["block_grain"]
    d0 = float(grain_size(rest, grain).max()) if len(grain) else None
    summary, frags = _analyze(
        verts,
        grain,
        h["grain_center"],
        sim.cfg.material.density,
        h["beam_blocks"],
        state.beam_intact.numpy(),
        sim.out_dir,
        layers=layers,
        apertures_mm=apertures_mm,
        rule=rule,
        d0=d0,
    )
    return summary, frags.fragment_block


# ----------------------------------------------------------------------------------
# A saved run folder
# ----------------------------------------------------------------------------------


def _frame_blocks(path):
    """``(block_vertices (N,4,3), block_grain (N,) int64, beam_blocks (M,2))`` of a saved frame
    (:func:`granwarp.output.read_frame`; the frame must hold the ``grain`` cell data)."""
    verts, fields, beams = read_frame(path, require=("grain",))
    return verts, np.asarray(fields["grain"]).reshape(-1).astype(np.int64), beams


def sieve_frame(run_dir, frame=None, layers=3, apertures_mm=None, rule="intermediate", out_dir=None) -> dict:
    """Fragments and sieve analysis of a saved frame of a run folder.

    Parameters
    ----------
    run_dir: a folder written by ``granwarp run`` (``config.toml``, ``frames.pvd``,
        ``frames/*.vtu``); the frames must hold the beams (``output.beams_in_frames``).
    frame: index into the entries of ``frames.pvd`` (0 = first; negative counts from
        the end); ``None``: the last one.
    layers, apertures_mm, rule: as in :func:`analyze_fragments`.
    out_dir: where to write ``fragments.csv``, ``sieve.csv``, ``sieve.png`` (default
        ``run_dir/sieve_frame_N`` with N the frame's index: the run's own end-of-run analysis is
        never replaced; an ``out_dir`` that is ``run_dir`` itself is refused).

    The density is ``[material] density`` of ``config.toml``; the initial grain centers
    (layers) and d0 come from the first frame listed when its file exists, else from the
    chosen frame itself. Returns the :func:`analyze_fragments` dict plus ``frame``
    (index), ``frame_file`` and ``frame_time`` (s).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise GranwarpError(f"run folder not found: {run_dir}")
    nlayers = _check_layers(layers, "--layers")
    _check_rule(rule, "--rule")
    _apertures_m(apertures_mm, "--apertures")
    cfg = read_run_config(run_dir)
    if not cfg.get("output", {}).get("beams_in_frames", True):
        raise GranwarpError(
            f"{run_dir}/config.toml has output.beams_in_frames = false: its frames hold no beams, "
            "so fragments cannot be found (rerun with output.beams_in_frames = true)"
        )
    density = cfg.get("material", {}).get("density")
    if isinstance(density, bool) or not isinstance(density, (int, float)) or not density > 0:
        raise GranwarpError(f"{run_dir}/config.toml: material.density must be a positive number, got {density!r}")

    entries = pvd_entries(run_dir)
    index = len(entries) - 1 if frame is None else frame
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise GranwarpError(f"--frame must be an integer index into frames.pvd, got {frame!r}")
    if not -len(entries) <= index < len(entries):
        raise GranwarpError(
            f"--frame {index} is out of range: {run_dir}/frames.pvd lists {len(entries)} frame(s), "
            f"indices 0..{len(entries) - 1} (or -{len(entries)}..-1)"
        )
    index = int(index) % len(entries)
    out_dir = sieve_out_dir(run_dir, index) if out_dir is None else Path(out_dir)
    if out_dir.resolve() == run_dir.resolve():
        raise GranwarpError(
            f"--out {out_dir} is the run folder: the sieve would replace the run's own {', '.join(OUTPUT_FILES)}; "
            f"leave out --out (writes {sieve_out_dir(run_dir, index)}) or choose another folder"
        )
    for f in OUTPUT_FILES:
        refuse_run_file(out_dir / f, run_dir)
    t, name = entries[index]
    verts, grain, beams = _frame_blocks(run_dir / name)

    first = run_dir / entries[0][1]
    initial = verts
    if index != 0 and first.is_file():
        initial, grain0, _ = _frame_blocks(first)
        if initial.shape != verts.shape or not np.array_equal(grain0, grain):
            raise GranwarpError(
                f"{first} and {run_dir / name} hold different blocks; they are not frames of one run"
            )
    g = int(grain.max()) + 1 if len(grain) else 0
    centers = _grain_centers(initial, grain, g)
    d0 = float(grain_size(initial, grain).max()) if len(grain) else None

    summary = analyze_fragments(
        verts,
        grain,
        centers,
        density,
        beams,
        np.ones(len(beams), dtype=bool),
        out_dir,
        layers=nlayers,
        apertures_mm=apertures_mm,
        rule=rule,
        d0=d0,
    )
    summary.update({"frame": index, "frame_file": name, "frame_time": t if np.isfinite(t) else None})
    return summary


def sieve_out_dir(run_dir, index: int) -> Path:
    """Default folder of ``granwarp sieve DIR --frame N``: ``DIR/sieve_frame_N`` (N >= 0, the index in
    ``frames.pvd``), apart from the run's own ``sieve.csv`` and ``sieve.png``."""
    return Path(run_dir) / f"sieve_frame_{int(index)}"
