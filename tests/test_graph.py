"""CUDA graph replay of the step: a captured run follows the uncaptured one (cuda devices only)."""

import textwrap

import numpy as np
import pytest
from helpers import DEVICES

import granwarp as gw

SCENE = """
[simulation]
duration = 1.0e-4
gravity = [0.0, 0.0, -9.81]
[material]
unbreakable = true
[grains]
diameter = 0.04
mesh_size = 0.012
centers = [[0.0, 0.0, 0.0201], [0.0, 0.0, 0.0610]]
velocity = [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]
[[walls]]
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
[output]
frames = 0
"""


@pytest.mark.parametrize("device", [d for d in DEVICES if d.startswith("cuda")] or [pytest.param("cuda:0", marks=pytest.mark.skip(reason="no CUDA device"))])
def test_captured_steps_follow_uncaptured(tmp_path, device):
    """Check that 640 steps replayed from captured graphs (with contact rebuilds between chunks) match
    the same steps launched one by one, up to float32 summation order of the atomics."""
    path = tmp_path / "scene.toml"
    path.write_text(textwrap.dedent(SCENE))
    runs = {}
    for graph in (True, False):
        cfg = gw.load_config(path, overrides=[f'simulation.device="{device}"', f"simulation.cuda_graph={str(graph).lower()}"])
        sim = gw.Simulation(cfg)
        assert sim._use_graph == graph
        sim.advance(640)
        runs[graph] = {n: getattr(sim.state, n).numpy() for n in ("block_displacement", "block_velocity", "step_counter")}
    assert runs[True]["step_counter"][0] == runs[False]["step_counter"][0] == 640
    # 1 m/s for 640 steps moves the top grain about 0.1 mm: agree to 1e-3 of that
    np.testing.assert_allclose(runs[True]["block_displacement"], runs[False]["block_displacement"], atol=1e-7)
    np.testing.assert_allclose(runs[True]["block_velocity"], runs[False]["block_velocity"], atol=1e-3)
