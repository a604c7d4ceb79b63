"""Block-block contact: conservation in a grain collision, a resting stack, no interpenetration."""

import numpy as np
import pytest
from helpers import DEVICES, momenta

from granwarp.builder import Material, ModelBuilder
from granwarp.contacts import Contacts
from granwarp.diagnostics import diagnostics
from granwarp.mesh import instance_grains, mesh_sphere, random_quaternions
from granwarp.solver import Solver


@pytest.fixture(scope="module", params=DEVICES)
def collision(request):
    """Two unbreakable grains colliding off-centre in free space (restitution 1, no friction, beam
    damping off): momenta and mechanical energy before and after."""
    device = request.param
    template = mesh_sphere(0.02, 0.007)
    quats = random_quaternions(2, np.random.default_rng(5))
    centers = [[-0.0093, 0.0, 0.0], [0.0093, 0.0, 0.004]]
    points, tets, grain = instance_grains(template, centers, [1.0, 1.0], quats)
    mat = Material(unbreakable=True, restitution=1.0, friction=0.0, beam_damping=0.0)
    b = ModelBuilder(mat, gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, tets, grain, velocity=[[1.0, 0.0, 0.0], [-1.0, 0.1, 0.0]])
    model = b.finalize(device)
    dt = 0.5 * model.dt_critical
    state, control, solver = model.state(), model.control(), Solver(model)
    from granwarp.builder import initial_block_velocities

    state.set_velocities(model, *initial_block_velocities(model))
    contacts = Contacts(model)
    contacts.build(state)
    p0, L0 = momenta(model, state)
    e0 = diagnostics(model, state)["kinetic_energy"]
    for k in range(int(3.0e-4 / dt)):
        solver.step(state, state, control, contacts, dt)
        if k % 25 == 24:
            contacts.build(state)
    p1, L1 = momenta(model, state)
    d = diagnostics(model, state)
    return dict(model=model, state=state, p0=p0, p1=p1, L0=L0, L1=L1, e0=e0, e1=d["kinetic_energy"] + d["beam_energy"])


def test_two_grains_collide_conserving_momentum(collision):
    """Check that two unbreakable grains colliding off-centre in free space rebound and conserve
    linear momentum to 1e-5 and angular momentum to 1e-4 (relative)."""
    c = collision
    model, state = c["model"], c["state"]
    v = state.block_velocity.numpy()
    g = model.host["block_grain"]
    assert v[g == 0, 0].mean() < 0.0 < v[g == 1, 0].mean(), "the grains did not rebound"
    scale_p = model.host["block_mass"].sum() * 1.0  # total mass times the approach speed (1 m/s)
    np.testing.assert_allclose(c["p1"], c["p0"], atol=1e-5 * scale_p)
    np.testing.assert_allclose(c["L1"], c["L0"], atol=1e-4 * np.linalg.norm(c["L0"]))


def test_elastic_collision_loses_under_two_percent(collision):
    """Check that with restitution 1 and no friction the collision changes the mechanical energy
    (kinetic plus beam elastic) by less than 2%."""
    c = collision
    change = (c["e1"] - c["e0"]) / c["e0"]
    print(f"relative change of mechanical energy: {change:+.4f}")
    assert abs(change) < 0.02


STACK = """
[simulation]
duration = 1.0
damping = 0.7
seed = 4
dt_safety = 0.9  # a third of the steps of the default 0.3, still below the stable step (1.0)
[material]
contact_law = "common_plane"  # its step (8 times the overlap law's) lets the settling fit the test's time
[grains]
diameter = 0.02
mesh_size = 0.008
orientation = "identity"
centers = [[0.0, 0.0, 0.01]]
[[walls]]
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
[[walls]]
point = [-0.0105, 0.0, 0.0]
normal = [1.0, 0.0, 0.0]
[[walls]]
point = [0.0105, 0.0, 0.0]
normal = [-1.0, 0.0, 0.0]
[[walls]]
point = [0.0, -0.0105, 0.0]
normal = [0.0, 1.0, 0.0]
[[walls]]
point = [0.0, 0.0105, 0.0]
normal = [0.0, -1.0, 0.0]
"""


def test_stack_of_three_grains_rests(tmp_path):
    """Check that three grains stacked in a narrow box on the floor come to rest (local damping)
    and stay: over the next 2 x 10^4 steps (at 0.9 of the critical step) their centres move less than 1e-3 of the mesh size, no
    overlap (block-block or block-floor) grows by more than 1% and no beam breaks."""
    from granwarp.config import load_config
    from granwarp.diagnostics import block_world_vertices
    from granwarp.mesh import mesh_sphere
    from granwarp.simulation import Simulation

    path = tmp_path / "stack.toml"
    path.write_text(STACK)
    cfg = load_config(path)
    mesh_size = cfg.grains.mesh_size
    template = mesh_sphere(cfg.grains.diameter, mesh_size).centered()
    z_lo, z_hi = template.points[:, 2].min(), template.points[:, 2].max()
    gap = 2.0e-6  # m: the faceted grains start just apart, pole on pole
    cfg.grains.centers = [[0.0, 0.0, -z_lo + gap + k * (z_hi - z_lo + gap)] for k in range(3)]
    sim = Simulation(cfg)
    h = sim.model.host
    g, m = h["block_grain"], h["block_mass"]

    def centres():
        x = h["block_rest_position"] + sim.state.block_displacement.numpy()
        return np.stack([np.average(x[g == k], axis=0, weights=m[g == k]) for k in range(3)])

    def overlaps():
        verts = block_world_vertices(sim.model, sim.state.block_displacement.numpy(), sim.state.block_orientation.numpy())
        return sim.contacts.read_stats()[1], -verts[:, :, 2].min()

    sim.advance(67_000)  # settling (the physical time of 2 x 10^5 steps at 0.3): the top grain sinks about 0.1 mm into the compliant contacts
    assert np.abs(sim.state.block_velocity.numpy()).max() < 1e-3, "the stack did not come to rest"
    c0, (block0, floor0) = centres(), overlaps()
    assert sim.contacts.read_stats()[0] > 0 and floor0 > 0.0, "the grains do not touch"
    sim.advance(20_000)
    c1, (block1, floor1) = centres(), overlaps()
    assert np.all(np.diff(c1[:, 2]) > 0.019), "the stack fell over"
    np.testing.assert_allclose(c1, c0, atol=1e-3 * mesh_size)
    assert block1 <= 1.01 * block0 and floor1 <= 1.01 * floor0
    assert max(block1, floor1) < 0.01 * mesh_size
    assert sim.state.beam_intact.numpy().all()
