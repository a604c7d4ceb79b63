"""An ensemble over many processes, GPUs or machines, on Dask distributed: its worlds split into parts,
each part a batched ensemble of its own on one worker, the outputs gathered into one ensemble folder.

``granwarp run CONFIG --out DIR --cluster ADDRESS`` joins a running Dask scheduler (``dask scheduler``
and ``dask worker ADDRESS`` on each machine; every worker needs granwarp, and all of them the folder
``DIR``: a shared filesystem); ``--cluster`` alone starts a local cluster, one worker per visible GPU
with a CUDA device, else one per CPU core (``--workers N`` sets the count). Python::

    import granwarp as gw
    cfg = gw.load_config("crush.toml", overrides=["ensemble.count=16"])
    result = gw.run_cluster(cfg, "out/crush16", workers=4)

The parts follow the worlds in order (never mixing two values of ``ensemble.vary``); part ``p`` runs
as the ensemble of its seeds in ``DIR/parts/part_PP/`` (its config, checkpoint and its own ensemble
tables stay there), on ``cuda:p mod GPUs`` of its worker for a CUDA device. Its world folders then move
to ``DIR/world_NNN/`` under their index in the whole ensemble, and ``ensemble.csv``, the sieve bands,
``ensemble_summary.json`` and the band picture are written from them as a single-process ensemble
writes them. Every world is the single run of its seed (bit for bit), so the gathered folder holds the
files of the single-process ensemble, but for timing and contact bookkeeping (the parts' steps,
wall seconds and rates). With ``simulation.dt = "auto"`` each part steps at the smallest step of its
own worlds, which may be longer than the whole ensemble's: set ``simulation.dt`` to compare. A part
that fails fails the run (its error is raised here). A distributed ensemble is not resumed as one:
each part's checkpoint resumes that part (``granwarp run --resume DIR/parts/part_PP``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import uuid
from pathlib import Path

import warp as wp

from . import config as config_mod
from .config import Config, EnsembleConfig, load_config
from .ensemble import Ensemble, EnsembleResult, grouped_summary, run_figures, world_groups, write_group_files
from .errors import ConfigError, GranwarpError
from .output import atomic_write_text, write_json
from .scene import ensemble_worlds

try:  # an optional dependency: granwarp[cluster]
    import distributed
except ImportError:  # pragma: no cover - exercised only where distributed is missing
    distributed = None

#: the folder of the parts inside an ensemble folder
PARTS_DIR = "parts"
#: seconds to wait for a remote scheduler's first worker
WORKER_WAIT = 60.0


def split_worlds(cfg: Config, parts: int) -> list:
    """The worlds of ``cfg``'s ensemble in contiguous parts of at most ``ceil(worlds / parts)`` worlds,
    none across two values of ``ensemble.vary`` (so up to ``parts`` plus the values less one parts): a list of ``(part config, world indices)``, each config the ensemble of its
    part's seeds (and its one varied value)."""
    layout = ensemble_worlds(cfg)
    per = max(1, math.ceil(len(layout) / max(1, parts)))
    out = []
    for over, members in world_groups(layout):
        for start in range(0, len(members), per):
            chunk = members[start:start + per]
            vary = {name: [value] for name, value in over.items()} or None
            ensemble = EnsembleConfig(seeds=[layout[k][0] for k in chunk], vary=vary)
            out.append((dataclasses.replace(cfg, ensemble=ensemble), chunk))
    return out


def run_part(config_path: str, out_dir: str, device: str) -> dict:
    """Run one part (the ensemble of ``config_path``) into ``out_dir`` on ``device``; what the gathering
    needs: the worlds' summaries and the part's size and timing (the task a Dask worker runs)."""
    cfg = load_config(config_path, overrides=[f'simulation.device="{device}"'])
    ensemble = Ensemble(cfg, out_dir=out_dir, quiet=True)
    result = ensemble.run()
    return {"world_summaries": result.world_summaries, "figures": run_figures(ensemble.sim)}


def gathered_figures(parts: list) -> dict:
    """The ensemble-wide figures of parts that ran side by side: their sizes and rates summed, the
    longest wall time and step count, the smallest step."""
    figures = [p["figures"] for p in parts]
    return {
        "block_count": sum(f["block_count"] for f in figures),
        "beam_count": sum(f["beam_count"] for f in figures),
        "dt": min(f["dt"] for f in figures),
        "steps": max(f["steps"] for f in figures),
        "wall_seconds": max(f["wall_seconds"] for f in figures),
        "tet_steps_per_second": sum(f["tet_steps_per_second"] for f in figures),
        "parts": len(figures),
    }


def _client(address: str | None, workers: int | None, device: str):
    """A Dask client of the scheduler at ``address``, or of a new local cluster (``workers`` processes;
    unset: one per visible GPU for a CUDA ``device``, else one per CPU core), and the local cluster to
    close (None for a remote one)."""
    if distributed is None:
        raise ConfigError("run --cluster needs Dask distributed: pip install 'granwarp[cluster]' (or pip install distributed)")
    if address is not None:
        try:
            return distributed.Client(address, timeout=WORKER_WAIT), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--cluster {address}: no Dask scheduler answers there ({type(exc).__name__}); start one with 'dask scheduler'") from None
    if workers is None:
        workers = wp.get_cuda_device_count() if device.startswith("cuda") else (os.cpu_count() or 1)
    if workers < 1:
        raise ConfigError(f"--workers {workers}: a local cluster needs at least one worker")
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
    try:
        return distributed.Client(cluster), cluster
    except Exception:
        cluster.close()
        raise


def run_cluster(cfg: Config, out_dir, address: str | None = None, workers: int | None = None) -> EnsembleResult:
    """Run the ensemble of ``cfg`` over a Dask cluster (see the module) into the new folder ``out_dir``;
    ``address``: a running scheduler's (unset: a local cluster of ``workers``)."""
    if cfg.ensemble is None:
        raise ConfigError("run --cluster runs an ensemble: add an [ensemble] section (ensemble.count or ensemble.seeds)")
    out = Path(out_dir)
    taken = sorted(p.name for p in out.glob("world_*")) + ([PARTS_DIR] if (out / PARTS_DIR).exists() else [])
    if taken:
        raise ConfigError(f"{out} holds {taken[0]} already: run --cluster into a new --out folder (or pass --overwrite)")
    device = cfg.simulation.device
    client, cluster = _client(address, workers, device)
    try:
        if address is not None:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT)
            except TimeoutError:
                raise ConfigError(f"--cluster {address}: no worker joined that scheduler in {WORKER_WAIT:g} s; start one with 'dask worker {address}'") from None
        size = len(client.scheduler_info()["workers"]) or 1
        parts = split_worlds(cfg, size)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "config.toml", config_mod.dumps(cfg))  # the first part's, resolved, once gathered
        gpus = wp.get_cuda_device_count() if device.startswith("cuda") and address is None else 0
        futures = []
        for p, (part_cfg, _) in enumerate(parts):
            folder = out / PARTS_DIR / f"part_{p:02d}"
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / "part.toml"
            atomic_write_text(path, config_mod.dumps(part_cfg))
            part_device = f"cuda:{p % gpus}" if gpus else device
            futures.append(client.submit(run_part, str(path), str(folder), part_device, pure=False, key=f"granwarp-part-{p}-{uuid.uuid4().hex}"))
        results = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return _gather(cfg, out, parts, results)


def _gather(cfg: Config, out: Path, parts: list, results: list) -> EnsembleResult:
    """Move the parts' world folders to their places in ``out`` and write the ensemble files (and
    ``config.toml``: the first part's, as resolved, with the whole ``[ensemble]``)."""
    first = out / PARTS_DIR / "part_00" / "config.toml"
    text = first.read_text()
    header = "".join(line for line in text.splitlines(True) if line.startswith("#"))
    resolved = load_config(first)
    resolved.ensemble = cfg.ensemble
    resolved.simulation.device = cfg.simulation.device
    atomic_write_text(out / "config.toml", header + config_mod.dumps(resolved))
    layout = ensemble_worlds(cfg)
    summaries = [None] * len(layout)
    for p, ((_, members), result) in enumerate(zip(parts, results)):
        for local, k in enumerate(members):
            source = out / PARTS_DIR / f"part_{p:02d}" / f"world_{local:03d}"
            target = out / f"world_{k:03d}"
            if target.exists():
                raise GranwarpError(f"{target} exists already: gather the parts into a new --out folder")
            shutil.move(str(source), str(target))
            summaries[k] = result["world_summaries"][local]
    groups = world_groups(layout)
    seeds = [seed for seed, _ in layout]
    summary = grouped_summary(summaries, seeds, gathered_figures(results), groups, cfg.ensemble.vary or {})
    write_json(out / "ensemble_summary.json", summary)
    plate_run = cfg.plate is not None
    for g, (over, members) in enumerate(groups):
        write_group_files(out, [out / f"world_{k:03d}" for k in members], over, plate_run, "" if len(groups) == 1 else f"_{g:02d}")
    return EnsembleResult(out, summary, summaries)
