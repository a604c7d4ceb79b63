"""Rate study of crush12: the plate load at 20/40/60/80% of the final displacement for runs at
different plate speeds and mass scalings (histories in docs/data/crush12/), and the picture
docs/images/crush12_rate.png. Usage: python validation/crush12_rate.py"""

from pathlib import Path

import numpy as np

import granwarp as gw

ROOT = Path(__file__).resolve().parents[1]
RUNS = {
    "S = 100, v = 0.5 m/s": "history_v0.5_S100.csv",
    "S = 100, v = 0.25 m/s": "history_v0.25_S100.csv",
    "S = 1e4, v = 0.05 m/s": "history_v0.05_S1e4.csv",
}


def window_mean(h, x, key, half=0.5e-3):
    """Mean of ``key`` over the rows with plate displacement within ``half`` (m) of ``x``."""
    d = h["plate_displacement"]
    sel = (d > x - half) & (d < x + half)
    return float(h[key][sel].mean())


def main():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = {k: gw.read_history(ROOT / "docs" / "data" / "crush12" / f) for k, f in RUNS.items()}
    final = min(h["plate_displacement"][-1] for h in hist.values())
    print("fraction  displacement_mm  " + "  ".join(f"[{k}] plate_kN support_kN" for k in hist))
    for frac in (0.2, 0.4, 0.6, 0.8):
        x = frac * final
        cells = []
        for h in hist.values():
            support = window_mean(h, x, "base_force") + window_mean(h, x, "side_force")
            cells.append(f"{window_mean(h, x, 'plate_force') / 1e3:8.2f} {support / 1e3:8.2f}")
        print(f"{frac:8.0%}  {x * 1e3:15.1f}  " + "  ".join(cells))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, (name, h) in enumerate(hist.items()):
        ax.plot(h["plate_displacement"] * 1e3, h["plate_force"] * 1e-3, color=f"C{k}", lw=1.2, label=f"plate, {name}")
        ax.plot(h["plate_displacement"] * 1e3, (h["base_force"] + h["side_force"]) * 1e-3, color=f"C{k}", lw=0.8, ls="--",
                label=f"base + side walls, {name}")
    ax.set_xlabel("plate displacement (mm)")
    ax.set_ylabel("force (kN)")
    ax.set_title("crush12: load against plate travel at three loading rates")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "images" / "crush12_rate.png", dpi=110)


if __name__ == "__main__":
    main()
