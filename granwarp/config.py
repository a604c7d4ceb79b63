"""TOML configuration: typed sections, defaults, validation with one-line errors, overrides, writing.

Every setting is declared once, below, as a dataclass field with its default, check, unit and
meaning (:func:`granwarp.checks.setting`); ``docs/config.md`` is generated from these declarations
(:func:`reference_markdown`). :func:`load_config` reads a file, applies ``--set`` overrides and
returns a :class:`Config`; a mistake raises :class:`ConfigError` whose message names the key
(``section.key``) and says what is expected. Unknown sections and keys are refused with a
did-you-mean suggestion.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .checks import (
    REQUIRED,
    block_count,
    boolean,
    choice,
    dt_value,
    integer_ge,
    non_negative,
    number,
    optional,
    positive,
    positive_or_list,
    restitution,
    seed_list,
    setting,
    string,
    unit_interval,
    vary_table,
    vec3,
    vec3_list,
    vec3_or_list,
    zero_if_none,
)
from .errors import ConfigError
from .material import Material
from .packing import CONTAINER_KINDS, container_names


@dataclass(kw_only=True)
class SimulationConfig:
    """Time stepping, device and global fields."""

    device: str = setting("cpu", string, "", 'Warp device: "cpu", "cuda" or "cuda:N"')
    dt: float | str = setting("auto", dt_value, "s", 'time step; "auto": dt_safety times the critical step')
    dt_safety: float = setting(0.3, positive, "", "fraction of the critical time step used when dt is \"auto\" (below 1)")
    duration: float = setting(REQUIRED, positive, "s", "simulated time to run")
    gravity: list = setting([0.0, 0.0, -9.81], vec3, "m/s^2", "gravitational acceleration [x, y, z]")
    seed: int = setting(0, integer_ge(0), "", "random seed of orientations, packing and Weibull bond strengths")
    output_interval: float | None = setting(None, optional(positive), "s", "simulated time between history rows; unset: duration / 100")
    damping: float = setting(0.0, unit_interval, "", "Cundall local damping coefficient alpha")
    mass_scaling: float = setting(1.0, positive, "", "density scaling factor S (raises the stable step by sqrt(S))")
    block_contact: bool = setting(True, boolean, "", "block-block contact (false: blocks touch walls only)")
    cuda_graph: bool = setting(True, boolean, "", "capture the step as a CUDA graph on GPUs")
    max_blocks: int | str = setting(
        "auto", block_count, "",
        'most blocks (tets) a run may have, checked on an estimate before meshing; "auto": what the free memory holds',
    )


@dataclass(kw_only=True)
class MaterialConfig(Material):
    """The material (granwarp.material.Material) and whether its beam parameters come from a calibration."""

    calibrated: bool = setting(
        False, boolean, "",
        "true: beam parameters left unset come from the calibration cache or granwarp/calibrations.json "
        "(false: the built-in lattice's stiffness and the material's strengths)",
    )


@dataclass(kw_only=True)
class GrainsConfig:
    """The template grain and where the grains are."""

    shape: str = setting("sphere", choice("sphere", "file"), "", "grain shape: a meshed sphere, or a tet mesh file")
    diameter: float = setting(0.04, positive, "m", "sphere diameter")
    mesh_size: float = setting(0.005, positive, "m", "target tetrahedron edge length of the gmsh mesh")
    mesh_file: str | None = setting(None, optional(string), "", "tet mesh file (any meshio format) for shape = \"file\"; relative to the config")
    centers: list | None = setting(None, optional(vec3_list), "m", "grain centres [[x, y, z], ...]; or give a [packing]")
    velocity: list = setting([0.0, 0.0, 0.0], vec3_or_list, "m/s", "initial velocity, one [x, y, z] or one per grain")
    angular_velocity: list = setting([0.0, 0.0, 0.0], vec3_or_list, "rad/s", "initial angular velocity, one or one per grain")
    orientation: str = setting("random", choice("random", "identity"), "", "grain orientations: random (from simulation.seed) or identity")
    settle: bool = setting(False, boolean, "", "lower the meshed grains onto each other and the floor before the run")


@dataclass(kw_only=True)
class OutputConfig:
    """Frames and checkpoints."""

    frames: int = setting(10, integer_ge(0), "", "about how many VTU frames to write (0: none)")
    beams_in_frames: bool = setting(True, boolean, "", "write the intact beams as line cells into the frames")
    checkpoint_interval: float | None = setting(None, optional(positive), "s", "simulated time between checkpoints; unset: only at the end")
    checkpoint_wall_interval: float = setting(
        600.0, zero_if_none, "s",
        "wall-clock time between checkpoints, taken at the first history row past it; 0 turns it off",
    )


@dataclass(kw_only=True)
class ContainerConfig:
    """A container open at the top: a box (a base and four side walls), or a vertical cylinder (a base
    and a regular prism of ``facets`` planes with the circle's section, :mod:`granwarp.packing`)."""

    kind: str = setting("box", choice(*CONTAINER_KINDS), "", "container shape: a box, or a cylinder inscribed in lower/upper")
    lower: list = setting(REQUIRED, vec3, "m", "lower inner corner [x, y, z] (a cylinder's bounds: its x and y extents are the diameter)")
    upper: list = setting(REQUIRED, vec3, "m", "upper inner corner [x, y, z]")
    facets: int = setting(32, integer_ge(8), "", "cylinder: side planes of the prism that stands for its wall (its section has the circle's area)")
    friction: float = setting(0.5, non_negative, "", "Coulomb friction coefficient of the walls")
    stiffness: float | None = setting(None, optional(positive), "Pa/m", "wall contact stiffness; unset: the rigid-wall default")


@dataclass(kw_only=True)
class PlateConfig:
    """A pressure plate moving against the bed."""

    axis: str = setting("z", choice("x", "y", "z"), "", "axis the plate moves along (towards -axis)")
    position: float | str = setting("auto", optional(number), "m", 'start position along the axis; "auto": on the highest block')
    velocity: float = setting(REQUIRED, positive, "m/s", "plate speed")
    ramp_time: float = setting(0.0, non_negative, "s", "the speed rises linearly from zero over this time")
    stop_force: float | None = setting(None, optional(positive), "N", "stop the run at the first step whose plate load reaches it")
    stop_displacement: float | None = setting(None, optional(positive), "m", "stop the run after this plate travel (the ramp included)")
    friction: float = setting(0.5, non_negative, "", "Coulomb friction coefficient of the plate")
    stiffness: float | None = setting(None, optional(positive), "Pa/m", "plate contact stiffness; unset: the rigid-wall default")
    area: float | None = setting(None, optional(positive), "m^2", "plate area for the stress and inertial number; unset: the container's section")


@dataclass(kw_only=True)
class PackingConfig:
    """Rigid spheres deposited into the container until they rest."""

    kind: str = setting("deposit", choice("deposit"), "", "packing method")
    count: int = setting(REQUIRED, integer_ge(1), "", "number of grains")
    diameters: float | list | None = setting(None, optional(positive_or_list), "m", "one diameter or a list; unset: grains.diameter")
    friction: float = setting(0.3, non_negative, "", "friction coefficient of the deposit's spheres")
    restitution: float = setting(0.3, restitution, "", "restitution of the deposit's spheres")
    settle_energy: float = setting(1.0e-4, positive, "", "kinetic energy per potential energy scale below which the deposit is at rest")
    max_time: float = setting(5.0, positive, "s", "longest simulated deposit time")
    order: str = setting(
        "lattice", choice("lattice", "sequential"), "",
        "lattice: all grains fall at once from a loose lattice; sequential: one by one from random points above the bed, "
        "as Liu et al. (2019) added theirs",
    )


@dataclass(kw_only=True)
class EnsembleConfig:
    """Realisations of the scene stepped side by side as the worlds of one model (one launch per stage for all)."""

    count: int | None = setting(None, optional(integer_ge(1)), "", "number of worlds; world k runs with simulation.seed + k (orientations, packing, bond strengths)")
    seeds: list | None = setting(None, optional(seed_list), "", "the worlds' seeds, instead of count")
    vary: dict | None = setting(
        None, optional(vary_table), "",
        'one setting crossed with the seeds, e.g. { "plate.velocity" = [0.5, 0.25] }: a world per value and seed, '
        "grouped by value in the outputs (plate.velocity, material.tensile_strength, shear_strength or fracture_energy)",
    )

    def world_seeds(self, seed: int) -> list:
        """The seeds of one group of worlds for the base ``simulation.seed``."""
        if self.seeds is not None:
            return list(self.seeds)
        return [seed + k for k in range(self.count)]

    def worlds(self, seed: int) -> list:
        """``(seed, overrides)`` of every world in world order: for each value of ``vary`` (group by
        group), the seeds; ``overrides`` maps ``section.key`` to the world's value (empty without ``vary``)."""
        seeds = self.world_seeds(seed)
        if not self.vary:
            return [(s, {}) for s in seeds]
        (name, values), = self.vary.items()
        return [(s, {name: v}) for v in values for s in seeds]


@dataclass(kw_only=True)
class WallConfig:
    """An infinite plane; blocks stay on the side its normal points to."""

    point: list = setting(REQUIRED, vec3, "m", "a point of the plane")
    normal: list = setting(REQUIRED, vec3, "", "normal pointing into the free side (need not be unit)")
    friction: float = setting(0.5, non_negative, "", "Coulomb friction coefficient")
    stiffness: float | None = setting(None, optional(positive), "Pa/m", "contact stiffness; unset: the rigid-wall default")
    name: str | None = setting(None, optional(string), "", "name (measuring points refer to it); unset: walls[k]")


@dataclass(kw_only=True)
class MeasuringPointConfig:
    """The wall-normal load inside a circle of a wall."""

    name: str = setting(REQUIRED, string, "", "column name (force_NAME in history.csv)")
    center: list = setting(REQUIRED, vec3, "m", "centre of the circle")
    radius: float = setting(REQUIRED, positive, "m", "radius of the circle")
    wall: str = setting("base", string, "", "name of the wall it measures")


@dataclass(kw_only=True)
class Config:
    """A resolved configuration: every section validated, defaults filled in (SI units)."""

    simulation: SimulationConfig
    material: MaterialConfig
    grains: GrainsConfig
    output: OutputConfig
    container: ContainerConfig | None = None
    plate: PlateConfig | None = None
    packing: PackingConfig | None = None
    ensemble: EnsembleConfig | None = None
    walls: list[WallConfig] = field(default_factory=list)
    measuring_points: list[MeasuringPointConfig] = field(default_factory=list)

    def to_dict(self) -> dict:
        """Plain nested dicts and lists (for TOML and JSON)."""
        return dataclasses.asdict(self)

    def copy(self) -> "Config":
        return copy.deepcopy(self)


#: section name -> dataclass, in the order they are written
SECTIONS = {
    "simulation": SimulationConfig,
    "material": MaterialConfig,
    "grains": GrainsConfig,
    "output": OutputConfig,
    "container": ContainerConfig,
    "plate": PlateConfig,
    "packing": PackingConfig,
    "ensemble": EnsembleConfig,
}
#: sections that may be left out entirely (None when absent)
OPTIONAL_SECTIONS = ("container", "plate", "packing", "ensemble")
#: arrays of tables: name -> dataclass of one entry
TABLE_ARRAYS = {"walls": WallConfig, "measuring_points": MeasuringPointConfig}


def _unknown(key, options, where):
    hint = difflib.get_close_matches(key, list(options), n=1)
    extra = f"; did you mean '{hint[0]}'?" if hint else f"; known: {', '.join(sorted(options))}"
    return ConfigError(f"unknown key '{where}{key}'{extra}")


def _required(cls) -> bool:
    return any(f.default is REQUIRED and f.default_factory is REQUIRED for f in dataclasses.fields(cls))


def _validate_table(table, cls, where):
    if not isinstance(table, dict):
        raise ConfigError(f"{where.rstrip('.')} must be a table")
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key in table:
        if key not in known:
            raise _unknown(key, known, where)
    values = {}
    for key, f in known.items():
        name = f"{where}{key}"
        if key in table:
            values[key] = f.metadata["check"](table[key], name)
        elif f.default is REQUIRED and f.default_factory is REQUIRED:
            raise ConfigError(f"missing key '{name}': add it to the [{where.rstrip('.')}] section")
    return cls(**values)


def validate(raw: dict) -> Config:
    """Return the resolved :class:`Config` (defaults filled in) of a raw TOML table, or raise ConfigError."""
    if not isinstance(raw, dict):
        raise ConfigError("the configuration must be a TOML table")
    known = set(SECTIONS) | set(TABLE_ARRAYS)
    for section in raw:
        if section not in known:
            hint = difflib.get_close_matches(section, sorted(known), n=1)
            extra = f"; did you mean '{hint[0]}'?" if hint else ""
            raise ConfigError(f"unknown section '[{section}]'{extra}")
    parts = {}
    for section, cls in SECTIONS.items():
        if section in OPTIONAL_SECTIONS and raw.get(section) is None:
            parts[section] = None
            continue
        if section not in raw and _required(cls):
            raise ConfigError(f"missing section [{section}]")
        parts[section] = _validate_table(raw.get(section, {}), cls, f"{section}.")
    for name, cls in TABLE_ARRAYS.items():
        items = raw.get(name, [])
        if not isinstance(items, list):
            raise ConfigError(f"{name} must be an array of tables ([[{name}]])")
        parts[name] = [_validate_table(t, cls, f"{name}[{k}].") for k, t in enumerate(items)]
    cfg = Config(**parts)
    _cross_check(cfg)
    return cfg


def grain_diameters(cfg: Config) -> list:
    """The distinct grain diameters of a resolved configuration (m)."""
    pk = cfg.packing
    if pk is not None and pk.diameters is not None:
        d = pk.diameters
        return sorted(set(d if isinstance(d, list) else [d]))
    return [cfg.grains.diameter]


def _cross_check(cfg: Config):
    g = cfg.grains
    pk = cfg.packing
    box = cfg.container
    for d in grain_diameters(cfg):
        if g.mesh_size >= d:
            where = "packing.diameters" if pk is not None and pk.diameters is not None else "grains.diameter"
            raise ConfigError(f"grains.mesh_size ({g.mesh_size:g} m) must be smaller than {where} ({d:g} m)")
    if g.shape == "file" and not g.mesh_file:
        raise ConfigError("grains.mesh_file is required when grains.shape = \"file\"")
    if box is not None:
        lo, hi = box.lower, box.upper
        for k, axis in enumerate("xyz"):
            if not hi[k] > lo[k]:
                raise ConfigError(f"container.upper[{k}] ({hi[k]:g}) must exceed container.lower[{k}] ({lo[k]:g}) along {axis}")
        if box.kind == "cylinder" and not math.isclose(hi[0] - lo[0], hi[1] - lo[1], rel_tol=1e-9):
            raise ConfigError(
                f"container.kind = \"cylinder\" needs equal x and y extents (the diameter), got {hi[0] - lo[0]:g} and "
                f"{hi[1] - lo[1]:g} m; set container.lower/upper to a square about the axis"
            )
    if pk is not None:
        if g.centers is not None:
            raise ConfigError("give either grains.centers or a [packing] section, not both")
        if box is None:
            raise ConfigError("[packing] needs a [container] to deposit the grains into")
        if g.shape != "sphere":
            raise ConfigError('[packing] deposits spheres: set grains.shape = "sphere"')
        d_max = max(grain_diameters(cfg))
        for k, axis in enumerate("xyz"):
            if k != 2 and box.upper[k] - box.lower[k] < d_max:
                raise ConfigError(f"container is narrower along {axis} than the largest grain ({d_max:g} m)")
    elif g.centers is None:
        raise ConfigError("missing key 'grains.centers': add the grain centers, or a [packing] section to deposit them")
    if g.settle and box is None and not any(w.normal[2] > 0 and abs(w.normal[0]) + abs(w.normal[1]) == 0 for w in cfg.walls):
        raise ConfigError("grains.settle lowers the grains onto a floor: add a [container] or a [[walls]] entry with normal [0, 0, 1]")
    pl = cfg.plate
    if pl is not None and box is not None and pl.axis != "z":
        raise ConfigError('plate.axis must be "z" with a [container] (the box is open at the top); use [[walls]] for other rigs')
    reserved = set(container_names(box.kind, box.facets) if box is not None else ()) | ({"plate"} if pl is not None else set())
    for k, w in enumerate(cfg.walls):
        if w.name in reserved:
            raise ConfigError(f"walls[{k}].name '{w.name}' is taken by the container or the plate; choose another name")
    if pk is not None and isinstance(pk.diameters, list) and len(pk.diameters) > pk.count:
        raise ConfigError(
            f"packing.diameters has {len(pk.diameters)} values for packing.count = {pk.count} grains: "
            "give at most one per grain"
        )
    if pl is not None:
        if box is not None and pl.position != "auto":
            k = "xyz".index(pl.axis)
            if not box.lower[k] < pl.position:
                raise ConfigError(f"plate.position ({pl.position:g} m) must lie above container.lower[{k}]")
    ens = cfg.ensemble
    if ens is not None:
        if (ens.count is None) == (ens.seeds is None):
            raise ConfigError("[ensemble] needs one of ensemble.count (worlds with seeds simulation.seed + k) or ensemble.seeds (a list)")
        if ens.vary and "plate.velocity" in ens.vary and cfg.plate is None:
            raise ConfigError("ensemble.vary varies plate.velocity: add a [plate]")
        varied = [k for k in (ens.vary or {}) if k in ("material.tensile_strength", "material.shear_strength")]
        if varied and (cfg.material.calibrated or cfg.material.beam_tensile_strength is not None or cfg.material.beam_shear_strength is not None):
            raise ConfigError(f"ensemble.vary varies {varied[0]}: the bonds then take the material's strengths; "
                              "leave material.calibrated false and beam_tensile_strength, beam_shear_strength unset")
    wall_names = {w.name for w in cfg.walls if w.name} | ({"base"} if box is not None else set())
    seen = set()
    for k, mp in enumerate(cfg.measuring_points):
        if mp.name in seen:
            raise ConfigError(f"measuring_points[{k}].name '{mp.name}' is used twice")
        seen.add(mp.name)
        if mp.wall not in wall_names:
            known = ", ".join(sorted(wall_names)) or "none: add a [container] or name a [[walls]] entry"
            raise ConfigError(f"measuring_points[{k}].wall '{mp.wall}' is not a wall of this scene (walls: {known})")
    n = pk.count if pk is not None else len(g.centers)
    for key in ("velocity", "angular_velocity"):
        v = getattr(g, key)
        if v and isinstance(v[0], list) and len(v) != n:
            raise ConfigError(f"grains.{key} has {len(v)} entries but the scene has {n} grains: give one [x, y, z] or one per grain")
    for k, w in enumerate(cfg.walls):
        if math.hypot(*w.normal) == 0.0:
            raise ConfigError(f"walls[{k}].normal must be a non-zero vector")
    sim = cfg.simulation
    if sim.dt == "auto" and sim.dt_safety >= 1.0:
        raise ConfigError(f"simulation.dt_safety must be below 1 (got {sim.dt_safety:g})")
    if sim.output_interval is not None and sim.output_interval > sim.duration:
        raise ConfigError(
            f"simulation.output_interval ({sim.output_interval:g} s) exceeds simulation.duration ({sim.duration:g} s)"
        )
    dev = sim.device
    if not (dev == "cpu" or dev == "cuda" or (dev.startswith("cuda:") and dev[5:].isdigit())):
        raise ConfigError(f"simulation.device must be 'cpu', 'cuda' or 'cuda:N' (got {dev!r})")


def parse_override(text: str):
    """Parse ``section.key=value`` (value in TOML syntax; bare words are strings)."""
    if "=" not in text:
        raise ConfigError(f"--set expects section.key=value (got {text!r})")
    path, value = text.split("=", 1)
    path = path.strip()
    parts = path.split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set expects section.key=value (got {text!r})")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return parts[0], parts[1], parsed


def apply_overrides(raw: dict, overrides) -> dict:
    """Return a copy of ``raw`` with ``section.key=value`` overrides applied."""
    raw = copy.deepcopy(raw)
    for text in overrides or ():
        section, key, value = parse_override(text)
        if section in TABLE_ARRAYS:
            raise ConfigError(f"--set cannot change [[{section}]] entries; edit the config file")
        raw.setdefault(section, {})
        if not isinstance(raw[section], dict):
            raise ConfigError(f"[{section}] must be a table")
        raw[section][key] = value
    return raw


def _decode_toml(path, data: bytes) -> str:
    """The text of a TOML file (UTF-8, as TOML requires); anything else raises a one-line ConfigError
    naming the line and byte (a Latin-1 accent in a comment, say)."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            f"{path}: line {line} is not UTF-8 text (byte 0x{data[exc.start]:02x}); TOML files must be UTF-8: "
            "save the file as UTF-8 (or remove the accented character)"
        ) from None


def load_config(path, overrides=None) -> Config:
    """Read a TOML file, apply ``--set`` style overrides (``section.key=value``), validate; return the
    resolved :class:`Config`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path} is a folder: give the TOML file") from None
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    text = _decode_toml(path, data)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    cfg = validate(apply_overrides(raw, overrides))
    g = cfg.grains
    if g.mesh_file and not os.path.isabs(g.mesh_file):
        g.mesh_file = str((path.parent / g.mesh_file).resolve())
    return cfg


# ----------------------------------------------------------------------------- writing
def _toml_value(v):
    if v is None:
        raise ValueError("None has no TOML form")
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_value(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(cfg: Config) -> str:
    """Serialize a resolved configuration to TOML (keys whose value is None are left out)."""
    data = cfg.to_dict() if isinstance(cfg, Config) else cfg
    lines = []
    for section, table in data.items():
        if isinstance(table, dict):
            lines.append(f"[{section}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
            lines.append("")
    for section, items in data.items():
        if isinstance(items, list):
            for t in items:
                lines.append(f"[[{section}]]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in t.items() if v is not None]
                lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- reference
def _default_text(f) -> str:
    if f.default is REQUIRED and f.default_factory is REQUIRED:
        return "required"
    value = f.default_factory() if f.default is REQUIRED else f.default
    if value is None:
        return "unset"
    return f"`{_toml_value(value)}`"


def reference_markdown() -> str:
    """The configuration reference (``docs/config.md``): every section and key with unit, default and meaning."""
    out = [
        "# Configuration reference",
        "",
        "Generated from the declarations in `granwarp/config.py` and `granwarp/material.py`",
        "(`python -m granwarp.config > docs/config.md`); a test keeps it current. Units are SI;",
        "\"unset\" means the key may be left out (its meaning is given). `--set section.key=value`",
        "overrides any key of a table section from the command line.",
        "",
    ]
    tables = dict(SECTIONS, **TABLE_ARRAYS)
    for name, cls in tables.items():
        head = f"[[{name}]]" if name in TABLE_ARRAYS else f"[{name}]"
        note = " (optional section)" if name in OPTIONAL_SECTIONS else (" (array of tables)" if name in TABLE_ARRAYS else "")
        out += [f"## `{head}`{note}", "", (cls.__doc__ or "").strip().split("\n")[0], ""]
        out += ["| key | unit | default | meaning |", "|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            unit = f.metadata.get("unit") or "-"
            out.append(f"| `{f.name}` | {unit} | {_default_text(f)} | {f.metadata.get('doc', '')} |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(reference_markdown(), end="")
