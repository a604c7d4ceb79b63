"""Chung & Ooi (2011) test 4: oblique impact of an unbreakable meshed sphere in gross sliding.

A 4 cm sphere arrives at (vt, 0, -1) m/s on a floor of friction 0.3 with restitution 0.5; for
vt / vn > 3.5 mu (1 + e) = 1.58 the contact slides throughout and rigid-body impulse theory gives
``vt' = vt - mu (1 + e) vn`` and the spin of the friction impulse ``w' = mu m (1 + e) vn R / I``
(``R w' = 2.5 mu (1 + e) vn`` for a solid sphere). Both at the *input* e (the rebound is the input
now), with the mesh's own inertia about the rolling axis and the lever R (the centre's height at
first contact). A frictionless twin of the same orientation gives the spin of the facet lever of
the normal force, which is subtracted. vt / vn = 2, 3, 4, 6 at 1.2 cm tets, 3 at 1 cm.

Writes validation/results/oblique.json and docs/images/oblique.png (``--plot`` redraws from the JSON).
Run: nice python validation/oblique.py   (about 3 minutes on 2 CPU cores)
"""

import argparse
import json
import time

import numpy as np
from common import IMAGES, RESULTS, log, save, setup

E, MU = 0.5, 0.3
CASES = [(0.012, 2.0), (0.012, 3.0), (0.012, 4.0), (0.012, 6.0), (0.01, 3.0)]
DT_SAFETY = 0.6


def plot(rows):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4))
    ratio = np.linspace(1.5, 6.5, 50)
    axes[0].plot(ratio, ratio - MU * (1 + E), "k-", lw=1, label="vt - mu (1 + e) vn")
    axes[1].axhline(2.5 * MU * (1 + E), color="k", lw=1, label="2.5 mu (1 + e) vn (solid sphere)")
    for mesh, marker in ((0.012, "o"), (0.01, "^")):
        sel = [r for r in rows if r["mesh_size"] == mesh]
        axes[0].plot([r["vt_in"] for r in sel], [r["vt_out"] for r in sel], marker, mfc="none", label=f"{mesh * 1e3:.0f} mm tets")
        # R w' of the friction part, scaled to a solid sphere's inertia
        axes[1].plot([r["vt_in"] for r in sel], [-r["w_friction"] * r["radius"] * r["inertia_ratio"] for r in sel], marker, mfc="none",
                     label=f"{mesh * 1e3:.0f} mm tets, x I / (0.4 m R^2)")
        axes[1].plot([r["vt_in"] for r in sel], [-r["w_out"] * r["radius"] for r in sel], marker, color="0.6", ms=4,
                     label=f"{mesh * 1e3:.0f} mm tets, raw R w'")
    axes[0].set_xlabel("vt / vn")
    axes[0].set_ylabel("vt' (m/s)")
    axes[1].set_xlabel("vt / vn")
    axes[1].set_ylabel("-R w' (m/s)")
    axes[1].set_ylim(0.8, 1.3)
    for ax in axes:
        ax.legend(fontsize=7)
    fig.suptitle("Oblique impact in gross sliding, mu = 0.3, e = 0.5 (Chung & Ooi test 4)", fontsize=10)
    fig.tight_layout()
    fig.savefig(IMAGES / "oblique.png", dpi=100)
    log(f"wrote {IMAGES / 'oblique.png'}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", action="store_true", help="redraw the figure from the JSON only")
    args = parser.parse_args(argv)
    setup()
    if args.plot:
        plot(json.loads((RESULTS / "oblique.json").read_text())["cases"])
        return 0
    from granwarp.validate import floor_impact, sliding_prediction

    rows = []
    for mesh, vt in CASES:
        t0 = time.time()
        v = (vt, 0.0, -1.0)
        r = floor_impact(diameter=0.04, mesh_size=mesh, velocity=v, restitution=E, friction=MU, dt_safety=DT_SAFETY)
        twin = floor_impact(diameter=0.04, mesh_size=mesh, velocity=v, restitution=E, friction=0.0, dt_safety=DT_SAFETY)
        vt_meas_e, w_meas_e, axis = sliding_prediction(r, MU)
        inertia = float(axis @ r.inertia @ axis)
        row = {
            "mesh_size": mesh,
            "vt_in": vt,
            "restitution": r.restitution,
            "restitution_twin": twin.restitution,
            "vt_out": float(r.velocity_out[0]),
            "vt_theory": vt - MU * (1 + E) * 1.0,
            "vt_theory_measured_e": vt_meas_e,
            "w_out": float(r.omega_out @ axis),
            "w_twin": float(twin.omega_out @ axis),
            "w_friction": float((r.omega_out - twin.omega_out) @ axis),
            "w_theory": -MU * r.mass * (1 + E) * 1.0 * r.radius / inertia,
            "w_theory_measured_e": w_meas_e,
            "w_solid_sphere": -2.5 * MU * (1 + E) * 1.0 / r.radius,
            "radius": r.radius,
            "inertia_ratio": inertia / (0.4 * r.mass * r.radius**2),
        }
        rows.append(row)
        log(f"{mesh * 1e3:.0f} mm, vt/vn = {vt}: e {r.restitution:.4f}, vt' {row['vt_out']:.4f} (theory {row['vt_theory']:.4f}), "
            f"w friction {row['w_friction']:.2f} (theory {row['w_theory']:.2f}) rad/s, twin {row['w_twin']:+.2f} ({time.time() - t0:.0f} s)")
    save("oblique", {"friction": MU, "restitution": E, "dt_safety": DT_SAFETY, "cases": rows})
    print("| tets | vt/vn | e measured (twin) | vt' | vt - mu (1+e) vn | w' friction part | mu m (1+e) vn R / I | facet spin (twin) | R w' x I/(0.4 m R^2) | 2.5 mu (1+e) vn |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['mesh_size'] * 1e3:.0f} mm | {r['vt_in']:.0f} | {r['restitution']:.4f} ({r['restitution_twin']:.4f}) | {r['vt_out']:.4f} | "
              f"{r['vt_theory']:.4f} | {r['w_friction']:.2f} | {r['w_theory']:.2f} | {r['w_twin']:+.2f} | "
              f"{-r['w_friction'] * r['radius'] * r['inertia_ratio']:.4f} | {2.5 * MU * (1 + E):.4f} |")
    plot(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
