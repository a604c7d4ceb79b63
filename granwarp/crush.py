"""The crush rig's readings: plate load and travel, base load, side-wall friction, measuring points,
the inertial number, and the load-displacement picture.

Sign conventions (SI): ``plate_force`` is the load the blocks put on the plate along the plate axis
(N, positive in compression), ``base_force`` the load on the base, ``side_force`` the axial pull of
the side walls' friction on the bed (N, positive when the walls hold the bed up). In equilibrium
``base_force + side_force = plate_force + weight`` (the bed's weight along the axis).

The inertial number ``I = gamma_dot d / sqrt(p / rho)`` (GDR MiDi 2004) uses the strain rate
``gamma_dot = plate speed / bed height``, the mean grain diameter ``d``, the pressure
``p = plate_force / plate area`` and the inertial density ``rho = density * mass_scaling`` (mass
scaling makes the grains that much heavier for inertia). ``I < 1e-3`` is quasi-static; a run warns
once when the plate carries more than ten times the bed's weight and ``I`` is above that.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from .packing import container_area

QUASI_STATIC_INERTIAL_NUMBER = 1.0e-3


class PlateRig:
    """Host-side readings of the plate, base, walls and measuring points of a Simulation."""

    def __init__(self, cfg: dict, model, diameters):
        self.model = model
        self.cfg = cfg
        plate = cfg.plate
        self.active = model.plate_wall >= 0
        h = model.host
        self.mp_names = list(model.measure_names)
        self.warned = False
        if not self.active:
            return
        axis = "xyz".index(plate.axis)
        self.axis = axis
        self.up = np.zeros(3)
        self.up[axis] = 1.0
        self.speed = float(plate.velocity)
        #: s: the plate's speed rises linearly from 0 to ``speed`` over this time (0: full speed at once)
        self.ramp_time = float(plate.ramp_time)
        #: m/s: the speed the plate has now (below ``speed`` during the ramp; set by the Simulation)
        self.current_speed = self.speed
        self.start = float(h["wall_point"][model.plate_wall][axis])
        box = cfg.container
        rest = h["points"]
        others = [k for k in range(3) if k != axis]
        if plate.area is not None:
            self.area = float(plate.area)
        elif box is not None:
            self.area = container_area(box.kind, box.lower, box.upper, box.facets)
        else:
            self.area = float(np.prod([np.ptp(rest[:, k]) for k in others]))
        if model.base_wall >= 0:
            self.bottom = float(h["wall_point"][model.base_wall][axis])
        else:
            self.bottom = float(rest[:, axis].min())
        self.diameter = float(np.mean(diameters))
        self.density = float(cfg.material.density) * float(model.mass_scaling)
        self.weight = float(-np.dot(h["gravity"], self.up) * h["block_mass"].sum())
        self.side_walls = [k for k in range(model.wall_count) if k not in (model.plate_wall, model.base_wall)]

    def columns(self) -> list:
        cols = []
        if self.active:
            cols += ["plate_displacement", "plate_force", "base_force", "side_force", "inertial_number", "kinetic_to_work"]
        cols += [f"force_{name}" for name in self.mp_names]
        return cols

    def speed_at(self, t: float) -> float:
        """Plate speed (m/s) at time ``t`` (s): linear from 0 over ``ramp_time``, then ``speed``."""
        if self.ramp_time <= 0.0 or t >= self.ramp_time:
            return self.speed
        return self.speed * max(t, 0.0) / self.ramp_time

    def steps_to_travel(self, distance: float, dt: float, speed: float | None = None) -> int:
        """Steps the plate needs to travel ``distance`` (m) from the start, the ramp included, at its
        speed (or at ``speed`` m/s)."""
        speed = self.speed if speed is None else speed
        ramp_travel = 0.5 * speed * self.ramp_time
        if distance >= ramp_travel:
            t = (distance - ramp_travel) / speed + self.ramp_time
        else:
            t = math.sqrt(2.0 * distance * self.ramp_time / speed)
        return int(math.ceil(t / dt - 1e-9))

    def inertial_number(self, plate_force: float, plate_position: float) -> float:
        height = plate_position - self.bottom
        if plate_force <= 0.0 or height <= 0.0:
            return float("nan")
        pressure = plate_force / self.area
        return self.current_speed / height * self.diameter / math.sqrt(pressure / self.density)

    def readings(self, state, kinetic_energy: float) -> dict:
        """One history row's rig columns from a State (reads wall forces and positions).
        ``kinetic_energy`` (J): that of the integrated dynamics (``kinetic_energy_inertial``, with the
        mass scaling), the energy the plate's work feeds; ``kinetic_to_work`` is it over the plate work."""
        out = {}
        model = self.model
        if model.measure_count:
            forces = state.measure_force.numpy()
            out.update({f"force_{n}": float(forces[k]) for k, n in enumerate(self.mp_names)})
        if not self.active:
            return out
        wall_force = state.wall_force.numpy().astype(np.float64)
        position = float(state.wall_position.numpy()[model.plate_wall][self.axis])
        normal = model.host["wall_normal"]
        plate_force = float(-np.dot(wall_force[model.plate_wall], normal[model.plate_wall]))
        base_force = float(-np.dot(wall_force[model.base_wall], normal[model.base_wall])) if model.base_wall >= 0 else 0.0
        side_force = float(-sum(np.dot(wall_force[k], self.up) for k in self.side_walls))
        work = float(state.plate_work.numpy()[0])
        number = self.inertial_number(plate_force, position)
        # judged once the plate carries more than ten times the bed's weight (at first touch p -> 0
        # and I -> infinity whatever the speed)
        if not self.warned and plate_force > 10.0 * self.weight and number > QUASI_STATIC_INERTIAL_NUMBER:
            self.warned = True
            print(
                f"granwarp: warning: inertial number {number:.2g} > {QUASI_STATIC_INERTIAL_NUMBER:g}: the loading is not "
                "quasi-static here; lower plate.velocity or simulation.mass_scaling, or check it by halving the speed",
                file=sys.stderr,
            )
        out.update(
            {
                "plate_displacement": self.start - position,
                "plate_force": plate_force,
                "base_force": base_force,
                "side_force": side_force,
                "inertial_number": number,
                "kinetic_to_work": kinetic_energy / work if work > 0.0 else float("nan"),
            }
        )
        return out
