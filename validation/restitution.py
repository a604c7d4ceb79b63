"""Chung & Ooi (2011) test 3: rebound of an unbreakable meshed sphere against the input restitution.

A 4 cm sphere (1 cm and 1.2 cm tets, three random orientations each) arrives at 1 m/s on the
concrete floor (``kn = 0.1 E / h``), no gravity; rebound/arrival speed of its centre of mass and
of its contact point (``ImpactResult.contact_restitution``: a faceted sphere lands on a vertex off
the centre line, so part of the rebound goes into spin) for e_in = 0.2, 0.4, 0.6, 0.8, 1.0, next to one regular tet landing flat (the law on one block) and the
earlier law's sphere (the block-mass dashpot, from docs/validation.md). Then two
such spheres (1.2 cm tets) colliding head-on at 1 m/s relative, frictionless: restitution of the
normal relative velocity at the contact point, from the impulse and the spins (``--no-pairs`` skips).

Writes validation/results/restitution.json and docs/images/restitution.png; ``--plot`` redraws the
figure from the JSON. Run: nice python validation/restitution.py   (about 8 minutes on 2 CPU cores)
"""

import argparse
import json
import time

import numpy as np
from common import IMAGES, RESULTS, log, save, setup

INPUTS = (0.2, 0.4, 0.6, 0.8, 1.0)
MESHES = (0.01, 0.012)
SEEDS = (0, 1, 2)
PAIR_SEEDS = (1, 2, 3, 5)
PAIR_INPUTS = (0.2, 0.6, 1.0)
#: the earlier block-mass dashpot, 1 cm tets, seed 0, dt_safety 0.3 (docs/validation.md)
BEFORE = {0.2: 0.8512, 0.4: 0.8932, 0.6: 0.9235, 0.8: 0.9472, 1.0: 0.9666}
DT_SAFETY = 0.6  # the same rebound to 1e-4 as at the default 0.3 (1.2 cm tets, e = 0.2 .. 1)


def grain_pair(e, seed, diameter=0.04, mesh_size=0.012, speed=0.5, device="cpu"):
    """Two unbreakable spheres (random orientations from ``seed``) just apart along x, closing at
    ``2 speed`` m/s, frictionless, no gravity. Returns the contact-point restitution (normal relative
    velocity after / before, the normal and levers from the impulse and the angular impulses),
    the kinetic energy before and after (J) and the steps."""
    from granwarp.builder import Material, ModelBuilder, initial_block_velocities
    from granwarp.contacts import Contacts
    from granwarp.diagnostics import diagnostics
    from granwarp.mesh import instance_grains, mesh_sphere, quat_to_matrix, random_quaternions
    from granwarp.solver import Solver

    template = mesh_sphere(diameter, mesh_size)
    quats = random_quaternions(2, np.random.default_rng(seed))
    p0, t0, g0 = instance_grains(template, [[0, 0, 0], [0, 0, 0]], [1.0, 1.0], quats)
    reach_a = p0[t0[g0 == 0]].reshape(-1, 3)[:, 0].max()
    reach_b = p0[t0[g0 == 1]].reshape(-1, 3)[:, 0].min()
    shift = 0.5 * (reach_a - reach_b) + 1.0e-5
    points, tets, grain = instance_grains(template, [[-shift, 0, 0], [shift, 0, 0]], [1.0, 1.0], quats)
    b = ModelBuilder(Material(unbreakable=True, restitution=e, friction=0.0), gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, tets, grain, velocity=[[speed, 0, 0], [-speed, 0, 0]])
    model = b.finalize(device)
    dt = 0.3 * model.dt_critical
    state, control, solver = model.state(), model.control(), Solver(model)
    state.set_velocities(model, *initial_block_velocities(model))
    contacts = Contacts(model)
    contacts.build(state)
    g = model.host["block_grain"]
    h = model.host

    def motion(k):
        sel = g == k
        m = h["block_mass"][sel]
        x = h["block_rest_position"][sel] + state.block_displacement.numpy()[sel]
        v = state.block_velocity.numpy()[sel].astype(float)
        R = quat_to_matrix(state.block_orientation.numpy()[sel].astype(float))
        Ib = np.einsum("nij,njk,nlk->nil", R, h["block_inertia"][sel], R)
        w = state.block_angular_velocity.numpy()[sel]
        M = m.sum()
        X = (m[:, None] * x).sum(0) / M
        V = (m[:, None] * v).sum(0) / M
        r = x - X
        L = (m[:, None] * np.cross(r, v - V)).sum(0) + np.einsum("nij,nj->i", Ib, w)
        eye = np.eye(3)
        inertia = Ib.sum(0) + np.einsum("n,nij->ij", m, np.einsum("ni,ni->n", r, r)[:, None, None] * eye - r[:, :, None] * r[:, None, :])
        return M, V, L, inertia

    a0, b0 = motion(0), motion(1)
    k0 = diagnostics(model, state)["kinetic_energy"]
    steps, touched, quiet = 0, False, 0
    while not (touched and quiet > 200):
        for _ in range(25):
            solver.step(state, state, control, contacts, dt)
        steps += 25
        contacts.build(state)
        if contacts.read_stats()[0] > 0:
            touched, quiet = True, 0
        elif touched:
            quiet += 1
        if steps > 400_000:
            raise RuntimeError("the grains did not part in 4e5 steps")
    a1, b1 = motion(0), motion(1)
    k1 = diagnostics(model, state)["kinetic_energy"]
    J = b1[0] * (b1[1] - b0[1])
    jn = np.linalg.norm(J)
    n = J / jn
    lever_b = (b1[2] - b0[2]) / jn  # rho_b x n
    lever_a = -(a1[2] - a0[2]) / jn
    wa = np.linalg.solve(a1[3], a1[2])
    wb = np.linalg.solve(b1[3], b1[2])
    vn0 = (b0[1] - a0[1]) @ n
    vn1 = (b1[1] - a1[1]) @ n + wb @ lever_b - wa @ lever_a
    return {"e_contact": float(-vn1 / vn0), "kinetic_before": float(k0), "kinetic_after": float(k1), "steps": steps, "blocks": model.block_count}


def plot(data):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot([0, 1], [0, 1], "k:", lw=1, label="measured = input")
    x = list(INPUTS)
    ax.plot(x, [BEFORE[e] for e in x], "x--", color="0.5", label="before: block-mass dashpot (1 cm tets)")
    ax.plot(x, [r["block"] for r in data["normal"]], "s", mfc="none", label="one block, flat landing")
    for k, (mesh, marker) in enumerate(zip(MESHES, "o^")):
        for key, fill, what in (("sphere", "none", "centre"), ("contact_point", None, "contact point")):
            values = np.array([[r[key][f"{mesh}"][str(s)] for s in SEEDS] for r in data["normal"]])
            shift = (0.008 if key == "contact_point" else -0.008) + 0.004 * k
            ax.errorbar(np.array(x) + shift, values.mean(1), yerr=[values.mean(1) - values.min(1), values.max(1) - values.mean(1)],
                        fmt=marker, mfc=fill, color=f"C{1 + k}", capsize=2, ms=5,
                        label=f"sphere {mesh * 1e3:.0f} mm tets, {what} ({len(SEEDS)} orientations)")
    if data.get("pairs"):
        ep = np.array([[p["e_contact"] for p in row["seeds"]] for row in data["pairs"]])
        ax.plot([row["input"] for row in data["pairs"]], ep.mean(1), "D", mfc="none", color="C4", label="two spheres head-on, contact point (mean of 4 orientations)")
    ax.set_xlabel("input restitution")
    ax.set_ylabel("rebound / arrival speed")
    ax.set_title("Normal impact at 1 m/s, 4 cm sphere (Chung & Ooi test 3)", fontsize=10)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1)
    ax.set_xlim(0.1, 1.05)
    ax.set_ylim(0.0, 1.05)
    fig.savefig(IMAGES / "restitution.png", dpi=100, bbox_inches="tight")
    log(f"wrote {IMAGES / 'restitution.png'}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", action="store_true", help="redraw the figure from the JSON only")
    parser.add_argument("--no-pairs", action="store_true", help="skip the two-grain collisions")
    args = parser.parse_args(argv)
    setup()
    if args.plot:
        plot(json.loads((RESULTS / "restitution.json").read_text()))
        return 0
    from granwarp.validate import block_impact, floor_impact

    rows = []
    for e in INPUTS:
        blk, _ = block_impact(e, dt_safety=0.025)
        row = {"input": e, "block": blk, "sphere": {}, "contact_point": {}, "contact_time": {}}
        for mesh in MESHES:
            row["sphere"][f"{mesh}"], row["contact_point"][f"{mesh}"], row["contact_time"][f"{mesh}"] = {}, {}, {}
            for seed in SEEDS:
                t0 = time.time()
                r = floor_impact(diameter=0.04, mesh_size=mesh, velocity=(0, 0, -1.0), restitution=e, seed=seed, dt_safety=DT_SAFETY)
                row["sphere"][f"{mesh}"][str(seed)] = r.restitution
                row["contact_point"][f"{mesh}"][str(seed)] = r.contact_restitution
                row["contact_time"][f"{mesh}"][str(seed)] = r.contact_time
                log(f"e = {e}: {mesh * 1e3:.0f} mm seed {seed}: centre {r.restitution:.4f}, contact point {r.contact_restitution:.4f} "
                    f"({r.steps} steps, {time.time() - t0:.0f} s)")
        rows.append(row)
    pairs = []
    if not args.no_pairs:
        for e in PAIR_INPUTS:
            seeds = []
            for seed in PAIR_SEEDS:
                t0 = time.time()
                p = grain_pair(e, seed)
                p["seed"] = seed
                seeds.append(p)
                log(f"pair e = {e} seed {seed}: {p['e_contact']:.4f} ({p['steps']} steps, {time.time() - t0:.0f} s)")
            pairs.append({"input": e, "seeds": seeds})
    data = {"dt_safety": DT_SAFETY, "normal": rows, "pairs": pairs, "before": BEFORE}
    save("restitution", data)

    for key, what in (("sphere", "centre of mass"), ("contact_point", "contact point")):
        print(f"\n{what}:")
        head = "| input e | one block | " + " | ".join(f"sphere {m * 1e3:.0f} mm, seeds {', '.join(map(str, SEEDS))}" for m in MESHES) + " | before (1 cm, centre) |"
        print(head)
        print("|" + "---|" * (head.count("|") - 1))
        for r in rows:
            cells = [" / ".join(f"{r[key][f'{m}'][str(s)]:.4f}" for s in SEEDS) for m in MESHES]
            print(f"| {r['input']} | {r['block']:.4f} | " + " | ".join(cells) + f" | {BEFORE[r['input']]:.4f} |")
    if pairs:
        print()
        print("| input e | two spheres, contact-point restitution, seeds " + ", ".join(map(str, PAIR_SEEDS)) + " |")
        print("|---|---|")
        for row in pairs:
            print(f"| {row['input']} | " + " / ".join(f"{p['e_contact']:.4f}" for p in row["seeds"]) + " |")
    plot(data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
