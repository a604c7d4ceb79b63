"""What a run writes into its folder, apart from checkpoints.

``config.toml`` (the configuration as run, the resolved beam parameters included, with a comment
saying where they came from), ``history.csv`` (one row per history interval: :data:`HISTORY_COLUMNS`
and the plate rig's columns), the VTU frames with ``frames.pvd``, ``load_displacement.png`` for a
plate run, the fragment and sieve reports (:func:`granwarp.postprocess.postprocess_run`) and
``summary.json``. Every file but ``history.csv`` is written atomically; ``history.csv`` is appended
one flushed row at a time.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from . import config as config_mod
from .checkpoint import remove_stale_temporaries, trim_history
from .diagnostics import (
    block_damage,
    block_world_vertices,
    broken_fraction_by_height,
    diagnostics,
    energy_budget,
    wall_overlap,
)
from .fragments import fragment_labels
from .output import (
    HistoryWriter,
    atomic_write_text,
    have_matplotlib,
    read_history,
    write_frame,
    write_json,
    write_pvd,
)
from .postprocess import postprocess_run
from .reports import plot_load_displacement
from .version import __version__

#: the columns of history.csv before the plate rig's (see README and docs/physics.md, "Energy budget")
HISTORY_COLUMNS = [
    "time",
    "step",
    "kinetic_energy",
    "broken_beams",
    "center_x",
    "center_y",
    "center_z",
    "velocity_x",
    "velocity_y",
    "velocity_z",
    "angular_velocity_x",
    "angular_velocity_y",
    "angular_velocity_z",
    "beam_energy",
    "energy_broken",
    "energy_friction",
    "contacts",
    "max_overlap",
    "kinetic_energy_inertial",
    "energy_damping",
    "energy_beam_damping",
    "energy_dashpot",
    "energy_contact_elastic",
    "energy_contact_nonconservative",
    "work_plate",
    "work_walls",
    "work_gravity",
    "work_damping_reference",
    "energy_balance_error",
]




class Recorder:
    """The outputs of one :class:`granwarp.simulation.Simulation` in ``sim.out_dir`` (None: a run
    without outputs, whose rows, frames and files are skipped). The frame count and the frame index
    (``sim.frame_index``, ``sim.pvd``) live on the simulation, since checkpoints keep them."""

    def __init__(self, sim):
        self.sim = sim
        self.out = sim.out_dir
        self.columns = HISTORY_COLUMNS + sim.rig.columns()
        self.history = None

    def open(self):
        """Prepare the folder: on a resume, drop history rows past the checkpoint and left-over
        temporaries; write ``config.toml``; open ``history.csv``."""
        sim, out = self.sim, self.out
        if out is None:
            return
        out.mkdir(parents=True, exist_ok=True)
        (out / "frames").mkdir(exist_ok=True)
        if sim.resumed:
            trim_history(out / "history.csv", sim.step_count, self.columns)
            remove_stale_temporaries(out)
            if sim.pvd or (out / "frames.pvd").exists():
                write_pvd(out / "frames.pvd", sim.pvd)
        atomic_write_text(out / "config.toml", config_header(sim.material_source) + config_mod.dumps(sim.cfg))
        self.history = HistoryWriter(out / "history.csv", self.columns, append=sim.resumed)

    def row(self):
        """Append the history row of the current state."""
        if self.history is None:
            return
        sim = self.sim
        row = {"time": sim.time, "step": sim.step_count}
        row.update(diagnostics(sim.model, sim.state, sim.contacts))
        row.update(energy_budget(sim.model, sim.state, sim.dt, sim.energy_reference, row))
        if sim.contacts is not None:
            row["contacts"], row["max_overlap"] = sim.contacts.read_stats()
        row.update(sim.rig.readings(sim.state, row["kinetic_energy_inertial"]))
        self.history.write(row)

    def frame(self):
        """Write the next VTU frame (tets with grain, fragment, velocity and damage; the intact beams as
        lines when ``output.beams_in_frames``) and the updated ``frames.pvd``."""
        sim = self.sim
        if self.out is None:
            return
        model, state = sim.model, sim.state
        u = state.block_displacement.numpy()
        verts = block_world_vertices(model, u, state.block_orientation.numpy())
        intact = state.beam_intact.numpy().astype(bool)
        data = {
            "grain": model.host["block_grain"].astype(np.int32),
            "fragment": fragment_labels(model.block_count, model.host["beam_blocks"], intact).astype(np.int32),
            "velocity": state.block_velocity.numpy().astype(np.float64),
            "damage": block_damage(model, intact),
        }
        lines = points = None
        if sim.cfg.output.beams_in_frames and model.beam_count:
            lines = model.host["beam_blocks"][intact]
            points = model.host["block_rest_position"] + u
        name = f"frames/frame_{sim.frame_index:05d}.vtu"
        write_frame(self.out / name, verts, data, lines, points)
        sim.pvd = [e for e in sim.pvd if e[1] != name] + [(sim.time, name)]
        write_pvd(self.out / "frames.pvd", sim.pvd)
        sim.frame_index += 1

    def close(self):
        """Close ``history.csv`` and draw the load-displacement picture of a plate run."""
        if self.history is None:
            return
        self.history.close()
        if self.sim.rig.active and have_matplotlib():
            out = self.out
            plot_load_displacement(read_history(out / "history.csv"), out / "load_displacement.png", title=f"{out.name}")

    def finish(self, stop_reason: str) -> dict:
        """After the last step: the fragment and sieve reports and ``summary.json``; returns the summary."""
        sim, out = self.sim, self.out
        summary = run_summary(sim, stop_reason)
        fragment_summary, _ = postprocess_run(sim)
        summary.update(fragment_summary)
        if out is not None:
            write_json(out / "summary.json", summary)
        return summary


def config_header(material_source: dict) -> str:
    """The comment that heads a run's ``config.toml``: where its beam parameters came from."""
    if not material_source:
        return ""
    return (
        f"# beam_young, beam_poisson from: {material_source.get('stiffness')}; "
        f"beam_tensile_strength, beam_shear_strength from: {material_source.get('strength')}\n"
    )


def run_summary(sim, stop_reason: str) -> dict:
    """The ``summary.json`` figures of a finished run (sizes, timing, breakage, the energy budget at the
    end, the plate's readings, the deposit, the contacts and the material as run)."""
    model, state = sim.model, sim.state
    stepping = sim.stepping_seconds
    intact = state.beam_intact.numpy()
    summary = {
        "version": __version__,
        "warp_version": wp.config.version,
        "device": str(model.device),
        "block_count": model.block_count,
        "beam_count": model.beam_count,
        "grain_count": model.grain_count,
        "total_volume": float(model.host["block_volume"].sum()),
        "dt": sim.dt,
        "dt_critical": model.dt_critical,
        "steps": sim.step_count,
        "simulated_time": sim.time,
        "wall_seconds": stepping,
        "tet_steps_per_second": model.block_count * sim.step_count / stepping if stepping > 0 else 0.0,
        "broken_beams": int(model.beam_count - intact.sum()),
        "broken_fraction": float(1.0 - intact.mean()) if model.beam_count else 0.0,
        "broken_fraction_by_height": broken_fraction_by_height(model, intact),
    }
    end = diagnostics(model, state, sim.contacts)
    summary.update({k: v for k, v in end.items() if k.startswith(("energy", "work", "kinetic", "beam_energy"))})
    summary.update(energy_budget(model, state, sim.dt, sim.energy_reference, end))
    summary["stop_reason"] = stop_reason
    summary["max_wall_overlap"] = wall_overlap(model, state)
    # block-wall contacts that found every pair slot of their block taken (State.wall_slot_overflow)
    summary["wall_slot_overflow"] = int(state.wall_slot_overflow.numpy().sum())
    if sim.rig.active:
        final = sim.rig.readings(state, 0.0)
        summary.update(
            {
                "peak_plate_force": float(state.plate_peak_force.numpy()[0]),
                "final_plate_force": final["plate_force"],
                "final_plate_displacement": final["plate_displacement"],
                "final_base_force": final["base_force"],
                "final_side_force": final["side_force"],
                "plate_work": float(state.plate_work.numpy()[0]),
                "bed_weight": sim.rig.weight,
                "plate_area": sim.rig.area,
            }
        )
    if sim.deposit is not None:
        summary["deposit"] = {k: float(v) for k, v in sim.deposit.items()}
    if sim.contacts is not None:
        active, deepest = sim.contacts.read_stats()
        summary.update(
            {
                "block_contacts": active,
                "max_block_overlap": deepest,
                "contact_rebuilds": sim.rebuilds,
                "contact_freezes": sim.freezes,
                "contact_skin": sim.contacts.broad.skin,
            }
        )
    summary["material"] = dataclasses.asdict(model.material)
    summary["material_source"] = dict(sim.material_source)
    return summary
