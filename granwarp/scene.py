"""The scene: a validated configuration turned into a complete :class:`granwarp.Model`.

:func:`build_scene` lays the grains out (explicit centres or a deposit), meshes and orients them,
settles them when asked, resolves the material's beam parameters (the calibration cache), refuses a
starting overlap or a model above the block budget (:mod:`granwarp.scene_checks`), and builds the
model with its walls, container, plate and measuring points through :class:`granwarp.ModelBuilder`,
whose ``finalize`` returns a model that nothing patches afterwards. The :class:`Scene` it returns
holds the model, the resolved configuration (what the run will record) and the layout figures.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from .builder import ModelBuilder
from .calibration.cache import resolve_material
from .config import Config
from .errors import ConfigError
from .material import MATERIAL_FIELDS
from .mesh import instance_grains, load_mesh, mesh_sphere, random_quaternions
from .packing import assign_diameters, container_names, deposit_spheres, settle_grains
from .scene_checks import GrainShape, check_block_budget, check_scene

#: the plate axis names and their indices
AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class Scene:
    """A built scene.

    - ``model``: the :class:`granwarp.Model`.
    - ``config``: the configuration as run, with the beam parameters resolved (the calibration's
      values filled in), so that writing it and reading it back builds the same model.
    - ``material_source``: where the beam parameters came from, ``{"stiffness": ..., "strength": ...}``
      (:func:`granwarp.calibration.cache.resolve_material`).
    - ``deposit``: the deposit's figures (dict, None without ``[packing]``).
    - ``grain_diameter`` (G,) m: the grains' nominal diameters (of every world, in world order).
    - ``world_deposits``: each world's deposit figures (one entry per world; ``deposit`` is world 0's).
    """

    model: object
    config: Config
    material_source: dict = field(default_factory=dict)
    deposit: dict | None = None
    grain_diameter: np.ndarray | None = None
    world_deposits: list = field(default_factory=list)


def grain_layout(cfg: Config):
    """Centers (G, 3) m and diameters (G,) m of the grains: the explicit ``grains.centers``, or a
    deposit into the container when ``[packing]`` is given. Returns ``(centers, diameters, info)``
    with ``info`` the deposit's figures (None for explicit centers)."""
    g, pk, sim = cfg.grains, cfg.packing, cfg.simulation
    if pk is None:
        centers = np.asarray(g.centers, dtype=np.float64)
        return centers, np.full(len(centers), g.diameter), None
    rng = np.random.default_rng([sim.seed, 1])
    diameters = assign_diameters(pk.diameters if pk.diameters is not None else g.diameter, pk.count, rng)
    box = cfg.container
    centers, info = deposit_spheres(
        diameters,
        box.lower,
        box.upper,
        cfg.material.density,
        gravity=sim.gravity,
        seed=sim.seed,
        friction=pk.friction,
        restitution=pk.restitution,
        settle_energy=pk.settle_energy,
        max_time=pk.max_time,
        device=sim.device,
        order=pk.order,
        kind=box.kind,
        facets=box.facets,
    )
    return centers, diameters, info


def build_grains(cfg: Config):
    """Mesh the template grain(s) and instance them at every center.

    Refuses first, before any deposit or meshing, a model above ``simulation.max_blocks``
    (:func:`granwarp.scene_checks.check_block_budget`). Returns numpy ``points, tets, tet_grain``,
    the list of one grain id per distinct template (the grains whose beam spectrum stands for all,
    see :func:`granwarp.builder.critical_time_step`) and the layout dict (``centers``, ``diameters``,
    ``deposit``: the deposit's figures or None; for :func:`granwarp.scene_checks.check_scene`:
    ``positions`` (G, 3) m, the grains' volume centroids after ``grains.settle``, ``quats`` (G, 4),
    ``shapes`` (one :class:`granwarp.scene_checks.GrainShape` per template) and ``grain_shape`` (G,))."""
    g = cfg.grains
    check_block_budget(cfg)
    centers, diameters, info = grain_layout(cfg)
    count = len(centers)
    rng = np.random.default_rng(cfg.simulation.seed)
    if g.orientation == "random":
        quats = random_quaternions(count, rng)
    else:
        quats = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1))
    if g.shape != "sphere":
        templates = [(load_mesh(g.mesh_file), np.arange(count))]
    else:
        templates = [(mesh_sphere(float(d), g.mesh_size), np.flatnonzero(diameters == d)) for d in np.unique(diameters)]
    parts, representatives, shapes, offset = [], [], [], 0
    grain_shape = np.zeros(count, dtype=np.int64)
    first_point = np.zeros(count, dtype=np.int64)  # one vertex of each grain: how far settling moved it
    for k, (mesh, ids) in enumerate(templates):
        p, t, tg = instance_grains(mesh, centers[ids], np.ones(len(ids)), quats[ids])
        parts.append((p, t + offset, ids[tg]))
        grain_shape[ids] = k
        first_point[ids] = offset + np.arange(len(ids)) * mesh.point_count
        offset += len(p)
        representatives.append(int(ids[0]))
        shapes.append(GrainShape.of(mesh))
    points = np.concatenate([p for p, _, _ in parts])
    tets = np.concatenate([t for _, t, _ in parts])
    tet_grain = np.concatenate([tg for _, _, tg in parts])
    placed = points
    if g.settle:
        if cfg.container is not None:
            floor = cfg.container.lower[2]
        else:
            floor = max(w.point[2] for w in cfg.walls if w.normal[2] > 0 and w.normal[0] == 0 and w.normal[1] == 0)
        points = settle_grains(points, tets, tet_grain, floor)
    layout = {"centers": centers, "diameters": diameters, "deposit": info, "quats": quats, "shapes": shapes,
              "grain_shape": grain_shape, "positions": centers + (points[first_point] - placed[first_point])}
    return points, tets, tet_grain, representatives, layout


def _per_grain(value, count):
    arr = np.asarray(value, dtype=np.float64)
    return np.broadcast_to(arr, (count, 3)) if arr.ndim == 1 else arr


def world_config(cfg: Config, seed: int, overrides: dict | None = None) -> Config:
    """The configuration of one world of an ensemble: ``cfg`` with ``simulation.seed = seed``, the
    world's varied values (``overrides``: ``section.key`` -> value, :meth:`EnsembleConfig.worlds`) and
    no ``[ensemble]`` (the single run the world reproduces)."""
    out = copy.deepcopy(cfg)
    out.simulation.seed = int(seed)
    for name, value in (overrides or {}).items():
        section, key = name.split(".")
        setattr(getattr(out, section), key, value)
    out.ensemble = None
    return out


def ensemble_worlds(cfg: Config) -> list:
    """``(seed, overrides)`` of the worlds of ``cfg`` (:meth:`granwarp.config.EnsembleConfig.worlds`);
    one world of ``simulation.seed`` without an ``[ensemble]``."""
    return cfg.ensemble.worlds(cfg.simulation.seed) if cfg.ensemble is not None else [(cfg.simulation.seed, {})]


def world_seeds(cfg: Config) -> list:
    """The seeds of the worlds of ``cfg``, in world order."""
    return [seed for seed, _ in ensemble_worlds(cfg)]


def _add_world(builder: ModelBuilder, cfg: Config, grains) -> None:
    """Add one world's grains (``grains``: what :func:`build_grains` returned for ``cfg``), walls,
    container, plate and measuring points to ``builder``, after checking its layout."""
    points, tets, tet_grain, _, layout = grains
    first_wall = len(builder.walls)
    count = int(tet_grain.max()) + 1
    builder.add_grains(
        points,
        tets,
        tet_grain,
        velocity=_per_grain(cfg.grains.velocity, count),
        angular_velocity=_per_grain(cfg.grains.angular_velocity, count),
        diameter=layout["diameters"],
    )
    for k, w in enumerate(cfg.walls):
        builder.add_wall(w.point, w.normal, w.friction, name=w.name or f"walls[{k}]", stiffness=w.stiffness)
    box = cfg.container
    if box is not None:
        builder.add_container(box.kind, box.lower, box.upper, box.friction, stiffness=box.stiffness, facets=box.facets)
    plate = cfg.plate
    if plate is not None:
        axis = AXES[plate.axis]
        position = plate.position
        top = float(points[:, axis].max())
        if position == "auto":
            position = top
        elif position < top - 1e-12:
            raise ConfigError(
                f"plate.position ({position:g} m) cuts into the grains (highest block at {top:g} m); "
                'raise it or use "auto"'
            )
        builder.add_plate(axis, position, plate.friction, stiffness=plate.stiffness, stop_force=plate.stop_force)
    walls = builder.walls[first_wall:]
    check_scene(points, tets, tet_grain, layout, [(w.name, w.point, w.normal) for w in walls],
                named=cfg.packing is None, container=container_names(box.kind, box.facets) if box is not None else ())
    names = [w.name for w in walls]
    for mp in cfg.measuring_points:
        builder.add_measuring_point(first_wall + names.index(mp.wall), mp.center, mp.radius, mp.name)


def build_scene(cfg: Config, device: str) -> Scene:
    """Build the :class:`Scene` of a resolved configuration on ``device``.

    Walls are added in this order: the ``[[walls]]`` entries, the container's base and sides
    (:func:`granwarp.packing.container_names`), then the plate (named ``plate``); ``model.plate_wall``
    and ``model.base_wall`` index them (-1 when absent). With an ``[ensemble]`` every world is the
    scene of its seed (:func:`world_config`), built in world order, each with its own walls."""
    check_block_budget(cfg)
    scene = build_worlds([world_config(cfg, seed, over) for seed, over in ensemble_worlds(cfg)], device)
    scene.config = _resolved(cfg, scene.model.material)
    return scene


def _resolved(cfg: Config, material) -> Config:
    """``cfg`` with the material's beam parameters as resolved."""
    resolved = copy.deepcopy(cfg)
    for name in MATERIAL_FIELDS:
        setattr(resolved.material, name, getattr(material, name))
    return resolved


def build_worlds(configs: list, device: str) -> Scene:
    """The :class:`Scene` whose worlds are the scenes of ``configs`` (resolved configurations without
    ``[ensemble]``, in world order; one config: a plain scene). The worlds share the material (that
    of the first config, whose beam parameters are resolved once) and the simulation settings; each
    has its own grains, walls, plate and measuring points (for instance walls placed on its grains).
    ``Scene.config`` is the first config, resolved."""
    cfg = configs[0]
    sim = cfg.simulation
    worlds = [build_grains(c) for c in configs]
    material, material_source = resolve_material(cfg)  # beam parameters left unset come from the calibration cache
    builder = ModelBuilder(material, gravity=sim.gravity)
    builder.mass_scaling = sim.mass_scaling
    builder.local_damping = sim.damping
    representatives = []
    for k, (world, grains) in enumerate(zip(configs, worlds)):
        # a world's own bond strengths where its material's differ from the first world's (ensemble.vary)
        strengths = (world.material.tensile_strength, world.material.shear_strength)
        own = strengths if strengths != (cfg.material.tensile_strength, cfg.material.shear_strength) else None
        g_f = world.material.fracture_energy if world.material.fracture_energy != cfg.material.fracture_energy else None
        if k:
            builder.begin_world(strength_seed=world.simulation.seed, strengths=own, fracture_energy=g_f)
        else:
            builder.strength_seed = world.simulation.seed  # the Weibull bond strengths (material.weibull_modulus)
        # all grains of one diameter are instances of one template: their beam spectra are one
        representatives += [builder.grain_count + r for r in grains[3]]
        _add_world(builder, world, grains)
    builder.spectrum_grains = representatives
    model = builder.finalize(device)
    deposits = [g[4]["deposit"] for g in worlds]
    diameters = np.concatenate([np.asarray(g[4]["diameters"], dtype=np.float64) for g in worlds])
    return Scene(model, _resolved(cfg, material), material_source, deposits[0], diameters, deposits)


def build_model(cfg: Config, device: str):
    """The :class:`granwarp.Model` of :func:`build_scene`."""
    return build_scene(cfg, device).model


def choose_dt(cfg: Config, model) -> float:
    """The step (s): ``dt_safety * dt_critical`` for "auto"; a user value above the critical step is refused."""
    sim = cfg.simulation
    crit = model.dt_critical
    if sim.dt == "auto":
        return sim.dt_safety * crit
    dt = sim.dt
    if dt > crit:
        raise ConfigError(
            f"simulation.dt = {dt:.3g} s exceeds the stable time step {crit:.3g} s of this model; "
            f"use dt = \"auto\" or at most {crit:.3g}"
        )
    return dt
