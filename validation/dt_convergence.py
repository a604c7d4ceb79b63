"""Time-step convergence of the reduced breakable crush (validation/reduced_crush.py): the same run at
the automatic step dt and at dt / 2 (explicit ``simulation.dt``), plate force against plate
displacement, compared at 20/40/60/80% of the travel as means over a window of +-5% of the travel
(the breakage makes the curve a saw-tooth). Criterion: a change of less than 2% at each point.
A third run at 0.999 dt (a perturbation, not a refinement) tells how far two runs part by the
breakage's sensitivity alone.

Prints the table, writes docs/images/dt_convergence.png and validation/results/dt_convergence.json.
Run: nice python validation/dt_convergence.py (about 18 minutes on one CPU core; the dt run is the
one validation/energy_budget.py uses, run once for both).
"""

import numpy as np
from common import IMAGES, log, save, setup
from reduced_crush import run, window_mean

FRACTIONS = (0.2, 0.4, 0.6, 0.8)
TOLERANCE = 0.02


def main():
    setup()
    import matplotlib.pyplot as plt

    s1, h1 = run("dt")
    s2, h2 = run("dt_half", [f"simulation.dt={s1['dt'] / 2!r}"])
    s3, h3 = run("dt_perturbed", [f"simulation.dt={s1['dt'] * 0.999!r}"])
    final = min(h["plate_displacement"][-1] for h in (h1, h2, h3))
    half = 0.05 * final
    rows = []
    print("fraction | travel mm | F(dt) N | F(dt/2) N | change | F(0.999 dt) N | change | base+side(dt) N | base+side(dt/2) N")
    for frac in FRACTIONS:
        x = frac * final
        f1, f2 = window_mean(h1, x, "plate_force", half), window_mean(h2, x, "plate_force", half)
        b1 = window_mean(h1, x, "base_force", half) + window_mean(h1, x, "side_force", half)
        b2 = window_mean(h2, x, "base_force", half) + window_mean(h2, x, "side_force", half)
        f3 = window_mean(h3, x, "plate_force", half)
        change = (f2 - f1) / f1
        rows.append({"fraction": frac, "displacement": x, "force_dt": f1, "force_half": f2, "change": change, "support_dt": b1, "support_half": b2,
                     "force_perturbed": f3, "change_perturbed": (f3 - f1) / f1})
        print(f"{frac:.0%} | {x * 1e3:.2f} | {f1:.1f} | {f2:.1f} | {change:+.2%} | {f3:.1f} | {(f3 - f1) / f1:+.2%} | {b1:.1f} | {b2:.1f}")
    worst = max(abs(r["change"]) for r in rows)
    worst_perturbed = max(abs(r["change_perturbed"]) for r in rows)
    # where the two runs part: the first breakage and the peak
    first = []
    for h in (h1, h2, h3):
        k = int(np.argmax(h["broken_beams"] > 0))
        first.append(float(h["plate_displacement"][k]))
    peak = [float(h["plate_force"].max()) for h in (h1, h2, h3)]
    pre = 0.8 * min(first)  # before any beam breaks the runs should agree closely
    early = [window_mean(h, pre, "plate_force", 0.1 * pre) for h in (h1, h2)]
    print(f"worst change {worst:.2%} (criterion {TOLERANCE:.0%}: {'pass' if worst < TOLERANCE else 'FAIL'}); "
          f"0.999 dt against dt: worst {worst_perturbed:.2%}")
    print(f"before breakage ({pre * 1e3:.3f} mm): {early[0]:.2f} N vs {early[1]:.2f} N ({early[1] / early[0] - 1:+.3%})")
    print(f"first beam broken at {first[0] * 1e3:.3f} / {first[1] * 1e3:.3f} / {first[2] * 1e3:.3f} mm (dt, dt/2, 0.999 dt); "
          f"peak {peak[0]:.1f} / {peak[1]:.1f} / {peak[2]:.1f} N; broken beams at the end {s1['broken_beams']} / "
          f"{s2['broken_beams']} / {s3['broken_beams']} of {s1['beam_count']}")
    print(f"energy balance error at the end {s1['energy_balance_error']:+.3%} (dt) / {s2['energy_balance_error']:+.3%} (dt/2)")
    save("dt_convergence", {
        "dt": s1["dt"], "rows": rows, "worst_change": worst, "worst_change_perturbed": worst_perturbed, "tolerance": TOLERANCE,
        "pass": bool(worst < TOLERANCE),
        "pre_breakage": {"displacement": pre, "force_dt": early[0], "force_half": early[1]},
        "first_break": first, "peak": peak, "broken_beams": [s1["broken_beams"], s2["broken_beams"]],
        "balance_error": [s1["energy_balance_error"], s2["energy_balance_error"], s3["energy_balance_error"]],
        "broken_beams_perturbed": s3["broken_beams"],
        "steps": [s1["steps"], s2["steps"], s3["steps"]], "wall_seconds": [s1["wall_seconds"], s2["wall_seconds"], s3["wall_seconds"]],
    })

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for h, label, c in ((h1, f"dt = {s1['dt']:.3g} s", "C0"), (h2, f"dt / 2 = {s2['dt']:.3g} s", "C1"),
                        (h3, "0.999 dt (a perturbation)", "C2")):
        ax.plot(h["plate_displacement"] * 1e3, h["plate_force"], color=c, lw=0.8, alpha=0.8, label=label, ls=":" if c == "C2" else "-")
    for r in rows:
        ax.axvspan((r["displacement"] - half) * 1e3, (r["displacement"] + half) * 1e3, color="0.85", zorder=0)
        ax.plot([r["displacement"] * 1e3] * 2, [r["force_dt"], r["force_half"]], "k_", ms=12)
        ax.annotate(f"{r['change']:+.1%}", (r["displacement"] * 1e3, max(r["force_dt"], r["force_half"])), textcoords="offset points",
                    xytext=(0, 6), ha="center", fontsize=8)
    ax.set_xlabel("plate displacement (mm)")
    ax.set_ylabel("plate force (N)")
    ax.set_title("Reduced breakable crush at dt, dt/2 and 0.999 dt (grey: averaging windows, bars: dt and dt/2 means)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(IMAGES / "dt_convergence.png", dpi=100)
    log(f"wrote {IMAGES / 'dt_convergence.png'}")


if __name__ == "__main__":
    main()
