"""The reduced breakable crush the energy-budget and dt-convergence studies run.

Two 4 cm concrete spheres of 12 mm tets (129 blocks each) side by side in a box, settled, the
plate closing at 0.05 m/s to 2 mm (5% of the diameter) with mass scaling 100 and local damping 0.3:
validation/reduced_crush.toml (the tests' reduced crush) with breakable beams and a stop displacement
instead of a stop force. Runs go to validation/results/runs/NAME (ignored by git) and are reused when the config there
is the same.
"""

import json
from pathlib import Path

from common import RESULTS, log

#: the shared reduced crush, with breakable beams and a stop displacement instead of a stop force
BASE = Path(__file__).with_name("reduced_crush.toml").read_text()
assert "stop_force = 1000.0\n" in BASE
CONFIG = BASE.replace("stop_force = 1000.0\n", "")
STUDY = [
    'simulation.device="cpu"',
    "simulation.duration=1.0",
    "simulation.output_interval=1.0e-5",
    "material.unbreakable=false",
    "plate.stop_displacement=2.0e-3",
]


def run(name, overrides=()):
    """Run (or reuse) the reduced crush with ``overrides``; return (summary, history)."""
    import granwarp as gw
    from granwarp import config as config_mod

    folder = RESULTS / "runs" / name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "input.toml"
    path.write_text(CONFIG)
    cfg = gw.load_config(path, overrides=STUDY + list(overrides))
    text = config_mod.dumps(cfg)
    out = folder / "out"
    if (out / "summary.json").is_file() and (out / "config.toml").is_file() and (out / "config.toml").read_text() == text:
        log(f"{name}: reusing {out}")
        return json.loads((out / "summary.json").read_text()), gw.read_history(out / "history.csv")
    log(f"{name}: running ({' '.join(overrides) or 'defaults'})")
    summary = gw.Simulation(cfg, out_dir=out).run().summary
    log(f"{name}: {summary['steps']} steps of {summary['dt']:.4g} s, {summary['wall_seconds']:.0f} s, "
        f"{summary['broken_beams']} of {summary['beam_count']} beams broken")
    return summary, gw.read_history(out / "history.csv")


def window_mean(h, x, key, half):
    """Mean of ``key`` over the history rows whose plate displacement is within ``half`` (m) of ``x``."""
    d = h["plate_displacement"]
    sel = (d > x - half) & (d < x + half)
    return float(h[key][sel].mean())
