"""Rate study of crush12: the plate load at 20/40/60/80% of the final displacement for runs at
different plate speeds (histories in validation/data/crush12/), the change from the faster run of
each pair against the 10% criterion, and the picture docs/images/crush12_rate.png.

The load "at" a displacement is the mean of the history rows within +-0.5 mm of it (5 rows at
0.5 m/s, 10 at 0.25 m/s with ``output_interval = 4e-4 s``); the final displacement is the smaller
of the runs' displacements at 50 kN. Usage: python validation/crush12_rate.py [--old | --h10 | --ensemble | --ensemble-h10]
(default: one seed per speed with 18.84 MPa beams; ``--old``: uncalibrated 3 MPa beams and damping
of the absolute velocity; ``--h10``: the same rig at a 10 mm mesh on the CPU; ``--ensemble-h10``:
that rig with three or four orientation seeds per speed and with a plate ramp, the criterion on the
seed means and the plate work, beside the seed spread of a single run; ``--ensemble``: the example
with the shipped beams on an H100, five seeds at 0.5 and 0.25 m/s and two at 0.125 m/s, the change
by band width, the same run made twice, and docs/images/crush12_rate_5mm.png). The ensemble tables
also give the band mean, the mean plate force over +-10% of the final displacement about each point
(the plate work over the band divided by its width), which averages over the saw-tooth of single
grains splitting, and one standard error of each change from the seed scatter.)"""

import itertools
import sys
from pathlib import Path

import numpy as np

import granwarp as gw

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "validation" / "data" / "crush12"
#: the example with 18.84 MPa beams (5% stronger than the shipped 17.92 MPa), H100, seed 1
RUNS = {
    "S = 100, v = 0.5 m/s": "history_h5_v0.5_S100_seed1_beam18.84MPa.csv",
    "S = 100, v = 0.25 m/s": "history_h5_v0.25_S100_seed1_beam18.84MPa.csv",
}
#: uncalibrated 3 MPa beams, local damping of the absolute velocity
RUNS_OLD = {
    "S = 100, v = 0.5 m/s": "history_h5_v0.5_S100_seed1_uncalibrated.csv",
    "S = 100, v = 0.25 m/s": "history_h5_v0.25_S100_seed1_uncalibrated.csv",
    "S = 1e4, v = 0.05 m/s": "history_h5_v0.05_S1e4_seed1_uncalibrated.csv",
}
#: the same rig at a 10 mm mesh (3,072 tets, 10 mm calibrated beams) on the CPU
RUNS_H10 = {
    "10 mm, S = 100, v = 0.5 m/s": "history_h10_v0.5_S100_seed1.csv",
    "10 mm, S = 100, v = 0.25 m/s": "history_h10_v0.25_S100_seed1.csv",
}
#: the 10 mm rig with four orientation seeds per speed (to 18 mm, but the 0.5 m/s seed-1 run, which
#: went to 50 kN) and three at 0.125 m/s (to 8.2 mm, the 10-30% band)
ENSEMBLE_H10 = {
    "v = 0.5 m/s": [f"history_h10_v0.5_S100_seed{s}.csv" for s in (1, 2, 3, 4)],
    "v = 0.25 m/s": [f"history_h10_v0.25_S100_seed{s}.csv" for s in (1, 2, 3, 4)],
    "v = 0.125 m/s": [f"history_h10_v0.125_S100_seed{s}.csv" for s in (1, 2, 3)],
}
#: the same with the plate speed ramped up over 4 ms (seeds 1-2 at 0.5 m/s, seed 1 at 0.25 m/s;
#: stopped at 10.6 mm)
RAMP_H10 = {
    "ramp, v = 0.5 m/s": ["history_h10_v0.5_S100_seed1_ramp4ms.csv", "history_h10_v0.5_S100_seed2_ramp4ms.csv"],
    "ramp, v = 0.25 m/s": ["history_h10_v0.25_S100_seed1_ramp4ms.csv"],
}
#: the example with the shipped beams (17.92 MPa) on an H100: orientation seeds 1-5 at 0.5 and
#: 0.25 m/s, one run each (0.5 m/s seed 1 to 50 kN, seed 2 to 17.5 mm, the rest to 17.2 mm), seeds
#: 1-2 at 0.125 m/s (to 8.2 mm)
ENSEMBLE_5MM = {
    "v = 0.5 m/s": [f"history_h5_v0.5_S100_seed{s}.csv" for s in (1, 2, 3, 4, 5)],
    "v = 0.25 m/s": [f"history_h5_v0.25_S100_seed{s}.csv" for s in (1, 2, 3, 4, 5)],
    "v = 0.125 m/s": [f"history_h5_v0.125_S100_seed{s}.csv" for s in (1, 2)],
}
#: the same run twice (same code, config and seed, 0.25 m/s, H100): a repeat stopped at 12.7 and
#: 13.9 mm, and the ensemble's run. They part because the GPU's float32 atomic sums added in a varying order (before the fixed-point sums).
REPEATS_5MM = {f"seed {s}": (f"history_h5_v0.25_S100_seed{s}_repeat.csv", f"history_h5_v0.25_S100_seed{s}.csv") for s in (1, 2)}
FRACTIONS = (0.2, 0.4, 0.6, 0.8)
BAND = 0.1  # the band mean at a fraction f is the mean plate force over (f - BAND, f + BAND) x final
STOP_FORCE = 50.0e3  # N, the example's plate.stop_force
TOLERANCE = 0.10  # the criterion: halving the speed changes the load by less than 10%


def window_mean(h, x, key, half=0.5e-3):
    """Mean of ``key`` over the rows with plate displacement within ``half`` (m) of ``x``."""
    d = h["plate_displacement"]
    sel = (d > x - half) & (d < x + half)
    return float(h[key][sel].mean())


def band_mean(h, lo, hi):
    """Mean plate force (N) over plate displacements ``lo``..``hi`` (m): the plate work done over the
    band (the run's own energy account, integrated every step) divided by its width."""
    d, w = h["plate_displacement"], h["work_plate"]
    return float((np.interp(hi, d, w) - np.interp(lo, d, w)) / (hi - lo))


def band_means(histories, lo, hi):
    """:func:`band_mean` over ``lo``..``hi`` (m) of each history that reaches ``hi``."""
    return [band_mean(h, lo, hi) for h in histories if h["plate_displacement"][-1] >= hi]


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


def change_error(a, b):
    """One standard error (a fraction) of the relative change of mean(b) from mean(a), from
    first-order propagation of the two seed means' standard errors (each std / sqrt(n), n - 1 in the
    std), treating the two sets as independent (they share orientation seeds, and the per-seed loads
    correlate weakly across speeds, so this errs on the large side); None when either side has fewer
    than two seeds."""
    if len(a) < 2 or len(b) < 2:
        return None
    ma, mb = np.mean(a), np.mean(b)
    ra, rb = np.std(a, ddof=1) / np.sqrt(len(a)) / ma, np.std(b, ddof=1) / np.sqrt(len(b)) / mb
    return float(mb / ma * np.hypot(ra, rb))


def _pm(a, b):
    """`` +- e`` (percent) for :func:`change_error`, or empty when it has none."""
    e = change_error(a, b)
    return "" if e is None else f" +- {e:.1%}"


def ensemble_table(groups, final=None):
    """Per-seed plate loads at 20/40/60% of the final displacement, two ways: the point load (kN, mean
    of the rows within +-0.5 mm) and the band mean (kN, :func:`band_mean` over +-10% of the final
    displacement: 10-30, 30-50, 50-70%), and the plate work (J, up to the point). Then the seed
    means per speed, the change of each slower speed's means from the next faster one's, and the
    seed-to-seed spread at each speed (largest over smallest, the noise floor of a single run). Runs
    that stopped before a point (or its band) are left out of its means (``n`` says how many are
    in). ``final`` (m): default :func:`final_displacement` of these runs. Returns ``(final,
    {fraction: {pair: (change of the mean point load, change of the mean band load)}})``."""
    hist = {k: [gw.read_history(DATA / f) for f in files] for k, files in groups.items()}
    if final is None:
        final = final_displacement(h for hs in hist.values() for h in hs)
    print(f"final displacement: {final * 1e3:.1f} mm")
    names = list(hist)
    change = {}
    for frac in FRACTIONS[:3]:
        x, lo, hi = frac * final, (frac - BAND) * final, (frac + BAND) * final
        print(f"{frac:.0%} ({x * 1e3:.1f} mm; band {lo * 1e3:.1f}-{hi * 1e3:.1f} mm):")
        means, samples = {}, {}
        for k, hs in hist.items():
            ok = [h for h in hs if h["plate_displacement"][-1] >= x + 0.5e-3]
            if not ok:
                print(f"  {k}: no run reached this point")
                continue
            loads = [window_mean(h, x, "plate_force") for h in ok]
            work = [float(np.interp(x, h["plate_displacement"], h["work_plate"])) for h in ok]
            bands = band_means(ok, lo, hi)
            m_band = float(np.mean(bands)) if bands else None
            means[k] = (float(np.mean(loads)), float(np.mean(work)), m_band)
            samples[k] = (loads, bands)
            seed = f", seed spread {max(loads) / min(loads) - 1.0:.0%}" if len(loads) > 1 else ""
            band_text = (" band " + " ".join(f"{b / 1e3:.2f}" for b in bands) + f" kN (mean {m_band / 1e3:.2f}, n = {len(bands)}"
                         + (f", spread {max(bands) / min(bands) - 1.0:.0%}" if len(bands) > 1 else "") + ");") if bands else " band: not reached;"
            print(f"  {k}: point " + " ".join(f"{f / 1e3:.2f}" for f in loads) + f" kN (mean {means[k][0] / 1e3:.2f}, n = {len(ok)}{seed});"
                  + band_text + " plate work " + " ".join(f"{w:.1f}" for w in work) + f" J (mean {means[k][1]:.1f})")
        change[frac] = {}
        for a, b in itertools.pairwise(names):
            if a not in means or b not in means:
                continue
            (fa, wa, ba), (fb, wb, bb) = means[a], means[b]
            c_band = bb / ba - 1.0 if ba is not None and bb is not None else None
            change[frac][(a, b)] = (fb / fa - 1.0, c_band)
            se_point, se_band = (_pm(samples[a][i], samples[b][i]) for i in (0, 1))
            band_text = (f"band {c_band:+.1%}{se_band} ({'pass' if abs(c_band) < TOLERANCE else 'FAIL'})"
                         if c_band is not None else "band: not reached")
            print(f"  {b} against {a}: point {fb / fa - 1.0:+.1%}{se_point} ({'pass' if abs(fb / fa - 1.0) < TOLERANCE else 'FAIL'}), "
                  f"{band_text}, plate work {wb / wa - 1.0:+.1%}")
    return final, change


def window_table(groups, final, halves=(0.1, 0.075, 0.05, 0.025)):
    """Print the change of the seed-mean band load between the first two speeds of ``groups`` at
    20/40/60% of ``final`` (m) for bands of half-width ``halves`` (fractions of ``final``; 0.1 is
    :data:`BAND`): how much the verdict depends on the width of the band, with one standard error."""
    hist = [[gw.read_history(DATA / f) for f in files] for files in list(groups.values())[:2]]
    names = list(groups)[:2]
    print(f"\n{names[1]} against {names[0]}, band mean by half-width of the band:")
    for half in halves:
        cells = []
        for frac in FRACTIONS[:3]:
            lo, hi = (frac - half) * final, (frac + half) * final
            a, b = (band_means(hs, lo, hi) for hs in hist)
            cells.append(f"{frac:.0%}: {np.mean(b) / np.mean(a) - 1.0:+.1%}{_pm(a, b)}" if a and b else f"{frac:.0%}: not reached")
        print(f"  +-{half:.1%} of the final ({half * final * 1e3:.1f} mm): " + "; ".join(cells))


def repeat_table(pairs, final):
    """Print the point load and band mean of the same run made twice (``pairs``: name -> two history
    files) at 20/40/60% of ``final`` (m), where both runs reach: the part of the seed spread that is
    not the orientations but the chaotic growth of round-off."""
    print("\nthe same run twice (same seed, code and config):")
    for name, files in pairs.items():
        a, b = (gw.read_history(DATA / f) for f in files)
        end = min(a["plate_displacement"][-1], b["plate_displacement"][-1])
        cells = []
        for frac in FRACTIONS[:3]:
            x, lo, hi = frac * final, (frac - BAND) * final, (frac + BAND) * final
            if end < hi:
                cells.append(f"{frac:.0%}: not reached (the runs end at {end * 1e3:.1f} mm)")
                continue
            pa, pb = window_mean(a, x, "plate_force"), window_mean(b, x, "plate_force")
            ba, bb = band_mean(a, lo, hi), band_mean(b, lo, hi)
            cells.append(f"{frac:.0%}: point {pa / 1e3:.2f} / {pb / 1e3:.2f} kN ({pb / pa - 1.0:+.1%}), "
                         f"band {ba / 1e3:.2f} / {bb / 1e3:.2f} kN ({bb / ba - 1.0:+.1%})")
        print(f"  {name}: " + "; ".join(cells))


def _finish(fig, ax, ylabel, title, name):
    """Label, grid and legend the load axes and save the figure as docs/images/``name``."""
    ax.set_xlabel("plate displacement (mm)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "images" / name, dpi=110)


def main(argv=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args = sys.argv[1:] if argv is None else argv
    if "--ensemble" in args:
        final, _ = ensemble_table(ENSEMBLE_5MM)
        window_table(ENSEMBLE_5MM, final)
        repeat_table(REPEATS_5MM, final)
        print("\nthe pair with 18.84 MPa beams (one seed per speed):")
        ensemble_table({k: [f] for k, f in RUNS.items()})
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        grid = np.linspace(0.0, final, 600)
        for k, (name, files) in enumerate(ENSEMBLE_5MM.items()):
            hs = [gw.read_history(DATA / f) for f in files]
            for h in hs:
                ax.plot(h["plate_displacement"] * 1e3, h["plate_force"] * 1e-3, color=f"C{k}", lw=0.5, alpha=0.35)
            reach = min(h["plate_displacement"][-1] for h in hs)
            g = grid[grid <= reach]
            mean = np.mean([np.interp(g, h["plate_displacement"], h["plate_force"]) for h in hs], axis=0)
            ax.plot(g * 1e3, mean * 1e-3, color=f"C{k}", lw=1.8, label=f"{name}: mean of {len(hs)} seeds (thin: each seed)")
        for frac in FRACTIONS[:3]:
            ax.axvspan((frac - BAND) * final * 1e3, (frac + BAND) * final * 1e3, color=("0.93", "0.86")[int(frac * 10) // 2 % 2], lw=0)
            ax.axvline(frac * final * 1e3, color="0.5", lw=0.6, ls=":")
        ax.set_xlim(0.0, final * 1e3)
        _finish(fig, ax, "plate force (kN)", "crush12, 17.92 MPa beams: seeds at three plate speeds (bands of the band means shaded)",
                "crush12_rate_5mm.png")
        return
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
    _finish(fig, ax, "force (kN)", "crush12 (calibrated beams): load against plate travel at two plate speeds", "crush12_rate.png")


if __name__ == "__main__":
    main()
