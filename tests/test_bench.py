"""Smoke test of the benchmark harness (benchmarks/bench.py): it runs and reports every figure."""

import importlib.util
import json
import math
from pathlib import Path

import pytest
from helpers import CRUSH

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench.py"


def _bench():
    spec = importlib.util.spec_from_file_location("granwarp_bench", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_writes_finite_positive_figures(tmp_path, capsys):
    """Run the harness on two coarse grains and check the JSON's figures are there, finite and positive."""
    out = tmp_path / "bench.json"
    rc = _bench().main(["--device", "cpu", "--grains", "2", "--mesh-size", "0.015", "--diameter", "0.04",
                        "--steps", "20", "--warmup", "20", "--json", str(out)])
    assert rc == 0
    r = json.loads(out.read_text())
    for key in ("block_count", "beam_count", "tet_steps_per_second", "ms_per_step", "bytes_per_block", "steps",
                "instrumented_ms_per_step"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    assert r["device"] == "cpu" and r["device_name"] and r["steps"] == 20
    assert r["mean_active_contacts"] >= 0
    stages = r["stage_ms"]
    for key in ("broad_phase", "narrow_phase", "beams", "wall_contact", "fragment_motion", "integration", "bookkeeping"):
        assert math.isfinite(stages[key]) and stages[key] >= 0, key
    assert stages["beams"] > 0 and stages["integration"] > 0 and stages["narrow_phase"] > 0 and stages["fragment_motion"] > 0
    assert stages["contact_forces"] is None  # fused into the common-plane kernel
    assert r["plate_force_start"] > 0  # the plate presses on the bed during the timing
    printed = capsys.readouterr().out
    assert "tet-steps per second" in printed and "block_count" in printed


@pytest.mark.parametrize("args, message", [
    (["--grains", "0"], "--grains must be at least 1"),
    (["--mesh-size", "0.05"], "must be smaller than --diameter"),
    (["--warmup", "soon"], "--warmup must be a whole number"),
    (["--device", "tpu:7"], "is not available here"),
])
def test_bench_refuses_bad_arguments(args, message, capsys):
    """Check that a bad argument exits with code 2 and one line naming it."""
    assert _bench().main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1]


def test_bench_resumes_a_crush_from_its_checkpoint(tmp_path, capsys):
    """Crush two coarse grains until beams break, then time steps from that run's checkpoint: the
    figures are there, the bed starts where the run ended (its broken beams and the plate load), and a
    folder without a checkpoint exits 2."""
    from granwarp.cli import main as cli_main

    cfg = tmp_path / "crush.toml"
    cfg.write_text(CRUSH)
    weak = ["material.unbreakable=false", "material.tensile_strength=1e5", "material.shear_strength=3e5",
            "plate.velocity=0.5", "plate.stop_force=1e6", "plate.stop_displacement=1.5e-3",
            # brittle bonds under the common plane: beams break within the travel, at its step (the bench reads any law)
            "material.fracture_energy=0", "material.contact_law=common_plane"]
    sets = [arg for s in weak for arg in ("--set", s)]
    assert cli_main(["run", str(cfg), "--out", str(tmp_path / "run"), "--quiet", *sets]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    capsys.readouterr()
    out = tmp_path / "bench.json"
    rc = _bench().main(["--device", "cpu", "--resume", str(tmp_path / "run"), "--steps", "10", "--json", str(out)])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["resumed_from"] == str(tmp_path / "run") and r["warmup"] == 0
    assert r["start_step"] == summary["steps"]
    assert r["block_count"] == summary["block_count"] and r["grains"] == 2
    assert r["broken_beams"] >= summary["broken_beams"] > 0
    assert r["plate_force_start"] > 0 and math.isfinite(r["tet_steps_per_second"]) and r["tet_steps_per_second"] > 0
    assert "from " in capsys.readouterr().out
    assert _bench().main(["--resume", str(tmp_path)]) == 2
    assert "holds no config.toml" in capsys.readouterr().err.strip().splitlines()[-1]



def test_bench_resumes_a_run_that_stopped_at_its_stop_force(tmp_path, capsys):
    """Crush two coarse grains until the plate load reaches a 200 N stop force, then time steps from
    that run's checkpoint: check that the stop is lifted, so every timed and instrumented step is taken
    from where the run stopped, with the plate still pressing."""
    from granwarp.cli import main as cli_main

    cfg = tmp_path / "crush.toml"
    cfg.write_text(CRUSH)
    weak = ["material.unbreakable=false", "material.tensile_strength=1e5", "material.shear_strength=3e5",
            "plate.velocity=0.5", "plate.stop_force=200", "plate.stop_displacement=1.5e-3"]
    sets = [arg for s in weak for arg in ("--set", s)]
    assert cli_main(["run", str(cfg), "--out", str(tmp_path / "run"), "--quiet", *sets]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stop_reason"] == "stop_force", summary["stop_reason"]
    capsys.readouterr()
    out = tmp_path / "bench.json"
    rc = _bench().main(["--device", "cpu", "--resume", str(tmp_path / "run"), "--steps", "10", "--json", str(out)])
    assert rc == 0, capsys.readouterr().err
    r = json.loads(out.read_text())
    assert r["start_step"] == summary["steps"] and r["steps"] == 10
    assert r["plate_force_start"] > 0 and r["tet_steps_per_second"] > 0
    assert r["plate_force_end"] != r["plate_force_start"]  # the bed moved on (a frozen one keeps its loads)


def test_bench_crushes_the_bed_to_the_strain_once_and_reuses_it(tmp_path, monkeypatch, capsys):
    """Run --crushed: check the bed is first crushed to the strain (the plate travelled strain times
    the bed's height, beams broke), the timing starts from there, and a second call reuses the cached
    run instead of crushing again; --crushed outside (0, 1) or with --resume exits 2."""
    monkeypatch.setenv("GRANWARP_CACHE", str(tmp_path / "cache"))
    args = ["--device", "cpu", "--grains", "2", "--mesh-size", "0.015", "--plate-velocity", "2", "--crushed", "0.01", "--steps", "10"]
    out = tmp_path / "bench.json"
    assert _bench().main(args + ["--json", str(out)]) == 0
    r = json.loads(out.read_text())
    folder = Path(r["resumed_from"])
    assert folder.parent == tmp_path / "cache" / "bench" and r["crushed_strain"] == 0.01
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["stop_reason"] == "stop_displacement" and summary["broken_beams"] > 0
    assert r["start_step"] == summary["steps"] > 0 and r["plate_force_start"] > 0
    capsys.readouterr()
    assert _bench().main(args) == 0
    assert "reusing the bed crushed to strain 0.01" in capsys.readouterr().err
    assert len(list((tmp_path / "cache" / "bench").iterdir())) == 1
    assert _bench().main(["--crushed", "1.5"]) == 2
    assert "--crushed must be a strain between 0 and 1" in capsys.readouterr().err.strip().splitlines()[-1]
    assert _bench().main(["--crushed", "0.1", "--resume", str(folder)]) == 2
    assert "give one" in capsys.readouterr().err.strip().splitlines()[-1]
