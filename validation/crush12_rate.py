"""Rate study of crush12: the plate load at 20/40/60/80% of the final displacement for runs at
different plate speeds (histories in docs/data/crush12/), the change from the faster run of each
pair against the issue's 10% criterion, and the picture docs/images/crush12_rate.png.

The load "at" a displacement is the mean of the history rows within +-0.5 mm of it (5 rows at
0.5 m/s, 10 at 0.25 m/s with ``output_interval = 4e-4 s``); the final displacement is the smaller
of the runs' displacements at 50 kN. Usage: python validation/crush12_rate.py [--old | --h10 | --ensemble-h10]
(``--old``: the session-2 runs with uncalibrated 3 MPa beams and absolute damping; ``--h10``: the
same rig at a 10 mm mesh on the CPU; ``--ensemble-h10``: that rig with two or three orientation
seeds per speed and with a plate ramp, the criterion on the seed means and the plate work, beside
the seed spread of a single run)."""

import sys
from pathlib import Path

import numpy as np

import granwarp as gw

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "crush12"
#: calibrated beams, damping about the compression field (the example as it is), H100, session 4
RUNS = {
    "S = 100, v = 0.5 m/s": "history_cal_v0.5_S100.csv",
    "S = 100, v = 0.25 m/s": "history_cal_v0.25_S100.csv",
}
#: session 2: uncalibrated 3 MPa beams, damping of the absolute velocity
RUNS_OLD = {
    "S = 100, v = 0.5 m/s": "history_v0.5_S100.csv",
    "S = 100, v = 0.25 m/s": "history_v0.25_S100.csv",
    "S = 1e4, v = 0.05 m/s": "history_v0.05_S1e4.csv",
}
#: the same rig at a 10 mm mesh (3,072 tets, 10 mm calibrated beams) on the CPU, session 4
RUNS_H10 = {
    "10 mm, S = 100, v = 0.5 m/s": "history_cal_h10_v0.5_S100.csv",
    "10 mm, S = 100, v = 0.25 m/s": "history_cal_h10_v0.25_S100.csv",
}
#: the 10 mm rig with two or three orientation seeds per speed (session 5; the seed-2 runs stop at
#: 16.5 mm, the seed-3 runs at 5.6 mm: they count at 20% only)
ENSEMBLE_H10 = {
    "v = 0.5 m/s": ["history_cal_h10_v0.5_S100.csv", "history_cal_h10_v0.5_S100_s2.csv", "history_cal_h10_v0.5_S100_s3.csv"],
    "v = 0.25 m/s": ["history_cal_h10_v0.25_S100.csv", "history_cal_h10_v0.25_S100_s2.csv", "history_cal_h10_v0.25_S100_s3.csv"],
}
#: the same with the plate speed ramped up over 4 ms (session 5; stopped at 10.6 mm)
RAMP_H10 = {
    "ramp, v = 0.5 m/s": ["history_cal_h10_ramp4ms_v0.5_S100.csv", "history_cal_h10_ramp4ms_v0.5_S100_s2.csv"],
    "ramp, v = 0.25 m/s": ["history_cal_h10_ramp4ms_v0.25_S100.csv", "history_cal_h10_ramp4ms_v0.25_S100_s2.csv"],
}
FRACTIONS = (0.2, 0.4, 0.6, 0.8)
STOP_FORCE = 50.0e3  # N, the example's plate.stop_force
TOLERANCE = 0.10  # the criterion: halving the speed changes the load by less than 10%


def window_mean(h, x, key, half=0.5e-3):
    """Mean of ``key`` over the rows with plate displacement within ``half`` (m) of ``x``."""
    d = h["plate_displacement"]
    sel = (d > x - half) & (d < x + half)
    return float(h[key][sel].mean())


def final_displacement(histories):
    """The final displacement (m): the smallest of the runs that reached 50 kN (a run stopped earlier
    still counts where its history reaches)."""
    done = [h["plate_displacement"][-1] for h in histories if h["plate_force"][-1] >= 0.99 * STOP_FORCE]
    if not done:
        raise SystemExit("no run reached 50 kN: no final displacement to take the fractions of")
    return min(done)


def table(runs):
    """Print the loads and return ``{fraction: relative change of the second run from the first}``."""
    hist = {k: gw.read_history(DATA / f) for k, f in runs.items()}
    final = final_displacement(hist.values())
    print(f"final displacement (smallest of the runs that reached 50 kN): {final * 1e3:.1f} mm")
    print("fraction  displacement_mm  " + "  ".join(f"[{k}] plate_kN support_kN" for k in hist) + "  change")
    names = list(hist)
    change = {}
    for frac in FRACTIONS:
        x = frac * final
        if any(h["plate_displacement"][-1] < x + 0.5e-3 for h in hist.values()):
            print(f"{frac:8.0%}  {x * 1e3:15.1f}  (a run stopped before this point)")
            continue
        cells, plate = [], []
        for h in hist.values():
            support = window_mean(h, x, "base_force") + window_mean(h, x, "side_force")
            plate.append(window_mean(h, x, "plate_force"))
            cells.append(f"{plate[-1] / 1e3:8.2f} {support / 1e3:8.2f}")
        change[frac] = plate[1] / plate[0] - 1.0
        verdict = "pass" if frac > 0.6 or abs(change[frac]) < TOLERANCE else "FAIL"
        if frac > 0.6:
            verdict = "(not in the criterion)"
        print(f"{frac:8.0%}  {x * 1e3:15.1f}  " + "  ".join(cells) + f"  {change[frac]:+.1%} {verdict}")
    print("displacement at 50 kN: " + ", ".join(
        f"{k}: {h['plate_displacement'][-1] * 1e3:.1f} mm" if h["plate_force"][-1] >= 0.99 * STOP_FORCE
        else f"{k}: not reached (history ends at {h['plate_displacement'][-1] * 1e3:.1f} mm)" for k, h in hist.items()))
    if all(f in change for f in FRACTIONS[:3]):
        print(f"criterion ({names[1]} against {names[0]}, 20/40/60%, |change| < {TOLERANCE:.0%}): "
              + ("passes" if all(abs(change[f]) < TOLERANCE for f in FRACTIONS[:3]) else "fails"))
    return hist, change


def ensemble_table(groups, final=None):
    """Per-seed plate loads (kN, mean over +-0.5 mm) and plate work (J, up to the point) at 20/40/60%
    of the final displacement, the seed means per speed, the change of the slower speed's mean from
    the faster one's, and the seed-to-seed spread at each speed (largest over smallest load, the
    noise floor of a single run). Runs that stopped before a point are left out of its means (``n``
    says how many are in). ``final`` (m): default :func:`final_displacement` of these runs.
    Returns ``(final, {fraction: change of the mean loads})``."""
    hist = {k: [gw.read_history(DATA / f) for f in files if (DATA / f).exists()] for k, files in groups.items()}
    if final is None:
        final = final_displacement(h for hs in hist.values() for h in hs)
    print(f"final displacement: {final * 1e3:.1f} mm")
    names = list(hist)
    change = {}
    for frac in FRACTIONS[:3]:
        x = frac * final
        print(f"{frac:.0%} ({x * 1e3:.1f} mm):")
        means = {}
        for k, hs in hist.items():
            ok = [h for h in hs if h["plate_displacement"][-1] >= x + 0.5e-3]
            loads = [window_mean(h, x, "plate_force") for h in ok]
            work = [float(np.interp(x, h["plate_displacement"], h["work_plate"])) for h in ok]
            if not ok:
                print(f"  {k}: no run reached this point")
                continue
            means[k] = (float(np.mean(loads)), float(np.mean(work)))
            seed = f", seed spread {max(loads) / min(loads) - 1.0:.0%}" if len(loads) > 1 else ""
            print(f"  {k}: load " + " ".join(f"{f / 1e3:.2f}" for f in loads) + f" kN (mean {means[k][0] / 1e3:.2f}, n = {len(ok)}{seed}); "
                  f"plate work " + " ".join(f"{w:.1f}" for w in work) + f" J (mean {means[k][1]:.1f})")
        if len(means) == 2:
            (fa, wa), (fb, wb) = means[names[0]], means[names[1]]
            change[frac] = fb / fa - 1.0
            print(f"  {names[1]} against {names[0]}: load {change[frac]:+.1%} ({'pass' if abs(change[frac]) < TOLERANCE else 'FAIL'}), plate work {wb / wa - 1.0:+.1%}")
    return final, change


def main(argv=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args = sys.argv[1:] if argv is None else argv
    if "--ensemble-h10" in args:
        final, _ = ensemble_table(ENSEMBLE_H10)
        print("\nwith plate.ramp_time = 4 ms (runs stopped at 10.6 mm; the final displacement of the runs above):")
        ensemble_table(RAMP_H10, final=final)
        return
    if "--old" in args or "--h10" in args:
        table(RUNS_OLD if "--old" in args else RUNS_H10)
        return
    hist, _ = table(RUNS)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, (name, h) in enumerate(hist.items()):
        ax.plot(h["plate_displacement"] * 1e3, h["plate_force"] * 1e-3, color=f"C{k}", lw=1.2, label=f"plate, {name}")
        ax.plot(h["plate_displacement"] * 1e3, (h["base_force"] + h["side_force"]) * 1e-3, color=f"C{k}", lw=0.8, ls="--",
                label=f"base + side walls, {name}")
    final = min(h["plate_displacement"][-1] for h in hist.values())
    for frac in FRACTIONS[:3]:
        ax.axvline(frac * final * 1e3, color="0.6", lw=0.6, ls=":")
    ax.set_xlabel("plate displacement (mm)")
    ax.set_ylabel("force (kN)")
    ax.set_title("crush12 (calibrated beams): load against plate travel at two plate speeds")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "images" / "crush12_rate.png", dpi=110)


if __name__ == "__main__":
    main()
