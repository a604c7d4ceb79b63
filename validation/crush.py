"""Single-sphere crushing against Hiramatsu & Oka (1966), sigma_t = 2.8 F / (pi d^2).

Uses the beam parameters that 'granwarp calibrate examples/crush_single.toml' found (4 cm sphere,
1 cm tets, concrete E = 30 GPa, nu = 0.2, sigma_t = 3 MPa) and runs, one orientation each unless
said: the calibrated case (load curve, energy budget), the plate at 2x and 0.5x the speed
(quasi-static check), twice the beam strength (target 6 MPa), a finer mesh (7.5 mm tets) and a
6 cm sphere at the same mesh size. Results are saved after every run.

Run: nice python validation/crush.py [case ...]   (cases: base fast slow strong fine large; all by default,
about 20 minutes on 2 CPU cores)
"""

import sys

import numpy as np
from common import IMAGES, RESULTS, log, save, setup

#: the most samples a load or energy curve keeps in crush.json (the peak and the energies at the
#: peak and at the stop are stored exactly beside it)
CURVE_POINTS = 250


def curve(values, step):
    """Every ``step``-th sample of ``values``, rounded to 4 significant digits: a curve for the plots."""
    return [float(f"{v:.4g}") for v in np.asarray(values)[::step]]


def main(cases):
    setup()
    import json

    import matplotlib.pyplot as plt

    from granwarp.calibration.strength import calibrate_config, crush_sphere, hiramatsu_oka_force
    from granwarp.config import load_config

    cfg = load_config(RESULTS.parent.parent / "examples" / "crush_single.toml")
    mat, report = calibrate_config(cfg, log=log)  # from the cache once 'granwarp calibrate' ran
    mat = {k: v for k, v in mat.items() if k != "calibrated"}
    st = report["strength"]
    path = RESULTS / "crush.json"
    out = json.loads(path.read_text()) if path.exists() else {}
    out["calibration"] = {"stiffness": report["stiffness"], "strength": st}
    strong = dict(mat, tensile_strength=6.0e6, shear_strength=18.0e6, beam_tensile_strength=2 * mat["beam_tensile_strength"], beam_shear_strength=2 * mat["beam_shear_strength"])
    plan = {
        "base": (mat, 0.04, 0.01, 0.25),
        "fast": (mat, 0.04, 0.01, 0.5),
        "slow": (mat, 0.04, 0.01, 0.125),
        "strong": (strong, 0.04, 0.01, 0.25),
        "fine": (mat, 0.04, 0.0075, 0.25),
        "large": (mat, 0.06, 0.01, 0.25),
    }
    for name in cases:
        m, d, h, v = plan[name]
        r = crush_sphere(m, d, h, seed=0, plate_speed=v, log=log)
        peak, step = int(np.argmax(r.force)), max(1, -(-len(r.force) // CURVE_POINTS))
        target = hiramatsu_oka_force(m["tensile_strength"], d)
        out[name] = {
            "diameter": d, "mesh_size": h, "plate_speed": v, "target_strength": m["tensile_strength"],
            "beam_tensile_strength": m["beam_tensile_strength"], "peak_force": r.peak_force, "target_force": target,
            "strength": r.strength, "peak_travel": r.peak_displacement, "broken_fraction": r.broken_fraction,
            "steps": r.steps, "dt": r.dt, "wall_seconds": r.wall_seconds, "stopped": r.stopped,
            "energy_at_peak": {k: float(e[peak]) for k, e in r.energy.items()},
            "energy_at_stop": {k: float(e[-1]) for k, e in r.energy.items()},
            "travel": curve(r.displacement, step), "force": curve(r.force, step),
        }
        if name == "base":  # the energy budget figure
            out[name]["energy"] = {k: curve(e, step) for k, e in r.energy.items()}
        log(f"{name}: peak {r.peak_force:.1f} N (Hiramatsu-Oka {target:.1f} N), sigma {r.strength / 1e6:.3f} MPa, {r.steps} steps, {r.wall_seconds:.0f} s")
        save("crush", out)
    plot(out, plt, IMAGES)


def plot(out, plt, images):
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in ("base", "fast", "slow", "strong", "fine", "large"):
        if name in out:
            c = out[name]
            ax.plot(np.asarray(c["travel"]) * 1e3, np.asarray(c["force"]) / 1e3, label=f"{name}: d {c['diameter'] * 100:g} cm, h {c['mesh_size'] * 1e3:g} mm, {c['plate_speed']:g} m/s")
            ax.axhline(c["target_force"] / 1e3, color=ax.lines[-1].get_color(), ls=":", lw=0.8)
    ax.set_xlabel("plate travel (mm)")
    ax.set_ylabel("plate load (kN)")
    ax.set_title("Sphere crushing; dotted: Hiramatsu-Oka force of the target strength")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(images / "crush.png", dpi=100)
    if "base" in out:
        c = out["base"]
        e = {k: np.asarray(v) for k, v in c["energy"].items()}
        x = np.asarray(c["travel"]) * 1e3
        fig, ax = plt.subplots(figsize=(6, 4))
        parts = [("kinetic", "kinetic"), ("beam_elastic", "beam elastic"), ("contact_elastic", "contact springs"),
                 ("broken", "broken beams"), ("damping", "local damping"), ("beam_damping", "beam dashpots"),
                 ("dashpot", "contact dashpots"), ("friction", "friction")]
        ax.stackplot(x, *[e[k] for k, _ in parts], labels=[label for _, label in parts], alpha=0.85)
        entered = e["plate_work"] + e["gravity"] + e["damping_reference"]
        ax.plot(x, entered, "k", label="platens' work (+ damping along the rig field)")
        ax.plot(x, -e["contact_nonconservative"], "k:", label="energy the contact law made")
        ax.set_xlabel("plate travel (mm)")
        ax.set_ylabel("energy (J)")
        ax.set_title(f"Energy budget of the calibrated crush (4 cm, 1 cm tets); balance {e['balance_error'][-1]:+.2%}", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
        fig.tight_layout()
        fig.savefig(images / "crush_energy.png", dpi=100)

if __name__ == "__main__":
    main(sys.argv[1:] or ["base", "fast", "strong", "fine", "large", "slow"])
