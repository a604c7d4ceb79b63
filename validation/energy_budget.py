"""Energy budget of the reduced breakable crush (validation/reduced_crush.py): the work of the plate
and gravity against kinetic, elastic (beams, contact springs) and dissipated energy (local damping,
beam dashpots, contact dashpots, friction, broken beams, the contact law's non-conservative part).

Prints the table at 20/40/60/80/100% of the plate travel, writes docs/images/energy_budget.png and
validation/results/energy_budget.json. Run: nice python validation/energy_budget.py (a few minutes
on one CPU core; validation/dt_convergence.py reuses its run).
"""

import numpy as np
from common import IMAGES, log, save, setup
from reduced_crush import run

CHANNELS = [
    ("kinetic_energy_inertial", "kinetic (inertial)"),
    ("beam_energy", "beam elastic"),
    ("energy_contact_elastic", "contact springs"),
    ("energy_broken", "broken beams"),
    ("energy_damping", "local damping"),
    ("energy_beam_damping", "beam dashpots"),
    ("energy_dashpot", "contact dashpots"),
    ("energy_friction", "friction"),
    ("energy_contact_nonconservative", "contact law, non-conservative"),
]
INPUTS = [("work_plate", "plate"), ("work_gravity", "gravity"), ("work_damping_reference", "damping along the rig field")]


def main():
    setup()
    import matplotlib.pyplot as plt

    s, h = run("dt")
    x = h["plate_displacement"]
    final = x[-1]
    rows = []
    for frac in (0.2, 0.4, 0.6, 0.8, 1.0):
        k = int(np.argmin(np.abs(x - frac * final)))
        rows.append({"fraction": frac, "displacement": float(x[k]), **{key: float(h[key][k]) for key, _ in CHANNELS + INPUTS},
                     "energy_balance_error": float(h["energy_balance_error"][k])})
    header = ["travel mm"] + [label for _, label in INPUTS] + [label for _, label in CHANNELS] + ["balance error"]
    print(" | ".join(header))
    for r in rows:
        cells = [f"{r['displacement'] * 1e3:.2f}"] + [f"{r[k] * 1e3:.3f}" for k, _ in INPUTS + CHANNELS] + [f"{r['energy_balance_error']:+.3%}"]
        print(" | ".join(cells))
    loaded = h["work_plate"] > 0.05 * h["work_plate"][-1]
    worst = float(np.max(np.abs(h["energy_balance_error"][loaded])))
    print(f"(energies in mJ) worst |balance error| once the plate put in 5% of its final work: {worst:.3%}; "
          f"{s['broken_beams']} of {s['beam_count']} beams broken, {s['steps']} steps of {s['dt']:.4g} s")
    save("energy_budget", {"rows": rows, "worst_balance_error": worst, "broken_beams": s["broken_beams"], "beam_count": s["beam_count"],
                           "steps": s["steps"], "dt": s["dt"], "wall_seconds": s["wall_seconds"]})

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    mm = x * 1e3
    positive = [(k, label) for k, label in CHANNELS if k != "energy_contact_nonconservative"]
    ax.stackplot(mm, *[h[k] * 1e3 for k, _ in positive], labels=[label for _, label in positive], alpha=0.85)
    entered = h["work_plate"] + h["work_gravity"] + h["work_damping_reference"]
    made = -h["energy_contact_nonconservative"]
    ax.plot(mm, entered * 1e3, "k", lw=1.5, label="work of plate + gravity + damping along the field")
    ax.plot(mm, (entered + made) * 1e3, "k--", lw=0.8, label="the same + energy the contact law made (the stack's target)")
    ax.plot(mm, made * 1e3, "k:", lw=1.0, label="energy the contact law made (- non-conservative part)")
    ax.set_ylabel("energy (mJ)")
    ax.set_title("Energy budget of the reduced breakable crush (2 grains, 12 mm tets)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    ax2.plot(mm, h["energy_balance_error"] * 100, color="C3")
    ax2.axhline(2.0, color="k", ls=":", lw=0.8)
    ax2.axhline(-2.0, color="k", ls=":", lw=0.8)
    ax2.set_ylim(-3, 3)
    ax2.set_ylabel("balance error (%)")
    ax2.set_xlabel("plate displacement (mm)")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(IMAGES / "energy_budget.png", dpi=100)
    log(f"wrote {IMAGES / 'energy_budget.png'}")


if __name__ == "__main__":
    main()
