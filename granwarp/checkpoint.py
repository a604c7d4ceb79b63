"""Checkpoints: the complete state of a run in one ``.npz``, for an exact continuation.

``DIR/checkpoint.npz`` is written atomically (a temporary file in ``DIR``, then ``os.replace``) every
``output.checkpoint_interval`` s of simulated time, at the first history row after every
``output.checkpoint_wall_interval`` s of wall-clock time (default 600 s, so that a run killed hard
loses at most about ten minutes; 0 turns it off), and at the end of every run (also when the run is
interrupted). ``granwarp run --resume DIR [--set ...]`` continues from it (:func:`granwarp.simulation.resume_simulation`).

What it holds (npz keys; arrays are plain numpy, no pickles):

- ``format`` (``"granwarp-checkpoint"``), ``format_version`` (:data:`FORMAT_VERSION`),
  ``granwarp_version``, ``config`` (the resolved TOML text of the run that wrote it);
- ``state/<name>`` for every name in :attr:`granwarp.model.State.array_names`;
- ``control/gravity``, ``control/wall_velocity``;
- ``model/block_rest_position`` (N,3) float64 and ``model/beam_blocks`` (B,2): the model the state
  belongs to, compared with the rebuilt one on resume (same positions to 1e-6 of the bed size, same
  beams), so a mesh or packing that came out differently is refused rather than silently misused;
- block contact (when on): ``contacts/history``, ``contacts/offset``, ``contacts/work``, ``contacts/normal_spring``, ``contacts/stats`` and the
  broad phase's compact candidate list and motion watch (``broad/candidate_block``, ``candidate_owner``,
  ``candidate_start``, ``candidate_count``, with ``broad/capacity``,
  ``build_displacement``, ``build_orientation``, ``build_beam_intact``, ``block_fragment``, ``watch``,
  the bounds of the last build and ``counters``);
- ``extra``: JSON of :meth:`granwarp.simulation.Simulation.extra_state` (step, time, dt, contact
  rebuild counters, the adaptive chunk length, history cadence, frame index and the frames.pvd
  entries so far, stepping seconds, the start state's energy-budget terms, and whatever else a run
  keeps as scalars).

Why this is bit-identical: the candidate list, the per-slot tangential history and overlap offset,
the build pose the motion watch compares against, the watch itself and the adaptive chunk length
(``_chunk_limit``) are all restored, so the resumed run takes the same chunks, reads the same
watch values and rebuilds the list at the same steps as a run that was never stopped. (Rebuilding
the list on resume instead would change which pairs are candidates and when an overlapping pair
gets its offset, so the trajectories would part.) The chunks of a run are cut at its output events;
:meth:`Simulation.run` puts frames and checkpoints (those by wall-clock time too: they are taken at
the first history row past their interval) on the history-row grid and a run stops on an
interrupt only at the end of an accepted chunk, so a checkpoint never adds a cut that the
uninterrupted run lacks. See README ("Long runs") for the one condition on extending a finished run.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import warp as wp

from .config import dumps, validate
from .errors import ConfigError, GranwarpError
from .kernels.wall_contact import SLOT_BITS, WALL_SLOTS
from .output import atomic_write_bytes, atomic_write_text
from .version import __version__

FORMAT = "granwarp-checkpoint"
#: bump when the keys or their meaning change; older or newer files are refused
FORMAT_VERSION = 7  # 7: block-wall pairs in K slots per block (block_wall_slots; a version-4 to 6 file is converted on reading); 6: beam_damage (the bonds' softening damage; a version-5 file gets 1 - beam_intact); 5: block_wall_mask (the block-wall pairs in contact; a version-4 file gets it derived on reading); 2: compact (CSR) candidate list instead of N x K slots; 3: energy-budget bins and wall work in the state, energy reference in extra; 4: the contact dashpot's normal springs (state wall_normal_spring, contacts/normal_spring)
CHECKPOINT_NAME = "checkpoint.npz"

#: config keys a resume may change: (section, key), key "*" for the whole section. The run's
#: physics and model must stay as they were; a stop criterion, the device and outputs may change.
RESUME_FREE_KEYS = {
    ("simulation", "duration"),
    ("simulation", "device"),
    ("simulation", "output_interval"),
    ("simulation", "cuda_graph"),
    ("simulation", "max_blocks"),
    ("plate", "stop_force"),
    ("plate", "stop_displacement"),
    ("output", "*"),
}

_BROAD_ARRAYS = (
    "candidate_block",
    "candidate_owner",
    "candidate_start",
    "candidate_count",
    "build_displacement",
    "build_orientation",
    "build_beam_intact",
    "block_fragment",
    "watch",
    "counters",
    "block_lower",
    "block_upper",
    "block_center",
    "block_extent",
    "max_extent",
)


class CheckpointError(GranwarpError):
    """A checkpoint is missing, unreadable, of another format or version, or does not fit the model."""


# ----------------------------------------------------------------------------- writing
def checkpoint_arrays(sim) -> dict:
    """Every array and scalar of ``sim`` a continuation needs, as a dict of numpy arrays (npz keys)."""
    data = {
        "format": np.array(FORMAT),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "granwarp_version": np.array(__version__),
        "config": np.array(_config_text(sim.cfg)),
        "extra": np.array(json.dumps(sim.extra_state())),
    }
    for name in sim.state.array_names:
        data[f"state/{name}"] = getattr(sim.state, name).numpy()
    data["model/block_rest_position"] = np.asarray(sim.model.host["block_rest_position"], dtype=np.float64)
    data["model/beam_blocks"] = np.asarray(sim.model.host["beam_blocks"], dtype=np.int64).reshape(-1, 2)
    data["control/gravity"] = sim.control.gravity.numpy()
    data["control/wall_velocity"] = sim.control.wall_velocity.numpy()
    contacts = sim.contacts
    if contacts is not None:
        data["contacts/history"] = contacts.history.numpy()
        data["contacts/offset"] = contacts.offset.numpy()
        data["contacts/work"] = contacts.work.numpy()
        data["contacts/normal_spring"] = contacts.normal_spring.numpy()
        data["contacts/stats"] = contacts.stats.numpy()
        broad = contacts.broad
        for name in _BROAD_ARRAYS:
            data[f"broad/{name}"] = getattr(broad, name).numpy()
        data["broad/max_candidates"] = np.array(broad.max_candidates, dtype=np.int64)
        data["broad/capacity"] = np.array(broad.capacity, dtype=np.int64)
        data["broad/total"] = np.array(broad.total, dtype=np.int64)
        data["broad/build_count"] = np.array(broad.build_count, dtype=np.int64)
        data["broad/grow_count"] = np.array(broad.grow_count, dtype=np.int64)
    return data


def save_checkpoint(path, sim) -> Path:
    """Write the checkpoint of ``sim`` to ``path`` atomically (temporary file in the same folder,
    fsync, ``os.replace``): a reader, or a run killed meanwhile, sees the old file or the new one."""
    path = Path(path)
    buf = io.BytesIO()
    np.savez(buf, **checkpoint_arrays(sim))
    atomic_write_bytes(path, buf.getvalue())
    return path


def _config_text(cfg) -> str:
    return dumps(cfg)


# ----------------------------------------------------------------------------- reading
def read_checkpoint(path) -> dict:
    """Read and check a checkpoint file; return ``{key: numpy array}`` plus ``extra`` as a dict.

    Raises :class:`CheckpointError` (one line) when the file is missing, truncated or corrupted, not
    a granwarp checkpoint, or of another format version or granwarp version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"no checkpoint at {path}: resume needs a folder written by 'granwarp run' (a run writes "
            f"{CHECKPOINT_NAME} at the end, on Ctrl-C, every output.checkpoint_interval and every "
            "output.checkpoint_wall_interval)"
        )
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zipfile.LargeZipFile) as exc:
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupted ({_one_line(exc)}); resume from an intact copy or rerun"
        ) from None
    except Exception as exc:  # noqa: BLE001 (zlib.error and friends from a damaged member)
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupted ({_one_line(exc)}); resume from an intact copy or rerun"
        ) from None
    if "format" not in data or str(data["format"]) != FORMAT:
        raise CheckpointError(f"{path} is not a granwarp checkpoint (no '{FORMAT}' format tag)")
    version = int(data.get("format_version", -1))
    if version == 4 and "state/wall_normal_spring" in data and "state/block_wall_mask" not in data:
        # version 4 had no contact mask but zeroed every open block-wall pair: the mask is the pairs
        # with an overlap (bit k of block i: wall_normal_spring[i W + k] has depth > 0)
        data = dict(data)
        data["state/block_wall_mask"] = _derived_wall_mask(data["state/wall_normal_spring"], data)
        version = 5
    if version == 5:
        # version 5 had brittle bonds only: no damage but on the broken beams
        if "state/beam_intact" in data and "state/beam_damage" not in data:
            data = dict(data)
            data["state/beam_damage"] = (1 - np.asarray(data["state/beam_intact"])).astype(np.float32)
        version = 6
    if version == 6:
        # version 6 kept a slot per block and wall: the pairs in contact move into the block's K slots
        if "state/block_wall_mask" in data:
            data = _slotted_wall_pairs(path, dict(data))
        version = FORMAT_VERSION
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {version}, this granwarp {__version__} reads version "
            f"{FORMAT_VERSION}; resume it with the granwarp that wrote it"
        )
    written_by = str(data.get("granwarp_version", "?"))
    if written_by != __version__:
        raise CheckpointError(
            f"checkpoint {path} was written by granwarp {written_by}, this is {__version__}: a continuation "
            f"would not be exact; resume it with granwarp {written_by}"
        )
    for key in ("config", "extra"):
        if key not in data:
            raise CheckpointError(f"checkpoint {path} lacks '{key}': it is damaged; rerun")
    try:
        data["extra"] = json.loads(str(data["extra"]))
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"checkpoint {path}: its 'extra' record is damaged ({exc.msg}); rerun") from None
    return data


def _one_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _put(path, key, array, target):
    """Copy numpy ``array`` into Warp array ``target`` after checking its shape."""
    array = np.asarray(array)
    want = tuple(target.shape) + tuple(getattr(target.dtype, "_shape_", ()))
    dtype = wp.zeros(0, dtype=target.dtype, device="cpu").numpy().dtype
    if array.shape != want or array.dtype != dtype:
        raise CheckpointError(
            f"checkpoint {path}: '{key}' is {array.dtype}{list(array.shape)} but this model needs "
            f"{dtype}{list(want)}; the model differs from the one that wrote it"
        )
    if target.size:
        target.assign(np.ascontiguousarray(array))


def _derived_wall_mask(spring, data):
    """``State.block_wall_mask`` (N,) int32 of a version-4 checkpoint from its (N W, 2) normal springs."""
    spring = np.asarray(spring)
    n = len(np.asarray(data["state/block_displacement"]))
    walls = len(spring) // n if n else 0
    if walls == 0:
        return np.zeros(n, dtype=np.int32)
    touching = spring.reshape(n, walls, 2)[:, :, 1] > 0.0
    return (touching.astype(np.int64) << np.arange(walls)).sum(axis=1).astype(np.int32)


def _slotted_wall_pairs(path, data):
    """Version-6 block-wall pairs (a slot per block and wall, ``block_wall_mask``) in the K slots per
    block of version 7 (``block_wall_slots``): each block's pairs in contact, in wall order, take its
    first slots; a block in contact with more than K walls cannot be converted."""
    mask = np.asarray(data.pop("state/block_wall_mask")).astype(np.int64)
    n = len(mask)
    names = ("state/wall_tangential", "state/wall_normal_spring", "state/wall_contact_work")
    old = [np.asarray(data[k]) for k in names]
    walls = len(old[0]) // n if n else 0
    slots = min(walls, WALL_SLOTS)
    touching = (mask[:, None] >> np.arange(walls)) & 1 != 0 if walls else np.zeros((n, 0), bool)
    block, wall = np.nonzero(touching)
    rank = np.arange(len(block)) - np.searchsorted(block, block)
    if len(rank) and rank.max() >= slots:
        raise CheckpointError(
            f"checkpoint {path}: a block touches {int(rank.max()) + 1} walls at once, more than the "
            f"{slots} pair slots per block this granwarp keeps; resume it with the granwarp that wrote it"
        )
    packed = np.zeros(n, dtype=np.int64)
    np.add.at(packed, block, (wall + 1) << (SLOT_BITS * rank))
    data["state/block_wall_slots"] = packed.astype(np.int32)
    for key, a in zip(names, old):
        a = a.reshape((n, walls) + a.shape[1:])
        new = np.zeros((n * slots,) + a.shape[2:], dtype=a.dtype)
        new[block * slots + rank] = a[block, wall]
        data[key] = new
    m = len(np.asarray(data["state/world_active"])) if "state/world_active" in data else 1
    data.setdefault("state/wall_slot_overflow", np.zeros(m, dtype=np.int32))
    return data


def _need(data, path, key):
    if key not in data:
        raise CheckpointError(f"checkpoint {path} lacks '{key}': it is damaged or from another build of the model")
    return data[key]


def _check_same_model(path, data, model):
    """Refuse (ConfigError) when the rebuilt model's rest positions or beams differ from the checkpoint's."""
    rest = np.asarray(model.host["block_rest_position"], dtype=np.float64)
    beams = np.asarray(model.host["beam_blocks"], dtype=np.int64).reshape(-1, 2)
    saved_rest = _need(data, path, "model/block_rest_position")
    saved_beams = _need(data, path, "model/beam_blocks")
    size = float(np.ptp(rest, axis=0).max()) if len(rest) else 0.0
    if saved_rest.shape != rest.shape or not np.allclose(saved_rest, rest, rtol=0.0, atol=1e-6 * max(size, 1e-12)):
        raise ConfigError(
            f"checkpoint {path}: the rebuilt blocks lie elsewhere than the checkpointed ones (another mesh, "
            "mesh cache, seed or packing); resume where the same mesh comes out, or rerun"
        )
    if saved_beams.shape != beams.shape or not np.array_equal(saved_beams, beams):
        raise ConfigError(f"checkpoint {path}: the rebuilt model's beams differ from the checkpointed ones; rerun")


def load_checkpoint(path, sim, data=None):
    """Restore ``sim`` (a freshly built :class:`granwarp.simulation.Simulation` of the same model) from
    the checkpoint at ``path`` (or from ``data``, a :func:`read_checkpoint` result): state, control,
    block-contact arrays and run bookkeeping. Returns the checkpoint data."""
    path = Path(path)
    if data is None:
        data = read_checkpoint(path)
    model = sim.model
    extra = data["extra"]
    for key, have in (("block_count", model.block_count), ("beam_count", model.beam_count), ("wall_count", model.wall_count)):
        saved = extra.get(key)
        if saved != have:
            raise ConfigError(
                f"checkpoint {path} holds {saved} {key.split('_')[0]}s but the rebuilt model has {have}: "
                "the grains, mesh or walls changed since it was written (same config, seed and mesh needed)"
            )
    _check_same_model(path, data, model)
    if extra.get("dt") != sim.dt:
        raise ConfigError(
            f"simulation.dt: the checkpoint ran with dt = {extra.get('dt')!r} s, the rebuilt model gives "
            f"{sim.dt!r} s; resume with the dt of the run (set simulation.dt = {extra.get('dt')!r})"
        )
    for name in sim.state.array_names:
        if name == "world_active" and "state/world_active" not in data:
            continue  # written before worlds existed: one world, still stepping (the fresh state's ones)
        _put(path, f"state/{name}", _need(data, path, f"state/{name}"), getattr(sim.state, name))
    _put(path, "control/gravity", _need(data, path, "control/gravity"), sim.control.gravity)
    _put(path, "control/wall_velocity", _need(data, path, "control/wall_velocity"), sim.control.wall_velocity)
    contacts = sim.contacts
    has_contacts = "contacts/history" in data
    if (contacts is not None) != has_contacts:
        raise ConfigError(
            f"simulation.block_contact: the checkpoint {path} was written with block contact "
            f"{'on' if has_contacts else 'off'}; resume with the same setting"
        )
    if contacts is not None:
        broad = contacts.broad
        capacity = int(_need(data, path, "broad/capacity"))
        if capacity != broad.capacity:
            # the run had grown its capacity: take the saved layout
            broad.resize(capacity)
            contacts._allocate_slots()
        broad.max_candidates = int(_need(data, path, "broad/max_candidates"))
        for name in _BROAD_ARRAYS:
            _put(path, f"broad/{name}", _need(data, path, f"broad/{name}"), getattr(broad, name))
        _put(path, "contacts/history", _need(data, path, "contacts/history"), contacts.history)
        _put(path, "contacts/offset", _need(data, path, "contacts/offset"), contacts.offset)
        _put(path, "contacts/work", _need(data, path, "contacts/work"), contacts.work)
        _put(path, "contacts/normal_spring", _need(data, path, "contacts/normal_spring"), contacts.normal_spring)
        _put(path, "contacts/stats", _need(data, path, "contacts/stats"), contacts.stats)
        broad.total = int(_need(data, path, "broad/total"))
        broad.build_count = int(_need(data, path, "broad/build_count"))
        broad.grow_count = int(_need(data, path, "broad/grow_count"))
        broad.fragment_index.number(sim.model)
        contacts._built = True
    sim.set_extra_state(extra)
    return data


# ----------------------------------------------------------------------------- resuming
def _normalized(cfg_or_text) -> dict:
    """A resolved config in a canonical form (through TOML and validation) for comparisons."""
    text = cfg_or_text if isinstance(cfg_or_text, str) else dumps(cfg_or_text)
    return validate(tomllib.loads(text)).to_dict()


def check_resume_config(saved_text: str, cfg: dict, path) -> None:
    """Refuse (one-line :class:`ConfigError`) when ``cfg`` differs from the checkpoint's config in a key
    outside :data:`RESUME_FREE_KEYS`."""
    try:
        old = _normalized(saved_text)
    except (tomllib.TOMLDecodeError, GranwarpError) as exc:
        raise CheckpointError(f"checkpoint {path}: its config does not read back ({_one_line(exc)})") from None
    new = _normalized(cfg)
    for section in sorted(set(old) | set(new)):
        if (section, "*") in RESUME_FREE_KEYS:
            continue
        a, b = old.get(section), new.get(section)
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b)):
                if (section, key) in RESUME_FREE_KEYS or a.get(key) == b.get(key):
                    continue
                raise ConfigError(
                    f"{section}.{key} = {_show(b.get(key))} differs from the checkpointed run's {_show(a.get(key))}: "
                    f"a resume may change only {', '.join(_free_names())}; start a new run for other changes"
                )
        elif a != b:
            name = f"[[{section}]]" if isinstance(a, list) or isinstance(b, list) else f"[{section}]"
            raise ConfigError(
                f"{name} differs from the checkpointed run's: a resume may change only "
                f"{', '.join(_free_names())}; start a new run for other changes"
            )


def _show(v):
    return "(unset)" if v is None else repr(v)


def _free_names():
    return sorted(f"{s}.{k}" if k != "*" else f"[{s}]" for s, k in RESUME_FREE_KEYS)


def trim_history(path, step: int, columns=None) -> int:
    """Keep the header and the rows of ``path`` (history.csv) with ``step`` column <= ``step`` (rows a
    killed run wrote after its last checkpoint, and a half-written last line, are dropped); rewritten
    atomically. ``columns``: the header the file must have (refused otherwise, since appended rows
    would not line up). Returns the number of rows kept."""
    path = Path(path)
    if not path.is_file():
        return 0
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return 0
    header = rows[0]
    if columns is not None and header != list(columns):
        raise CheckpointError(
            f"{path} has the columns {','.join(header)}; this granwarp writes {','.join(columns)}: "
            "resume with the granwarp that started the run"
        )
    if "step" not in header:
        raise CheckpointError(f"{path} has no 'step' column; it is not a granwarp history")
    k = header.index("step")
    kept = []
    for row in rows[1:]:
        if len(row) != len(header):
            break
        try:
            if int(float(row[k])) > step:
                break
        except ValueError:
            break
        kept.append(row)
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    writer.writerows(kept)
    atomic_write_text(path, buf.getvalue())
    return len(kept)


def remove_stale_temporaries(run_dir) -> None:
    """Delete temporary files (``.NAME.*.tmp`` / ``.vtu``) a killed writer left in ``run_dir`` and
    ``run_dir/frames``."""
    for folder in (Path(run_dir), Path(run_dir) / "frames"):
        if folder.is_dir():
            for p in folder.glob(".*.*"):
                if p.is_file() and (p.suffix in (".tmp", ".vtu")):
                    try:
                        os.unlink(p)
                    except OSError:
                        pass
