"""Stiffness calibration: lattice E and nu against the beam Poisson parameter, the calibration of
concrete (E = 30 GPa, nu = 0.2) and its change with the specimen (cube of 6, 8, 12 mesh sizes).

Writes validation/results/stiffness.json and docs/images/stiffness.png.
Run: nice python validation/stiffness.py   (a few minutes on 2 CPU cores)
"""

import numpy as np
from common import IMAGES, log, save, setup


def main():
    setup()
    import matplotlib.pyplot as plt

    from granwarp.calibration.stiffness import calibrate_stiffness, compression_test, mesh_box

    h = 0.005
    mesh = mesh_box(8 * h, h)
    sweep = []
    for nub in (-0.9, -0.5, 0.0, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0):
        r = compression_test(mesh, 30.0e9, nub)
        sweep.append({"beam_poisson": nub, "young_ratio": r.young / 30.0e9, "poisson": r.poisson})
        log(f"beam_poisson {nub}: E/E_beam {r.young / 30e9:.4f}, nu {r.poisson:.4f}")
    before = compression_test(mesh, 30.0e9, 0.2)
    cases = []
    for cells in (6, 8, 12):
        cal = calibrate_stiffness(30.0e9, 0.2, h, side=cells * h, use_cache=False)
        check = compression_test(mesh_box(cells * h, h), cal["beam_young"], cal["beam_poisson"])
        cases.append({"cells": cells, "tets": cal["tets"], "beam_young": cal["beam_young"], "beam_poisson": cal["beam_poisson"], "young": check.young, "poisson": check.poisson, "solves": cal["solves"], "range": cal["poisson_range"]})
        log(f"cube {cells} h: {cases[-1]}")
    # the 8-cell calibration applied on the 12-cell cube: how much the specimen size matters
    c8 = cases[1]
    cross = compression_test(mesh_box(12 * h, h), c8["beam_young"], c8["beam_poisson"])
    save("stiffness", {"mesh_size": h, "sweep": sweep, "before": {"young": before.young, "poisson": before.poisson}, "calibrations": cases, "cross_8_on_12": {"young": cross.young, "poisson": cross.poisson}})

    fig, ax = plt.subplots(figsize=(5, 4))
    nub = [s["beam_poisson"] for s in sweep]
    ax.semilogx(np.add(nub, 1.0), [s["poisson"] for s in sweep], "o-", label="lattice nu")
    ax.semilogx(np.add(nub, 1.0), [s["young_ratio"] for s in sweep], "s-", label="lattice E / E_beam")
    ax.axhline(0.2, color="k", ls=":", lw=0.8)
    ax.set_xlabel("1 + beam_poisson  (= E_beam / 2 G_beam)")
    ax.set_title("Virtual compression of a cube of 8 mesh sizes")
    ax.legend()
    fig.tight_layout()
    fig.savefig(IMAGES / "stiffness.png", dpi=100)


if __name__ == "__main__":
    main()
