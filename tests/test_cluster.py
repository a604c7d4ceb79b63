"""Ensembles over a Dask cluster: the worlds split into parts run by workers, gathered into one ensemble folder."""

import json

import pytest
from helpers import CRUSH, DEVICES, FAST_CRUSH

import granwarp as gw
from granwarp.cli import main
from granwarp.cluster import split_worlds
from granwarp.scene import ensemble_worlds

#: the fast crush of tests/helpers.py, with two frames per world
FAST = [*FAST_CRUSH, "output.frames=2"]

#: figures that are the parts' and not the physics': timing and the shared contact bookkeeping
NOT_COMPARED = {"wall_seconds", "tet_steps_per_second", "contact_rebuilds", "contact_freezes", "contact_skin", "dt_critical"}


def _config(tmp_path, overrides):
    path = tmp_path / "crush.toml"
    path.write_text(CRUSH)
    return gw.load_config(path, overrides=FAST + list(overrides))


def _physics(figures: dict) -> dict:
    return {k: v for k, v in figures.items() if k.split(".")[0] not in NOT_COMPARED}


@pytest.mark.parametrize("device", DEVICES)
def test_cluster_ensemble_is_the_single_process_one(tmp_path, device):
    """Check that a 3-world ensemble run over a local cluster of 2 workers (parts of 2 and 1 worlds)
    writes the folder of the single-process ensemble: every world's history, fragments and summary,
    the ensemble tables and config to the byte, the ensemble summary's figures but for timing."""
    cfg = _config(tmp_path, ["ensemble.count=3", "simulation.seed=4", f'simulation.device="{device}"'])
    gw.Ensemble(cfg, out_dir=tmp_path / "one", device=device).run()
    result = gw.run_cluster(cfg, tmp_path / "two", workers=2)
    one, two = tmp_path / "one", tmp_path / "two"
    assert result.summary["parts"] == 2 and result.summary["world_count"] == 3
    for k in range(3):
        world = f"world_{k:03d}"
        for name in ("history.csv", "fragments.csv", "sieve.csv", "config.toml"):
            assert (one / world / name).read_bytes() == (two / world / name).read_bytes(), f"{world}/{name}"
        a, b = (json.loads((d / world / "summary.json").read_text()) for d in (one, two))
        assert _physics(a) == _physics(b), world
    for name in ("ensemble.csv", "ensemble_sieve.csv", "ensemble_sieve_by_height.csv", "config.toml"):
        assert (one / name).read_bytes() == (two / name).read_bytes(), name
    a, b = (json.loads((d / "ensemble_summary.json").read_text()) for d in (one, two))
    assert a["seeds"] == b["seeds"] == [4, 5, 6]
    assert _physics(a["figures"]) == _physics(b["figures"])
    assert (two / "ensemble_load_displacement.png").is_file()


def test_parts_follow_the_worlds_and_never_mix_varied_values(tmp_path):
    """Check that 10 worlds (5 seeds at two plate speeds) split for 3 workers into parts of at most 4
    keep the world order, put one plate speed in each part, and that each part's ensemble is its slice
    of the worlds."""
    cfg = _config(tmp_path, ["ensemble.count=5", 'ensemble.vary={ "plate.velocity" = [0.5, 0.25] }'])
    layout = ensemble_worlds(cfg)
    parts = split_worlds(cfg, 3)
    assert [k for _, members in parts for k in members] == list(range(10))
    assert len(parts) == 4 and max(len(m) for _, m in parts) == 4  # 4 + 1 | 4 + 1 worlds: ceil(10 / 3) per part
    for part_cfg, members in parts:
        assert ensemble_worlds(part_cfg) == [layout[k] for k in members]
        assert len({layout[k][1]["plate.velocity"] for k in members}) == 1


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--cluster"], "runs an ensemble"),
        (["--workers", "2"], "--workers sets the size of a local cluster"),
    ],
)
def test_cluster_mistakes_are_one_line(tmp_path, capsys, extra, message):
    """Refuse --cluster for a config without [ensemble], and --workers without --cluster, with one
    line naming the fix (exit 2)."""
    path = tmp_path / "crush.toml"
    path.write_text(CRUSH)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_cluster_joins_a_running_scheduler(tmp_path):
    """Check that --cluster ADDRESS runs the ensemble on the workers of a scheduler already running
    (here a local one of 2 workers) and gathers what the single-process ensemble writes."""
    distributed = pytest.importorskip("distributed")
    cfg = _config(tmp_path, ["ensemble.count=2", "simulation.seed=7"])
    gw.Ensemble(cfg, out_dir=tmp_path / "one").run()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        result = gw.run_cluster(cfg, tmp_path / "two", address=cluster.scheduler_address)
    assert result.summary["parts"] == 2
    for name in ("world_000/history.csv", "world_001/history.csv", "ensemble.csv"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name
