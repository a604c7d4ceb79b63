"""Bond softening (``material.fracture_energy``): the beams' kappa_f, and the lattice's direct tension.

1. kappa_f = 2 G_f E / (sigma_t^2 L) of the beams of a 4 cm sphere meshed at 5 and 10 mm, G_f =
   100 J/m^2, with the default material's own beam parameters (E = 30 GPa, sigma_t = 3 MPa) and with
   the shipped calibration of that mesh size (granwarp/calibrations.json).
2. Direct tension of a meshed cube (side 6 cm, 10 and 15 mm tets, default material, beams taking
   E and sigma_t directly): the blocks with a face on the bottom are held (infinite mass and
   inertia, zero velocity), those with a face on the top move up at ``PULL`` m/s, nothing else is
   constrained (no gravity, no contact: the cube only opens). The reaction on the top blocks over
   the section side^2 is the tensile stress; its peak is the lattice's direct tensile strength, with
   brittle bonds and with G_f = 100 J/m^2. The energy booked as energy_broken at the end, over the
   section, is the work of separation per unit section.

    python validation/bond_softening.py        # writes validation/results/bond_softening.json
"""

import json
import time
from pathlib import Path

import numpy as np
from common import RESULTS, log, save, setup

G_F = 100.0  # J/m^2
SIDE = 0.06  # m
PULL = 0.02  # m/s: the top's speed (the peak comes after about 20 wave transits of the cube)


def kappa_table():
    """kappa_f statistics of the 4 cm sphere's beams at 5 and 10 mm tets."""
    from granwarp.builder import Material, ModelBuilder
    from granwarp.mesh import mesh_sphere

    cal = json.loads((Path(__file__).resolve().parents[1] / "granwarp" / "calibrations.json").read_text())["entries"]
    out = {}
    for h in (0.005, 0.01):
        stiff = next(e["result"] for e in cal if e["kind"] == "stiffness" and e["params"]["mesh_size"] == h)
        strength = next(e["result"] for e in cal if e["kind"] == "strength" and e["params"]["mesh_size"] == h)
        mesh = mesh_sphere(0.04, h)
        rows = {}
        for name, extra in (
            ("material", {}),
            (
                "calibrated",
                {
                    "beam_young": 30.0e9 / stiff["young_ratio"],
                    "beam_poisson": stiff["beam_poisson"],
                    "beam_tensile_strength": strength["beam_tensile_strength"],
                    "beam_shear_strength": strength["beam_shear_strength"],
                },
            ),
        ):
            b = ModelBuilder(Material(fracture_energy=G_F, **extra), gravity=(0.0, 0.0, 0.0))
            b.add_grains(mesh.points, mesh.tets, np.zeros(len(mesh.tets), int))
            model = b.finalize("cpu")
            k = model.host["beam_softening_limit"]
            L = model.host["beam_rest_length"]
            rows[name] = {
                "beam_young": model.material.beam_modulus,
                "beam_tensile_strength": float(model.beam_tensile_strength.numpy()[0]),
                "kappa_f_mean": float(k.mean()),
                "kappa_f_median": float(np.median(k)),
                "kappa_f_min": float(k.min()),
                "kappa_f_max": float(k.max()),
            }
        out[f"{h:g}"] = {"tets": len(mesh.tets), "beams": len(L), "length_mean": float(L.mean()), **rows}
        log(f"mesh {h:g}: {out[f'{h:g}']}")
    return out


def direct_tension(mesh_size, fracture_energy, pull=PULL, max_opening=None, material=None):
    """Pull the cube apart; return the stress-opening curve and the peak (Pa), energies (J).
    ``material``: further :class:`granwarp.builder.Material` fields (the default material otherwise)."""
    from granwarp.builder import Material, ModelBuilder
    from granwarp.calibration.stiffness import mesh_box
    from granwarp.solver import Solver

    mesh = mesh_box(SIDE, mesh_size)
    b = ModelBuilder(Material(fracture_energy=fracture_energy, **(material or {})), gravity=(0.0, 0.0, 0.0))
    b.add_grains(mesh.points, mesh.tets, np.zeros(len(mesh.tets), int))
    model = b.finalize("cpu")
    z = mesh.points[mesh.tets][:, :, 2]
    tol = 1e-6 * SIDE
    bottom = np.count_nonzero(z < tol, axis=1) >= 3
    top = np.count_nonzero(z > SIDE - tol, axis=1) >= 3
    held = bottom | top
    inv_mass = model.block_inv_mass.numpy()
    inv_inertia = model.block_inv_inertia.numpy()
    inv_mass[held] = 0.0
    inv_inertia[held] = 0.0
    model.block_inv_mass.assign(inv_mass)
    model.block_inv_inertia.assign(inv_inertia)
    state, control = model.state(), model.control()
    v = np.zeros((model.block_count, 3), np.float32)
    v[top, 2] = pull
    state.block_velocity.assign(v)
    dt = 0.5 * model.dt_critical
    solver = Solver(model)
    softening = fracture_energy is not None
    if max_opening is None:
        max_opening = (5.0 * 2.0 * fracture_energy / model.material.tensile_strength) if softening else 1.0e-4
    every = 20
    opening, stress = [], []
    peak = 0.0
    start = time.time()
    step = 0
    while True:
        for _ in range(every):
            solver.step(state, state, control, None, dt)
        step += every
        f = state.block_force.numpy()[top, 2].astype(np.float64).sum()
        s = -f / SIDE**2
        opening.append(pull * step * dt)
        stress.append(s)
        peak = max(peak, s)
        if opening[-1] > max_opening or (peak > 0.0 and opening[-1] > 2e-6 and s < 0.02 * peak and not softening):
            break
        if softening and peak > 0.0 and s < 0.01 * peak and state.beam_intact.numpy().sum() < model.beam_count:
            break
    intact = state.beam_intact.numpy()
    i_peak = int(np.argmax(stress))
    out = {
        "mesh_size": mesh_size,
        "fracture_energy": fracture_energy,
        "tets": int(model.block_count),
        "beams": int(model.beam_count),
        "held_bottom": int(bottom.sum()),
        "held_top": int(top.sum()),
        "dt": dt,
        "steps": step,
        "wall_seconds": time.time() - start,
        "pull": pull,
        "peak_stress": float(peak),
        "opening_at_peak": float(opening[i_peak]),
        "broken_beams": int(model.beam_count - intact.sum()),
        "damaged_beams": int(np.count_nonzero((state.beam_damage.numpy() > 0.0) & (intact == 1))),
        "energy_broken": float(state.energy_broken.numpy()[0]),
        "energy_broken_per_section": float(state.energy_broken.numpy()[0]) / SIDE**2,
        "work_per_section": float(np.sum(0.5 * (np.add(stress[1:], stress[:-1])) * np.diff(opening))),
        "opening": opening[:: max(1, len(opening) // 400)],
        "stress": stress[:: max(1, len(stress) // 400)],
    }
    log(
        f"tension h={mesh_size:g} G_f={fracture_energy}: peak {peak / 1e6:.3f} MPa at {opening[i_peak] * 1e6:.2f} um, "
        f"{out['broken_beams']} broken, {out['energy_broken_per_section']:.1f} J/m^2 booked, {step} steps, {out['wall_seconds']:.0f} s"
    )
    return out


def main():
    setup()
    data = {"kappa_f": kappa_table(), "tension": []}
    for h in (0.015, 0.01):
        for gf in (None, G_F):
            data["tension"].append(direct_tension(h, gf))
            save("bond_softening", data)
    log(f"wrote {RESULTS / 'bond_softening.json'}")


if __name__ == "__main__":
    main()
