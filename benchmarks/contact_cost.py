"""Cost of the block-block contact stages against block count (broad phase build, contact step).

A bed of unbreakable-until-now spheres in a cubic array (touching neighbours), with a fraction of
the beams broken so that fragments exist inside the grains. Prints one table:

    python benchmarks/contact_cost.py --device cpu --grains 1 8 64 --broken 0.3
"""

import argparse
import time

import numpy as np
import warp as wp


def bed(n_grains, diameter, mesh_size, seed=0):
    from granwarp.mesh import instance_grains, mesh_sphere, random_quaternions

    side = int(np.ceil(n_grains ** (1 / 3)))
    idx = np.array([(i, j, k) for i in range(side) for j in range(side) for k in range(side)][:n_grains], float)
    centers = (idx + 0.5) * diameter * 0.98  # slightly pressed together: contacts between grains
    quats = random_quaternions(n_grains, np.random.default_rng(seed))
    template = mesh_sphere(diameter, mesh_size)
    return instance_grains(template, centers, np.ones(n_grains), quats)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--grains", type=int, nargs="+", default=[1, 8, 64])
    ap.add_argument("--diameter", type=float, default=0.02)
    ap.add_argument("--mesh-size", type=float, default=0.0025)
    ap.add_argument("--broken", type=float, default=0.3, help="fraction of beams broken at random")
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()
    wp.config.quiet = True
    if hasattr(wp, "LOG_ERROR"):
        wp.config.log_level = wp.LOG_ERROR
    from granwarp.builder import Material, ModelBuilder
    from granwarp.contacts import Contacts
    from granwarp.solver import Solver

    rows = []
    for g in args.grains:
        points, tets, grain = bed(g, args.diameter, args.mesh_size)
        b = ModelBuilder(Material(), gravity=(0, 0, 0))
        b.spectrum_grains = [0]
        b.add_grains(points, tets, grain)
        model = b.finalize(args.device)
        state = model.state()
        rng = np.random.default_rng(1)
        state.beam_intact.assign((rng.random(model.beam_count) > args.broken).astype(np.int32))
        contacts = Contacts(model)
        solver = Solver(model)
        contacts.build(state)  # warm-up (compiles, grows the slots)
        wp.synchronize_device(model.device)
        t0 = time.perf_counter()
        reps = 3
        for _ in range(reps):
            total = contacts.build(state)
        wp.synchronize_device(model.device)
        build_ms = (time.perf_counter() - t0) / reps * 1e3
        solver.fragments.update(model, state, contacts.broad.block_fragment)
        contacts.collide_and_apply(model, state, state, 1e-8, solver.fragments, solver.sums)
        wp.synchronize_device(model.device)
        t0 = time.perf_counter()
        for _ in range(args.steps):
            contacts.collide_and_apply(model, state, state, 1e-8, solver.fragments, solver.sums)
        wp.synchronize_device(model.device)
        step_ms = (time.perf_counter() - t0) / args.steps * 1e3
        active, _ = contacts.read_stats()
        rows.append((model.block_count, total, active, contacts.broad.max_candidates, build_ms, step_ms))
    print(f"device {args.device}, {args.broken:.0%} of the beams broken, mesh {args.mesh_size * 1e3:g} mm in {args.diameter * 1e3:g} mm grains")
    print(f"{'blocks':>9} {'candidates':>11} {'contacts':>9} {'K':>4} {'build ms':>9} {'contact ms/step':>16} {'us/block/step':>14}")
    for n, c, a, k, bms, sms in rows:
        print(f"{n:>9} {c:>11} {a:>9} {k:>4} {bms:>9.2f} {sms:>16.3f} {sms * 1e3 / n:>14.3f}")


if __name__ == "__main__":
    main()
