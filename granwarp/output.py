"""The files of a run: atomic writes, an append-only history, VTU frames and a PVD index, and their
readers.

Every file except ``history.csv`` is written to a temporary file in the same folder and renamed
into place, so a reader never sees a half-written file. ``history.csv`` is appended one flushed row
at a time; a hard kill loses at most the row being written. A failed write (a full disk) raises an
``OSError`` that names the file meant (:func:`naming_errors`, :func:`describe_os_error`). JSON is
strict: NaN and infinities are written as ``null``.

:func:`check_run_folder` and :func:`clear_run_outputs` guard ``granwarp run --out``: a folder that
holds a run is not written over unless asked, and then only the run's own outputs are removed.
:func:`read_run_config`, :func:`pvd_entries` and :func:`read_frame` read a saved run back (``granwarp
sieve``, ``granwarp render``); a missing or damaged file raises :class:`GranwarpError` (one line).
"""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import math
import os
import shutil
import sys
import tempfile
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import GranwarpError

#: files ``granwarp run`` writes at the top of its ``--out`` folder; a folder holding one of them (or
#: :data:`RUN_FOLDERS`) holds a run
RUN_FILES = (
    "config.toml",
    "history.csv",
    "summary.json",
    "checkpoint.npz",
    "frames.pvd",
    "fragments.csv",
    "sieve.csv",
    "sieve_by_height.csv",
    "sieve.png",
    "load_displacement.png",
    "ensemble.csv",
    "ensemble_sieve.csv",
    "ensemble_sieve_by_height.csv",
    "ensemble_summary.json",
    "ensemble_load_displacement.png",
)
#: folders ``granwarp run`` writes in its ``--out`` folder (an ensemble's worlds: ``world_000``, ...)
RUN_FOLDERS = ("frames", "parts")  # parts: an ensemble run over a cluster (granwarp.cluster)
#: glob pattern of an ensemble's world folders
WORLD_FOLDERS = "world_[0-9][0-9][0-9]"
#: glob pattern of the per-group files of an ensemble with ``ensemble.vary`` (``ensemble_00.csv``, ...)
GROUP_FILES = "ensemble*_[0-9][0-9].*"
#: folders of the commands that read a run (``granwarp render``, ``granwarp sieve``), glob patterns
DERIVED_FOLDERS = ("render", "sieve_frame_*")


@contextlib.contextmanager
def naming_errors(path):
    """Re-raise an ``OSError`` inside the block as one whose ``filename`` is ``path`` (a failed
    ``write()`` or ``fsync()`` names no file, and a temporary file's name is not the one meant)."""
    try:
        yield
    except OSError as exc:
        if exc.errno is None:
            raise OSError(errno.EIO, str(exc) or type(exc).__name__, str(path)) from exc
        raise OSError(exc.errno, exc.strerror, str(path)) from exc


def describe_os_error(exc: OSError) -> str | None:
    """One line for a failed file operation, or ``None`` when ``exc`` is not about a file (a bug to
    report with its traceback). A full disk or quota always gets its line."""
    name = exc.filename
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        where = f"cannot write {name}" if name else "cannot write the outputs"
        return f"{where}: the disk is full ({exc.strerror}); free some space or write elsewhere"
    if name is None:
        return None
    return f"{name}: {exc.strerror or exc}"


def atomic_write_bytes(path, data: bytes):
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    with naming_errors(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def have_matplotlib() -> bool:
    """True when matplotlib imports; otherwise warn once on stderr (pictures are skipped, data files
    are still written, and ``granwarp sieve DIR`` redraws the sieve picture where matplotlib is)."""
    global _MPL_WARNED
    try:
        import matplotlib  # noqa: F401, PLC0415  (heavy and optional: imported only to check)
    except ImportError:
        if not _MPL_WARNED:
            print("granwarp: warning: matplotlib is not installed; PNG pictures are skipped", file=sys.stderr)
            _MPL_WARNED = True
        return False
    return True


_MPL_WARNED = False


def atomic_write_text(path, text: str):
    atomic_write_bytes(path, text.encode())


def _jsonable(v):
    """``v`` with numpy values made plain Python and NaN / +-inf made ``None`` (strict JSON has no
    NaN or Infinity; ``json.dumps`` would write the bare words, which strict readers reject)."""
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def strict_json(data, indent=2, default=None) -> str:
    """``data`` as strict JSON text (NaN and infinities as ``null``, numpy values as plain ones);
    ``default`` as in ``json.dumps``, for other objects."""
    return json.dumps(_jsonable(data), indent=indent, allow_nan=False, default=default)


def write_json(path, data: dict):
    """Write ``data`` to ``path`` atomically as strict JSON (:func:`strict_json`)."""
    atomic_write_text(path, strict_json(data) + "\n")


class HistoryWriter:
    """Append rows to a CSV file with a fixed header, flushing each row."""

    def __init__(self, path, columns, append=False):
        self.path = Path(path)
        self.columns = list(columns)
        exists = append and self.path.exists()
        with naming_errors(self.path):
            self._file = open(self.path, "a" if exists else "w", newline="")
            self._writer = csv.writer(self._file)
            if not exists:
                self._writer.writerow(self.columns)
                self._file.flush()

    def write(self, row: dict):
        with naming_errors(self.path):
            self._writer.writerow([_fmt(row.get(c, "")) for c in self.columns])
            self._file.flush()

    def close(self):
        if not self._file.closed:
            try:
                with naming_errors(self.path):
                    self._file.flush()
                    os.fsync(self._file.fileno())
            finally:
                with contextlib.suppress(OSError):  # the buffer could not be written: already reported
                    self._file.close()


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return v


def read_history(path) -> dict:
    """Read a history.csv into a dict of float numpy arrays keyed by column (an empty cell, such as
    the contact columns of a run without block contact, reads as NaN)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    body = [[cell if cell != "" else "nan" for cell in row] for row in body]
    data = np.array(body, dtype=float).reshape(len(body), len(header))
    return {name: data[:, k] for k, name in enumerate(header)}


def write_frame(path, block_vertices, cell_data: dict, beam_lines=None, line_points=None):
    """Write one VTU frame: tets as cells (4 own points each) and optionally beams as line cells.

    ``block_vertices`` (N,4,3) m; ``cell_data`` name -> (N,) or (N,3) arrays for the tets;
    ``beam_lines`` (M,2) indices into ``line_points`` (K,3) (the block centroids).
    """
    import meshio  # heavy: imported when a frame is written or read

    n = len(block_vertices)
    points = block_vertices.reshape(-1, 3)
    cells = [("tetra", np.arange(4 * n, dtype=np.int64).reshape(n, 4))]
    data = {k: [np.asarray(v)] for k, v in cell_data.items()}
    if beam_lines is not None and line_points is not None and len(beam_lines):
        offset = len(points)
        points = np.concatenate([points, line_points])
        cells.append(("line", np.asarray(beam_lines, dtype=np.int64) + offset))
        for k, v in cell_data.items():
            v = np.asarray(v)
            data[k].append(np.zeros((len(beam_lines),) + v.shape[1:], dtype=v.dtype))
    mesh = meshio.Mesh(points.astype(np.float64), cells, cell_data=data)
    path = Path(path)
    with naming_errors(path):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".vtu", dir=path.parent)
        os.close(fd)
        try:
            meshio.write(tmp, mesh, file_format="vtu")
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def read_vtu(path):
    """Read a VTU file with meshio; a missing, truncated or damaged file raises :class:`GranwarpError`
    (one line). ``meshio.read`` would print ``Error: ...`` and exit the process on a damaged file, so
    meshio's VTU reader is called directly."""
    import meshio  # heavy: imported when a frame is written or read
    import meshio.vtu

    path = Path(path)
    if not path.is_file():
        raise GranwarpError(f"frame file not found: {path}")
    try:
        return meshio.vtu.read(str(path))
    except Exception as exc:  # noqa: BLE001 (meshio and the XML parser raise many kinds on a damaged file)
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise GranwarpError(
            f"cannot read frame {path}: truncated or damaged VTU file ({why}); rerun the run, or pick another --frame"
        ) from None


class Frame(NamedTuple):
    """One saved frame (:func:`read_frame`); unpacks as ``verts, fields, beams``."""

    #: (N, 4, 3) float64 world vertices of the blocks (tets), m
    vertices: np.ndarray
    #: cell field name (``grain``, ``fragment``, ``velocity``, ``damage``) -> (N, ...) values of the tets
    fields: dict
    #: (M, 2) int64 intact beams as pairs of block indices
    beams: np.ndarray


def read_frame(path, require=()) -> Frame:
    """Read a VTU frame written by :func:`write_frame`: the tet cells' points, their cell fields and the
    line cells (intact beams) with the 4N point offset removed (line points are the block centroids,
    appended after the 4N tet points).

    ``require``: names of cell fields the frame must hold. A frame without tets, without a required
    field or whose lines do not join blocks raises :class:`GranwarpError` (one line).
    """
    path = Path(path)
    mesh = read_vtu(path)
    points = np.asarray(mesh.points, dtype=np.float64)
    tets, lines, fields = [], [], {}
    for k, block in enumerate(mesh.cells):
        if block.type == "tetra":
            tets.append(np.asarray(block.data, dtype=np.int64))
            for name, data in mesh.cell_data.items():
                fields.setdefault(name, []).append(np.asarray(data[k]))
        elif block.type == "line":
            lines.append(np.asarray(block.data, dtype=np.int64))
    if not tets:
        raise GranwarpError(f"frame {path} holds no tetra cells")
    for name in require:
        if name not in fields:
            raise GranwarpError(f"frame {path} has no {name!r} cell data")
    tets = np.concatenate(tets)
    n = len(tets)
    fields = {name: np.concatenate(v) for name, v in fields.items()}
    beams = np.concatenate(lines) - 4 * n if lines else np.zeros((0, 2), dtype=np.int64)
    if beams.size and (beams.min() < 0 or beams.max() >= n):
        raise GranwarpError(f"frame {path}: beam line cells do not point at the {n} block centroids")
    return Frame(points[tets], fields, beams)


def pvd_entries(run_dir) -> list[tuple[float, str]]:
    """``[(time s, file relative to run_dir)]`` of ``run_dir/frames.pvd`` (:func:`write_pvd`), in the order
    listed (a time that is not a number reads NaN). A run without frames raises :class:`GranwarpError`."""
    run_dir = Path(run_dir)
    pvd = run_dir / "frames.pvd"
    if not pvd.is_file():
        worlds = sorted(p.name for p in run_dir.glob(WORLD_FOLDERS) if p.is_dir())
        if worlds:
            raise GranwarpError(f"{run_dir} holds an ensemble: its frames are in each world's folder, e.g. {run_dir / worlds[0]}")
        raise GranwarpError(f"no frames in {run_dir}: {pvd.name} not found (run with output.frames > 0)")
    try:
        root = ET.parse(pvd).getroot()
    except (ET.ParseError, OSError) as exc:
        raise GranwarpError(f"cannot read {pvd}: {exc}") from None
    entries = []
    for ds in root.iter("DataSet"):
        name = ds.get("file")
        if name:
            try:
                t = float(ds.get("timestep", "nan"))
            except ValueError:
                t = float("nan")
            entries.append((t, name))
    if not entries:
        raise GranwarpError(f"no frames in {run_dir}: {pvd.name} lists none (run with output.frames > 0)")
    return entries


def read_run_config(run_dir) -> dict:
    """The ``config.toml`` a run wrote into ``run_dir``, as the plain TOML tables (not checked against the
    configuration's schema). A missing, unreadable, non-UTF-8 or malformed file raises
    :class:`GranwarpError` (one line)."""
    run_dir = Path(run_dir)
    path = run_dir / "config.toml"
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise GranwarpError(f"{run_dir} is not a granwarp run folder: config.toml not found") from None
    except (tomllib.TOMLDecodeError, OSError) as exc:
        raise GranwarpError(f"cannot read {path}: {exc}") from None
    except UnicodeDecodeError:
        raise GranwarpError(f"cannot read {path}: not UTF-8 text (TOML files must be UTF-8)") from None


def write_pvd(path, entries):
    """Write a ParaView collection: ``entries`` is a list of (time_s, relative_vtu_path)."""
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "  <Collection>"]
    for t, name in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" part="0" file="{name}"/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    atomic_write_text(path, "\n".join(lines))


# ----------------------------------------------------------------------------- the --out folder of a run
def run_outputs(folder) -> list[Path]:
    """The entries of ``folder`` that a run (:data:`RUN_FILES`, :data:`RUN_FOLDERS`), a reader of a run
    (:data:`DERIVED_FOLDERS`) or an interrupted atomic write (``.NAME.*.tmp``) left there; sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = set()
    for name in RUN_FILES + RUN_FOLDERS:
        p = folder / name
        if p.exists() or p.is_symlink():
            found.add(p)
    for pattern in DERIVED_FOLDERS + (WORLD_FOLDERS,):
        found.update(p for p in folder.glob(pattern) if p.is_dir() and not p.is_symlink())
    found.update(p for p in folder.glob(GROUP_FILES) if p.is_file())
    stems = tuple(f".{n}." for n in RUN_FILES) + tuple(f".{n.rsplit('.', 1)[0]}." for n in RUN_FILES) + (".granwarp-probe.",)
    found.update(p for p in folder.glob(".*.tmp*") if p.is_file() and p.name.startswith(stems))
    return sorted(found)


def holds_run(folder) -> list[str]:
    """Names of the run files and folders in ``folder`` (empty when it holds no run)."""
    folder = Path(folder)
    found = [n for n in RUN_FILES + RUN_FOLDERS if (folder / n).exists() or (folder / n).is_symlink()]
    if not folder.is_dir():
        return found
    return found + sorted(p.name for p in folder.glob(WORLD_FOLDERS) if p.is_dir()) + sorted(p.name for p in folder.glob(GROUP_FILES) if p.is_file())


def check_run_folder(out, overwrite=False, keep=(), option="--out") -> Path:
    """Make sure ``out`` can take a new run, before anything is meshed or built; return it as a Path.

    Creates ``out`` (and its parents) when missing and writes a probe file in it. Raises
    :class:`GranwarpError` (one line) when ``out`` is a file, cannot be created or written, or already
    holds a run (:func:`holds_run`) and ``overwrite`` is false. An existing empty folder, or one that
    holds no run, is fine. With ``overwrite``, ``out`` must hold nothing but run outputs
    (:func:`run_outputs`) and none of them may be a path in ``keep`` (the config being run); nothing
    is removed here: call :func:`clear_run_outputs` once the new model is built (a config or mesh
    mistake then leaves the old run whole).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise GranwarpError(f"{option} {out} is a file, not a folder: choose a folder for the run's outputs")
    found = holds_run(out)
    if found and not overwrite:
        raise GranwarpError(
            f"{option} {out} already holds a run ({', '.join(found[:3])}{', ...' if len(found) > 3 else ''}): "
            "pass --overwrite to replace it, "
            f"or continue it with: granwarp run --resume {out}"
        )
    if found:
        ours = set(run_outputs(out))
        other = sorted(p.name for p in out.iterdir() if p not in ours)
        if other:
            more = f" and {len(other) - 3} more" if len(other) > 3 else ""
            raise GranwarpError(
                f"--overwrite: {option} {out} does not look like a run folder, it also holds "
                f"{', '.join(other[:3])}{more}; move those away or choose another folder"
            )
        for path in keep:
            p = Path(path).resolve()
            if any(p == q.resolve() or q.resolve() in p.parents for q in ours):
                raise GranwarpError(f"--overwrite would delete {path}, which this run reads: copy it out of {out} first")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".granwarp-probe.", suffix=".tmp", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        why = "the disk is full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else (exc.strerror or str(exc))
        raise GranwarpError(f"{option} {out} cannot be written ({why}): choose a writable folder") from None
    return out


def clear_run_outputs(out) -> list[Path]:
    """Remove the outputs of an earlier run from ``out`` (:func:`run_outputs`), for
    ``granwarp run --overwrite``; returns what was removed. Other files are left alone; a symbolic
    link is removed as a link, never followed, so nothing outside ``out`` is deleted."""
    out = Path(out)
    removed = []
    for p in run_outputs(out):
        with naming_errors(p):
            if p.is_symlink() or not p.is_dir():
                p.unlink()
            else:
                shutil.rmtree(p)
        removed.append(p)
    return removed


def refuse_run_file(path, run_dir, option="--out") -> Path:
    """Raise :class:`GranwarpError` when writing ``path`` would replace a file the run in ``run_dir``
    wrote (:data:`RUN_FILES` at its top, anything in ``frames/``); return ``path`` as a Path."""
    path = Path(path)
    target, run = path.resolve(), Path(run_dir).resolve()
    if (target.parent == run and target.name in RUN_FILES) or run / "frames" in target.parents:
        raise GranwarpError(
            f"{option} {path} would replace the run's own {target.relative_to(run)}: choose another file or folder"
        )
    return path
