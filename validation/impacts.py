"""Chung & Ooi (2011) tests 3 and 4 with an unbreakable meshed sphere (4 cm, 1 cm tets) on a floor.

Test 3: rebound/arrival speed of the centre of mass against the input restitution 0.2..1.0 at
1 m/s, next to the contact law's own value (one flat-landing block) and its exact linear-law
reference. Test 4: oblique impact at vt/vn = 3 (gross sliding), vt' and w' against rigid-body
theory. Writes validation/results/impacts.json and docs/images/restitution.png.

Run: nice python validation/impacts.py   (about 5 minutes on 2 CPU cores)
"""

import sys

import numpy as np
from common import IMAGES, log, save, setup

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent.parent / "tests"))


def main():
    setup()
    import matplotlib.pyplot as plt
    from test_validation import linear_law_restitution

    from granwarp.validate import block_impact, floor_impact, sliding_prediction

    rows = []
    for e in (0.2, 0.4, 0.6, 0.8, 1.0):
        r = floor_impact(diameter=0.04, mesh_size=0.01, velocity=(0, 0, -1.0), restitution=e)
        blk, _ = block_impact(e, dt_safety=0.025)
        rows.append({"input": e, "sphere": r.restitution, "block": blk, "linear_law": linear_law_restitution(e), "contact_time": r.contact_time, "steps": r.steps})
        log(f"e = {e}: sphere {r.restitution:.4f}, block {blk:.4f}, linear law {linear_law_restitution(e):.4f}, contact {r.contact_time * 1e3:.3f} ms")
    mu, v = 0.3, (3.0, 0.0, -1.0)
    r = floor_impact(diameter=0.04, mesh_size=0.01, velocity=v, restitution=0.5, friction=mu)
    twin = floor_impact(diameter=0.04, mesh_size=0.01, velocity=v, restitution=0.5, friction=0.0)
    vt, w, axis = sliding_prediction(r, mu)
    e_meas = r.restitution
    oblique = {
        "friction": mu,
        "velocity_in": list(v),
        "restitution_measured": e_meas,
        "vt_out": float(r.velocity_out[0]),
        "vt_theory": vt,
        "w_out_axis": float(r.omega_out @ axis),
        "w_twin_axis": float(twin.omega_out @ axis),
        "w_friction": float((r.omega_out - twin.omega_out) @ axis),
        "w_theory": w,
        "w_solid_sphere": -2.5 * mu * (1 + e_meas) * 1.0 / r.radius,
        "radius": r.radius,
        "inertia_ratio": float(np.trace(r.inertia) / 3 / (0.4 * r.mass * r.radius**2)),
    }
    log(f"oblique: {oblique}")
    save("impacts", {"normal": rows, "oblique": oblique})

    fig, ax = plt.subplots(figsize=(5, 4))
    x = [row["input"] for row in rows]
    ax.plot([0, 1], [0, 1], "k:", label="e measured = e input")
    ax.plot(x, [row["linear_law"] for row in rows], "k-", lw=0.8, label="linear law, force-free exit (exact)")
    ax.plot(x, [row["block"] for row in rows], "s", label="one block, flat landing")
    ax.plot(x, [row["sphere"] for row in rows], "o", label="meshed sphere (4 cm, 1 cm tets)")
    ax.set_xlabel("input restitution")
    ax.set_ylabel("rebound / arrival speed")
    ax.set_title("Normal impact on a floor at 1 m/s (Chung & Ooi test 3)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(IMAGES / "restitution.png", dpi=100)


if __name__ == "__main__":
    main()
