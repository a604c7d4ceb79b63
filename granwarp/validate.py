"""Validation cases with a known answer (used by ``validation/*.py`` and ``tests/test_validation.py``).

Impacts of one unbreakable meshed sphere on a floor, after Chung & Ooi (2011), "Benchmark tests for
verifying discrete element modelling codes at particle impact level", Granular Matter 13:643-656:

- test 3, normal impact at different restitution coefficients: the rebound/arrival speed of the
  centre of mass against the contact law's ``e`` (:func:`normal_impact`);
- test 4, oblique impact in the gross-sliding regime: rigid-body impulse theory with Coulomb
  friction sliding throughout the contact gives ``vt' = vt - mu (vn + vn')`` and
  ``w' = mu m (vn + vn') R / I`` (``= 2.5 mu (1 + e) vn / R`` for a solid sphere)
  (:func:`oblique_impact`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import config as config_mod
from .builder import ModelBuilder
from .errors import GranwarpError
from .geometry import quat_to_matrix
from .material import Material
from .scene import build_grains
from .simulation import Simulation
from .solver import Solver


@dataclass
class ImpactResult:
    """Centre-of-mass velocity (m/s) and rigid-body angular velocity (rad/s) of the grain before and
    after a floor impact, with its mass (kg), inertia about the centre (kg m^2, the mesh's own),
    contact lever ``radius`` (m: height of the centre above the floor at first contact),
    ``contact_time`` (s) and the number of steps."""

    velocity_in: np.ndarray
    velocity_out: np.ndarray
    omega_out: np.ndarray
    mass: float
    inertia: np.ndarray
    radius: float
    contact_time: float
    steps: int
    dt: float

    @property
    def restitution(self) -> float:
        """Normal rebound/arrival speed ratio of the centre of mass."""
        return float(-self.velocity_out[2] / self.velocity_in[2])

    @property
    def contact_restitution(self) -> float:
        """Normal rebound/arrival speed ratio of the contact point, for a frictionless impact of a
        grain that arrives without spin: the floor's impulse ``J = m dV_z`` is vertical, so the
        grain's spin ``w`` gives the lever ``rho x z = I w / J``, and the contact point leaves at
        ``V_z + w . (rho x z)``. On a faceted sphere the first contact is a vertex off the centre
        line: even a rigid elastic one then leaves with ``V_z < |V_z,in|`` (the rest is spin)."""
        impulse = self.mass * (self.velocity_out[2] - self.velocity_in[2])
        lever = self.inertia @ self.omega_out / impulse
        return float((self.velocity_out[2] + self.omega_out @ lever) / -self.velocity_in[2])


def grain_motion(model, state):
    """Centre of mass (m), its velocity (m/s), the rigid-body angular velocity (rad/s, from the
    total angular momentum about the centre) and the inertia tensor about the centre (kg m^2) of
    all blocks together (float64 numpy)."""
    h = model.host
    m = h["block_mass"]
    x = h["block_rest_position"] + state.block_displacement.numpy().astype(np.float64)
    v = state.block_velocity.numpy().astype(np.float64)
    R = quat_to_matrix(state.block_orientation.numpy().astype(np.float64))
    inertia_blocks = np.einsum("nij,njk,nlk->nil", R, h["block_inertia"], R)
    w = state.block_angular_velocity.numpy().astype(np.float64)
    M = m.sum()
    X = (m[:, None] * x).sum(0) / M
    V = (m[:, None] * v).sum(0) / M
    r = x - X
    L = (m[:, None] * np.cross(r, v - V)).sum(0) + np.einsum("nij,nj->i", inertia_blocks, w)
    eye = np.eye(3)
    inertia = inertia_blocks.sum(0) + np.einsum("n,nij->ij", m, np.einsum("ni,ni->n", r, r)[:, None, None] * eye - r[:, :, None] * r[:, None, :])
    return X, V, np.linalg.solve(inertia, L), inertia


def hertz_contact_time(diameter: float, young: float, poisson: float, density: float, velocity: float) -> float:
    """Hertz contact time (s) of a sphere (``diameter`` m, ``density`` kg/m^3) arriving at
    ``velocity`` (m/s) on a floor of its own material (``young`` Pa, ``poisson``): two equal bodies,
    ``E_eff = E / (2 (1 - nu^2))``, ``R_eff = R``, ``m_eff = m``,
    ``t_H = 2.87 (m^2 / (R E_eff^2 v))^(1/5)``."""
    radius = 0.5 * diameter
    mass = density * 4.0 / 3.0 * np.pi * radius**3
    e_eff = young / (2.0 * (1.0 - poisson**2))
    return float(2.87 * (mass**2 / (radius * e_eff**2 * velocity)) ** 0.2)


def floor_impact(diameter=0.04, mesh_size=0.01, velocity=(0.0, 0.0, -1.0), restitution=0.5, friction=0.0, young=30.0e9, floor_stiffness=None, seed=0, device="cpu", after=2.0, dt_safety=None, contact_law="common_plane", contact_stiffness=None, material=None) -> ImpactResult:
    """One unbreakable sphere (``diameter``, ``mesh_size`` m, random orientation from ``seed``)
    arriving at the floor ``z = 0`` with ``velocity`` (m/s, z < 0), no gravity; the contacts have
    ``restitution`` and the floor Coulomb ``friction``; ``floor_stiffness`` Pa/m (None: the
    material's ``contact_stiffness``, itself None: :func:`granwarp.builder.default_contact_stiffness`);
    ``contact_law`` the material's normal contact law; ``dt_safety`` the step as a fraction of the critical one (None:
    the configuration's default); ``material`` further ``[material]`` keys (e.g. calibrated
    ``beam_young``, ``beam_poisson``). Runs until the floor force has been zero for ``after`` contact
    durations after the contact (the internal vibration is then sampled over several periods)."""
    velocity = np.asarray(velocity, dtype=np.float64)
    if not velocity[2] < 0.0:
        raise GranwarpError(f"velocity must point down onto the floor (z < 0), got {velocity.tolist()}")
    raw = {
        "simulation": {"device": device, "duration": 1.0, "gravity": [0.0, 0.0, 0.0], "seed": int(seed), "block_contact": False},
        "material": {"young": young, "restitution": restitution, "friction": friction, "unbreakable": True, "contact_law": contact_law},
        "grains": {"diameter": diameter, "mesh_size": mesh_size, "centers": [[0.0, 0.0, 0.0]], "velocity": velocity.tolist()},
        "output": {"frames": 0},
    }
    if dt_safety is not None:
        raw["simulation"]["dt_safety"] = float(dt_safety)
    if contact_stiffness is not None:
        raw["material"]["contact_stiffness"] = float(contact_stiffness)
    raw["material"].update(material or {})
    cfg = config_mod.validate(raw)
    lo = float(build_grains(cfg)[0][:, 2].min())
    gap = 1.0e-3 * mesh_size
    cfg.grains.centers = [[0.0, 0.0, gap - lo]]
    cfg.walls = [config_mod.WallConfig(point=[0.0, 0.0, 0.0], normal=[0.0, 0.0, 1.0], friction=friction, stiffness=floor_stiffness, name="floor")]
    sim = Simulation(cfg, device=device)
    model = sim.model
    _, V0, _, inertia = grain_motion(model, sim.state)
    chunk = 20
    touched = None
    released = None
    radius = None
    while True:
        sim.advance(chunk)
        f = float(sim.state.wall_force.numpy()[0][2])
        if touched is None and f != 0.0:
            touched = sim.time
            radius = float(grain_motion(model, sim.state)[0][2])
        if touched is not None and released is None and f == 0.0:
            released = sim.time
        if released is not None and sim.time > released + after * (released - touched):
            break
        if sim.step_count > 2_000_000:
            raise GranwarpError("the impact did not finish in 2e6 steps")
    _, V1, W1, _ = grain_motion(model, sim.state)
    return ImpactResult(V0, V1, W1, float(model.host["block_mass"].sum()), inertia, radius, released - touched, sim.step_count, sim.dt)


def sliding_prediction(result: ImpactResult, friction: float):
    """Rigid-body gross-sliding prediction for an oblique impact (Chung & Ooi test 4), from the
    *measured* normal rebound: the tangential impulse is ``mu`` times the normal one,
    ``J = m (vn + vn')``. Returns (``vt'`` m/s along the incident tangential direction, ``w'``
    rad/s about the axis ``n x t``, the solid-sphere value ``2.5 mu (vn + vn') / R``)."""
    v_in, v_out = result.velocity_in, result.velocity_out
    t = np.array([v_in[0], v_in[1], 0.0])
    t /= np.linalg.norm(t)
    jn = result.mass * (v_out[2] - v_in[2])  # > 0
    vt = float(v_in @ t) - friction * jn / result.mass
    axis = np.cross(t, [0.0, 0.0, 1.0])
    # friction on the contact point (at -R z) points along -t: torque (-R z) x (-F t) = R F (z x t) = -R F axis
    w_axis = -float(np.linalg.solve(result.inertia, friction * jn * result.radius * axis) @ axis)
    return vt, w_axis, axis


def block_impact(restitution=0.5, speed=1.0, side=0.01, young=30.0e9, device="cpu", dt_safety=0.5):
    """Rebound/arrival speed ratio of one rigid tetrahedral block (a regular tet of edge ``side`` m,
    one face down, flat on the floor) arriving at ``speed`` m/s: the contact law's own restitution
    (Chung & Ooi 2011 test 3 for the law itself). Returns (measured e, contact steps)."""
    a = side
    base = np.array([[0.0, 0.0, 0.0], [a, 0.0, 0.0], [0.5 * a, 0.5 * np.sqrt(3.0) * a, 0.0]])
    apex = np.array([[0.5 * a, np.sqrt(3.0) * a / 6.0, np.sqrt(2.0 / 3.0) * a]])
    points = np.vstack([base, apex]) + np.array([0.0, 0.0, 1.0e-6 * a])
    b = ModelBuilder(Material(young=young, restitution=restitution, unbreakable=True), gravity=(0.0, 0.0, 0.0))
    b.add_grains(points, np.array([[0, 1, 2, 3]]), np.zeros(1, int), velocity=(0.0, 0.0, -speed))
    b.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), friction=0.0, name="floor")
    model = b.finalize(device)
    state, control, solver = model.state(), model.control(), Solver(model)
    state.set_velocities(model, [[0.0, 0.0, -speed]], [[0.0, 0.0, 0.0]])
    dt = dt_safety * model.dt_critical
    steps = touched = 0
    while True:
        solver.step(state, state, control, None, dt)
        steps += 1
        f = float(state.wall_force.numpy()[0][2])
        if f != 0.0:
            touched += 1
        elif touched:
            break
        if steps > 100_000:
            raise GranwarpError("the block impact did not finish in 1e5 steps")
    wp.synchronize_device(model.device)
    return float(state.block_velocity.numpy()[0][2]) / speed, touched
