"""Redraw the impact figures from validation/results/impacts.json (no simulation)."""

import json

import numpy as np
from common import IMAGES, RESULTS, setup


def main():
    setup()
    import matplotlib.pyplot as plt

    d = json.loads((RESULTS / "impacts.json").read_text())
    rows = d["normal"]
    fig, ax = plt.subplots(figsize=(5, 4))
    x = [r["input"] for r in rows]
    ax.plot([0, 1], [0, 1], "k:", label="e measured = e input")
    ax.plot(x, [r["linear_law"] for r in rows], "k-", lw=0.8, label="linear law, force-free exit (exact)")
    ax.plot(x, [r["block"] for r in rows], "s", label="one block, flat landing")
    ax.plot(x, [r["sphere"] for r in rows], "o", label="meshed sphere (4 cm, 1 cm tets)")
    ax.set_xlabel("input restitution")
    ax.set_ylabel("rebound / arrival speed")
    ax.set_title("Normal impact at 1 m/s (Chung & Ooi test 3)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(IMAGES / "restitution.png", dpi=100)

    o = d["oblique"]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    labels = ["vt' (m/s)", "-w' (10 rad/s)"]
    theory = [o["vt_theory"], -o["w_theory"] / 10]
    measured = [o["vt_out"], -o["w_friction"] / 10]
    pos = np.arange(2)
    ax.bar(pos - 0.2, theory, 0.4, label="rigid-body sliding theory")
    ax.bar(pos + 0.2, measured, 0.4, label="meshed sphere (spin: friction part)")
    ax.bar([1.6], [-o["w_out_axis"] / 10], 0.3, color="0.7", label="total spin (incl. facet lever)")
    ax.set_xticks(pos, labels)
    ax.set_title(f"Oblique impact, vt/vn = 3, mu = {o['friction']} (Chung & Ooi test 4)", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(IMAGES / "oblique.png", dpi=100)


if __name__ == "__main__":
    main()
