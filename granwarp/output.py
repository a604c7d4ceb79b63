"""Outputs that survive crashes: atomic files, an append-only history, VTU frames and a PVD index.

Every file except ``history.csv`` is written to a temporary file in the same folder and renamed
into place, so a reader never sees a half-written file. ``history.csv`` is appended one flushed row
at a time; a hard kill loses at most the row being written.
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write_bytes(path, data: bytes):
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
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
        import matplotlib  # noqa: F401, PLC0415
    except ImportError:
        if not _MPL_WARNED:
            import sys

            print("granwarp: warning: matplotlib is not installed; PNG pictures are skipped", file=sys.stderr)
            _MPL_WARNED = True
        return False
    return True


_MPL_WARNED = False


def atomic_write_text(path, text: str):
    atomic_write_bytes(path, text.encode())


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


def write_json(path, data: dict):
    atomic_write_text(path, json.dumps(_jsonable(data), indent=2) + "\n")


class HistoryWriter:
    """Append rows to a CSV file with a fixed header, flushing each row."""

    def __init__(self, path, columns, append=False):
        self.path = Path(path)
        self.columns = list(columns)
        exists = append and self.path.exists()
        self._file = open(self.path, "a" if exists else "w", newline="")
        self._writer = csv.writer(self._file)
        if not exists:
            self._writer.writerow(self.columns)
            self._file.flush()

    def write(self, row: dict):
        self._writer.writerow([_fmt(row.get(c, "")) for c in self.columns])
        self._file.flush()

    def close(self):
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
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
    import meshio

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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".vtu", dir=path.parent)
    os.close(fd)
    try:
        meshio.write(tmp, mesh, file_format="vtu")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_pvd(path, entries):
    """Write a ParaView collection: ``entries`` is a list of (time_s, relative_vtu_path)."""
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "  <Collection>"]
    for t, name in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" part="0" file="{name}"/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    atomic_write_text(path, "\n".join(lines))
