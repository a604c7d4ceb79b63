"""TOML configuration: schema, defaults, validation with one-line errors, overrides, writing.

Every value is checked before anything runs; a mistake raises :class:`ConfigError` whose message
names the key (``section.key``) and says what is expected. Unknown sections and keys are refused with
a did-you-mean suggestion.
"""

from __future__ import annotations

import copy
import difflib
import math
import os
import tomllib
from pathlib import Path

from .errors import ConfigError

_REQUIRED = object()


def _num(v, key):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{key} must be a number (got {v!r})")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{key} must be finite (got {v})")
    return v


def positive(v, key):
    v = _num(v, key)
    if v <= 0.0:
        raise ConfigError(f"{key} must be positive (got {v:g})")
    return v


def non_negative(v, key):
    v = _num(v, key)
    if v < 0.0:
        raise ConfigError(f"{key} must be >= 0 (got {v:g})")
    return v


def number(v, key):
    return _num(v, key)


def unit_interval(v, key):
    v = _num(v, key)
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"{key} must lie in [0, 1] (got {v:g})")
    return v


def restitution(v, key):
    v = _num(v, key)
    if not 0.0 < v <= 1.0:
        raise ConfigError(f"{key} must lie in (0, 1] (got {v:g})")
    return v


def poisson(v, key):
    v = _num(v, key)
    if not -1.0 < v < 0.5:
        raise ConfigError(f"{key} must lie in (-1, 0.5) (got {v:g})")
    return v


def beam_poisson(v, key):
    v = _num(v, key)
    if not v > -1.0:
        raise ConfigError(f"{key} must be > -1 (got {v:g})")
    return v


def boolean(v, key):
    if not isinstance(v, bool):
        raise ConfigError(f"{key} must be true or false (got {v!r})")
    return v


def integer_ge(low):
    def check(v, key):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{key} must be an integer (got {v!r})")
        if v < low:
            raise ConfigError(f"{key} must be >= {low} (got {v})")
        return v

    return check


def string(v, key):
    if not isinstance(v, str):
        raise ConfigError(f"{key} must be a string (got {v!r})")
    return v


def choice(*options):
    def check(v, key):
        if v not in options:
            hint = difflib.get_close_matches(str(v), options, n=1)
            extra = f"; did you mean '{hint[0]}'?" if hint else ""
            raise ConfigError(f"{key} must be one of {', '.join(map(repr, options))} (got {v!r}){extra}")
        return v

    return check


def vec3(v, key):
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ConfigError(f"{key} must be a list of 3 numbers [x, y, z] (got {v!r})")
    return [_num(x, f"{key}[{k}]") for k, x in enumerate(v)]


def vec3_or_list(v, key):
    """One [x, y, z] or a list of them."""
    if isinstance(v, (list, tuple)) and v and all(isinstance(x, (list, tuple)) for x in v):
        return [vec3(x, f"{key}[{k}]") for k, x in enumerate(v)]
    return vec3(v, key)


def vec3_list(v, key):
    if not isinstance(v, (list, tuple)) or not v:
        raise ConfigError(f"{key} must be a non-empty list of [x, y, z] (got {v!r})")
    if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v) and len(v) == 3:
        return [vec3(v, key)]
    return [vec3(x, f"{key}[{k}]") for k, x in enumerate(v)]


def dt_value(v, key):
    if v == "auto":
        return v
    if isinstance(v, str):
        raise ConfigError(f"{key} must be \"auto\" or a positive number of seconds (got {v!r})")
    return positive(v, key)


def block_count(v, key):
    """``"auto"`` or a whole number of blocks >= 1 (``2e7`` is taken as 20000000)."""
    if v == "auto":
        return v
    if isinstance(v, str):
        raise ConfigError(f"{key} must be \"auto\" or a whole number of blocks (got {v!r})")
    v = _num(v, key)
    if v < 1.0 or v != math.floor(v):
        raise ConfigError(f"{key} must be \"auto\" or a whole number of blocks >= 1 (got {v:g})")
    return int(v)


def optional(check):
    def inner(v, key):
        if v is None or v == "auto":
            return None if v is None else "auto"
        return check(v, key)

    return inner


def positive_or_list(v, key):
    if isinstance(v, (list, tuple)):
        if not v:
            raise ConfigError(f"{key} must not be empty")
        return [positive(x, f"{key}[{k}]") for k, x in enumerate(v)]
    return positive(v, key)


#: section -> key -> (validator, default); _REQUIRED marks keys without default
SCHEMA = {
    "simulation": {
        "device": (string, "cpu"),
        "dt": (dt_value, "auto"),
        "dt_safety": (positive, 0.3),
        "duration": (positive, _REQUIRED),
        "gravity": (vec3, [0.0, 0.0, -9.81]),
        "seed": (integer_ge(0), 0),
        "output_interval": (optional(positive), None),
        "damping": (unit_interval, 0.0),
        "mass_scaling": (positive, 1.0),
        "block_contact": (boolean, True),
        "cuda_graph": (boolean, True),
        # most blocks (tets) a run may have, checked on an estimate before meshing; "auto": what the
        # free memory holds (granwarp.scene_checks.default_max_blocks)
        "max_blocks": (block_count, "auto"),
    },
    "material": {
        "density": (positive, 2400.0),
        "young": (positive, 30.0e9),
        "poisson": (poisson, 0.2),
        "tensile_strength": (positive, 3.0e6),
        "shear_strength": (positive, 9.0e6),
        "friction": (non_negative, 0.5),
        "restitution": (restitution, 0.5),
        "contact_stiffness": (optional(positive), None),
        "shear_stiffness_ratio": (optional(non_negative), None),
        "beam_damping": (unit_interval, 0.05),
        "unbreakable": (boolean, False),
        # beam parameters from a calibration (granwarp calibrate); None: the beams use young, poisson, strengths
        "calibrated": (boolean, False),
        "beam_young": (optional(positive), None),
        "beam_poisson": (optional(beam_poisson), None),
        "beam_tensile_strength": (optional(positive), None),
        "beam_shear_strength": (optional(positive), None),
    },
    "grains": {
        "shape": (choice("sphere", "file"), "sphere"),
        "diameter": (positive, 0.04),
        "mesh_size": (positive, 0.005),
        "mesh_file": (optional(string), None),
        "centers": (optional(vec3_list), None),
        "velocity": (vec3_or_list, [0.0, 0.0, 0.0]),
        "angular_velocity": (vec3_or_list, [0.0, 0.0, 0.0]),
        "orientation": (choice("random", "identity"), "random"),
        "settle": (boolean, False),
    },
    "output": {
        "frames": (integer_ge(0), 10),
        "beams_in_frames": (boolean, True),
        # s of simulated time between checkpoints (DIR/checkpoint.npz); unset: only at the end
        "checkpoint_interval": (positive, None),
    },
    # optional sections (None when absent)
    "container": {
        "kind": (choice("box"), "box"),
        "lower": (vec3, _REQUIRED),
        "upper": (vec3, _REQUIRED),
        "friction": (non_negative, 0.5),
        "stiffness": (optional(positive), None),
    },
    "plate": {
        "axis": (choice("x", "y", "z"), "z"),
        "position": (optional(number), "auto"),
        "velocity": (positive, _REQUIRED),
        "ramp_time": (non_negative, 0.0),
        "stop_force": (optional(positive), None),
        "stop_displacement": (optional(positive), None),
        "friction": (non_negative, 0.5),
        "stiffness": (optional(positive), None),
        "area": (optional(positive), None),
    },
    "packing": {
        "kind": (choice("deposit"), "deposit"),
        "count": (integer_ge(1), _REQUIRED),
        "diameters": (optional(positive_or_list), None),
        "friction": (non_negative, 0.3),
        "restitution": (restitution, 0.3),
        "settle_energy": (positive, 1.0e-4),
        "max_time": (positive, 5.0),
    },
}

#: sections that may be left out entirely (resolved to None)
OPTIONAL_SECTIONS = ("container", "plate", "packing")

#: arrays of tables: name -> key -> (validator, default)
TABLE_ARRAYS = {
    "walls": {
        "point": (vec3, _REQUIRED),
        "normal": (vec3, _REQUIRED),
        "friction": (non_negative, 0.5),
        "stiffness": (optional(positive), None),
        "name": (optional(string), None),
    },
    "measuring_points": {
        "name": (string, _REQUIRED),
        "center": (vec3, _REQUIRED),
        "radius": (positive, _REQUIRED),
        "wall": (string, "base"),
    },
}


def _unknown(key, options, where):
    hint = difflib.get_close_matches(key, list(options), n=1)
    extra = f"; did you mean '{hint[0]}'?" if hint else f"; known: {', '.join(sorted(options))}"
    return ConfigError(f"unknown key '{where}{key}'{extra}")


def _validate_table(table, schema, where):
    if not isinstance(table, dict):
        raise ConfigError(f"{where.rstrip('.')} must be a table")
    out = {}
    for key in table:
        if key not in schema:
            raise _unknown(key, schema, where)
    for key, (check, default) in schema.items():
        name = f"{where}{key}"
        if key in table:
            out[key] = check(table[key], name)
        elif default is _REQUIRED:
            raise ConfigError(f"missing key '{name}': add it to the [{where.rstrip('.')}] section")
        else:
            out[key] = copy.deepcopy(default)
    return out


def validate(raw: dict) -> dict:
    """Return the resolved configuration (defaults filled in) or raise ConfigError."""
    if not isinstance(raw, dict):
        raise ConfigError("the configuration must be a TOML table")
    known = set(SCHEMA) | set(TABLE_ARRAYS)
    for section in raw:
        if section not in known:
            hint = difflib.get_close_matches(section, sorted(known), n=1)
            extra = f"; did you mean '{hint[0]}'?" if hint else ""
            raise ConfigError(f"unknown section '[{section}]'{extra}")
    cfg = {}
    for section, schema in SCHEMA.items():
        if section in OPTIONAL_SECTIONS and raw.get(section) is None:
            cfg[section] = None
            continue
        if section not in raw and any(d is _REQUIRED for _, d in schema.values()):
            raise ConfigError(f"missing section [{section}]")
        cfg[section] = _validate_table(raw.get(section, {}), schema, f"{section}.")
    for name, schema in TABLE_ARRAYS.items():
        items = raw.get(name, [])
        if not isinstance(items, list):
            raise ConfigError(f"{name} must be an array of tables ([[{name}]])")
        cfg[name] = [_validate_table(t, schema, f"{name}[{k}].") for k, t in enumerate(items)]
    _cross_check(cfg)
    return cfg


def grain_diameters(cfg) -> list:
    """The distinct grain diameters of a resolved configuration (m)."""
    pk = cfg.get("packing")
    if pk is not None and pk["diameters"] is not None:
        d = pk["diameters"]
        return sorted(set(d if isinstance(d, list) else [d]))
    return [cfg["grains"]["diameter"]]


def _cross_check(cfg):
    g = cfg["grains"]
    pk = cfg["packing"]
    box = cfg["container"]
    for d in grain_diameters(cfg):
        if g["mesh_size"] >= d:
            where = "packing.diameters" if pk is not None and pk["diameters"] is not None else "grains.diameter"
            raise ConfigError(f"grains.mesh_size ({g['mesh_size']:g} m) must be smaller than {where} ({d:g} m)")
    if g["shape"] == "file" and not g["mesh_file"]:
        raise ConfigError("grains.mesh_file is required when grains.shape = \"file\"")
    if box is not None:
        lo, hi = box["lower"], box["upper"]
        for k, axis in enumerate("xyz"):
            if not hi[k] > lo[k]:
                raise ConfigError(f"container.upper[{k}] ({hi[k]:g}) must exceed container.lower[{k}] ({lo[k]:g}) along {axis}")
    if pk is not None:
        if g["centers"] is not None:
            raise ConfigError("give either grains.centers or a [packing] section, not both")
        if box is None:
            raise ConfigError("[packing] needs a [container] to deposit the grains into")
        if g["shape"] != "sphere":
            raise ConfigError('[packing] deposits spheres: set grains.shape = "sphere"')
        d_max = max(grain_diameters(cfg))
        for k, axis in enumerate("xyz"):
            if k != 2 and box["upper"][k] - box["lower"][k] < d_max:
                raise ConfigError(f"container is narrower along {axis} than the largest grain ({d_max:g} m)")
    elif g["centers"] is None:
        raise ConfigError("missing key 'grains.centers': add the grain centers, or a [packing] section to deposit them")
    if g["settle"] and box is None and not any(w["normal"][2] > 0 and abs(w["normal"][0]) + abs(w["normal"][1]) == 0 for w in cfg["walls"]):
        raise ConfigError("grains.settle lowers the grains onto a floor: add a [container] or a [[walls]] entry with normal [0, 0, 1]")
    pl = cfg["plate"]
    if pl is not None and box is not None and pl["axis"] != "z":
        raise ConfigError('plate.axis must be "z" with a [container] (the box is open at the top); use [[walls]] for other rigs')
    from .packing import BOX_WALL_NAMES

    reserved = set(BOX_WALL_NAMES if box is not None else ()) | ({"plate"} if pl is not None else set())
    for k, w in enumerate(cfg["walls"]):
        if w["name"] in reserved:
            raise ConfigError(f"walls[{k}].name '{w['name']}' is taken by the container or the plate; choose another name")
    if pk is not None and isinstance(pk["diameters"], list) and len(pk["diameters"]) > pk["count"]:
        raise ConfigError(
            f"packing.diameters has {len(pk['diameters'])} values for packing.count = {pk['count']} grains: "
            "give at most one per grain"
        )
    if pl is not None:
        if box is not None and pl["position"] != "auto":
            k = "xyz".index(pl["axis"])
            if not box["lower"][k] < pl["position"]:
                raise ConfigError(f"plate.position ({pl['position']:g} m) must lie above container.lower[{k}]")
    wall_names = {w["name"] for w in cfg["walls"] if w["name"]} | ({"base"} if box is not None else set())
    seen = set()
    for k, mp in enumerate(cfg["measuring_points"]):
        if mp["name"] in seen:
            raise ConfigError(f"measuring_points[{k}].name '{mp['name']}' is used twice")
        seen.add(mp["name"])
        if mp["wall"] not in wall_names:
            known = ", ".join(sorted(wall_names)) or "none: add a [container] or name a [[walls]] entry"
            raise ConfigError(f"measuring_points[{k}].wall '{mp['wall']}' is not a wall of this scene (walls: {known})")
    n = pk["count"] if pk is not None else len(g["centers"])
    for key in ("velocity", "angular_velocity"):
        v = g[key]
        if v and isinstance(v[0], list) and len(v) != n:
            raise ConfigError(f"grains.{key} has {len(v)} entries but the scene has {n} grains: give one [x, y, z] or one per grain")
    for k, w in enumerate(cfg["walls"]):
        if math.hypot(*w["normal"]) == 0.0:
            raise ConfigError(f"walls[{k}].normal must be a non-zero vector")
    sim = cfg["simulation"]
    if sim["output_interval"] is not None and sim["output_interval"] > sim["duration"]:
        raise ConfigError(
            f"simulation.output_interval ({sim['output_interval']:g} s) exceeds simulation.duration ({sim['duration']:g} s)"
        )
    dev = sim["device"]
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


def load_config(path, overrides=None) -> dict:
    """Read a TOML file, apply ``--set`` style overrides, validate; return the resolved dict."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    cfg = validate(apply_overrides(raw, overrides))
    g = cfg["grains"]
    if g["mesh_file"] and not os.path.isabs(g["mesh_file"]):
        g["mesh_file"] = str((path.parent / g["mesh_file"]).resolve())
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
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(cfg: dict) -> str:
    """Serialize a resolved configuration to TOML (keys whose value is None are left out)."""
    lines = []
    for section, table in cfg.items():
        if isinstance(table, dict):
            lines.append(f"[{section}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
            lines.append("")
    for section, items in cfg.items():
        if isinstance(items, list):
            for t in items:
                lines.append(f"[[{section}]]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in t.items() if v is not None]
                lines.append("")
    return "\n".join(lines)
