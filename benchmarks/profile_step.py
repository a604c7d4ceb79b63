"""Per-kernel time of a running simulation (synchronizing after every launch), and the cost of a
contact rebuild. Usage: python benchmarks/profile_step.py CONFIG [--device D] [--warm N] [--steps N] [--set k=v ...]
"""

import argparse
import collections
import time

import warp as wp

wp.config.quiet = True


def main():
    p = argparse.ArgumentParser()
    p.add_argument("config")
    p.add_argument("--device", default="cpu")
    p.add_argument("--warm", type=int, default=2000)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--set", action="append", default=[])
    a = p.parse_args()
    import granwarp as gw

    cfg = gw.load_config(a.config, overrides=a.set + [f'simulation.device="{a.device}"'])
    sim = gw.Simulation(cfg)
    sim.advance(a.warm)
    wp.synchronize()
    t = time.perf_counter()
    sim.advance(a.steps)
    wp.synchronize()
    chunked = (time.perf_counter() - t) / a.steps
    t = time.perf_counter()
    sim._steps(a.steps)
    wp.synchronize()
    plain = (time.perf_counter() - t) / a.steps
    t = time.perf_counter()
    for _ in range(5):
        sim.contacts.build(sim.state)
    wp.synchronize()
    build = (time.perf_counter() - t) / 5
    stats = collections.defaultdict(float)
    counts = collections.Counter()
    orig = wp.launch

    def timed(kernel, *args, **kw):
        wp.synchronize()
        t0 = time.perf_counter()
        r = orig(kernel, *args, **kw)
        wp.synchronize()
        stats[kernel.key] += time.perf_counter() - t0
        counts[kernel.key] += 1
        return r

    wp.launch = timed
    use_graph = sim._use_graph
    sim._use_graph = False
    n = min(a.steps, 200)
    sim._steps(n)
    sim._use_graph = use_graph
    wp.launch = orig
    m = sim.model
    k = sim.contacts.broad.max_candidates if sim.contacts else 0
    active, _ = sim.contacts.read_stats() if sim.contacts else (0, 0)
    print(f"device {m.device} blocks {m.block_count} beams {m.beam_count} K {k} active contacts {active}")
    print(f"advance (chunked, graphs={use_graph}): {chunked * 1e3:.3f} ms/step; plain steps: {plain * 1e3:.3f} ms/step; "
          f"contact build {build * 1e3:.1f} ms")
    for key, v in sorted(stats.items(), key=lambda x: -x[1]):
        print(f"  {key:36s} {v / n * 1e3:8.3f} ms/step ({counts[key] // n} launches/step)")


if __name__ == "__main__":
    main()
