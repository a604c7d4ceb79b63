"""Sphere crushing at several mesh sizes with one set of material parameters (no calibration per mesh).

A 4 cm concrete sphere (E = 30 GPa, nu = 0.2, sigma_t = 3 MPa, tau = 9 MPa, G_f = 100 J/m^2) under
the overlap-volume contact law with its lattice-tied stiffness, the elastic lattice of the 1 cm
stiffness calibration (E_beam = E / 0.5178, beam Poisson 0.1439: the lattice's Young's modulus and
Poisson ratio are mesh-independent to a few percent), bonds taking the material's strengths, is
crushed by the rig of ``granwarp.calibration.strength.crush_sphere`` (platens closing at 0.25 m/s,
local damping 0.5, ``dt_safety`` 0.6), which runs past load drops until the largest fragment holds
less than 75% of the grain (``split_fraction``). Each job is ``MESH:SEED:BOND_FRICTION[:MOMENT_FACTOR]``
(m, int, -, -; the moment factor 1 unless given);
the peak load is compared with Hiramatsu-Oka's 5386 N.

    python validation/crush_mesh.py --device cuda:0 0.0075:0:0.7 0.005:0:0.7 0.0035:0:0.7
    python validation/crush_mesh.py --device cuda:0 --budget 450 --results $OUT/crush_mesh.json 0.005:1:0.7:0.3 ...
    python validation/crush_mesh.py --device cuda:0 --worlds 0.0035:0:0.7:0.3 0.0035:1:0.7:0.3 0.0035:2:0.7:0.3  # one model
    (about 1, 2 and 6 minutes per job on one GPU; 14 minutes, 2 hours and 6 hours on one CPU core)

Writes validation/results/crush_mesh.json (one entry per job, appended, with the load curve).
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from common import RESULTS, log, setup

MATERIAL = {
    "young": 30.0e9,
    "poisson": 0.2,
    "tensile_strength": 3.0e6,
    "shear_strength": 9.0e6,
    "fracture_energy": 100.0,
    "contact_law": "overlap_volume",
    "beam_young": 30.0e9 / 0.5177708565718023,
    "beam_poisson": 0.14390146171134802,
}
DIAMETER = 0.04


def main():
    setup()
    import warp as wp

    from granwarp.calibration.strength import crush_spheres, hiramatsu_oka_force

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("jobs", nargs="+", help="MESH:SEED:BOND_FRICTION[:MOMENT_FACTOR], e.g. 0.0075:0:0.1:0")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--budget", type=float, default=float("inf"), help="start no job after this many seconds")
    parser.add_argument("--results", type=Path, default=RESULTS / "crush_mesh.json", help="the JSON file the runs are appended to")
    parser.add_argument("--worlds", action="store_true",
                        help="crush the jobs that differ only in the seed together, as the worlds of one model (at the smallest of their steps)")
    args = parser.parse_args()
    path = args.results
    rows = json.loads(path.read_text())["runs"] if path.exists() else []
    target = hiramatsu_oka_force(MATERIAL["tensile_strength"], DIAMETER)
    start = time.time()
    groups = {}
    for job in args.jobs:
        mesh, seed, friction, *rest = job.split(":")
        key = (float(mesh), float(friction), float(rest[0]) if rest else 1.0)
        groups.setdefault(key if args.worlds else (key, job), []).append(int(seed))
    for key, seeds in groups.items():
        mesh, friction, beta = key if args.worlds else key[0]
        if time.time() - start > args.budget:
            log(f"budget spent: mesh {mesh}, mu {friction}, beta {beta}, seeds {seeds} not run")
            continue
        material = dict(MATERIAL, bond_friction=friction, bond_moment_factor=beta)
        t = time.time()
        results = crush_spheres(material, DIAMETER, mesh, seeds, device=args.device, dt_safety=0.6, split_fraction=0.75)
        device = args.device if args.device == "cpu" else f"{args.device} ({wp.get_device(args.device).name})"
        for seed, r in zip(seeds, results):
            k = np.linspace(0, len(r.force) - 1, min(len(r.force), 200)).astype(int)
            row = {
                "mesh_size": mesh, "seed": seed, "bond_friction": friction, "bond_moment_factor": beta, "device": device,
                "worlds": len(seeds), "dt": r.dt,
                "peak_force": r.peak_force, "hiramatsu_oka_ratio": r.peak_force / target, "travel_at_peak_mm": r.peak_displacement * 1e3,
                "stopped": r.stopped, "broken_fraction": r.broken_fraction, "steps": r.steps, "wall_seconds": time.time() - t,
                "balance_error_range": [float(np.nanmin(r.energy["balance_error"])), float(np.nanmax(r.energy["balance_error"]))],
                "travel_mm": [round(float(x) * 1e3, 4) for x in r.displacement[k]], "force": [round(float(x), 1) for x in r.force[k]],
            }
            rows.append(row)
            log(f"{mesh}:{seed}:{friction}:{beta}: peak {r.peak_force:.0f} N = {r.peak_force / target:.3f} of Hiramatsu-Oka at "
                f"{r.peak_displacement * 1e3:.2f} mm, {r.stopped}, {time.time() - t:.0f} s")
        path.write_text(json.dumps({"material": MATERIAL, "diameter": DIAMETER, "hiramatsu_oka_force": target, "runs": rows}, indent=1))


if __name__ == "__main__":
    main()
