"""Value checks shared by the configuration and the engine's dataclasses.

Each check takes ``(value, key)`` and returns the value in its canonical form (floats for numbers)
or raises :class:`granwarp.errors.ConfigError` with one line naming ``key`` and what is expected.
:func:`setting` declares a dataclass field once with its default, check, unit and meaning;
:func:`check_fields` runs the checks of a dataclass instance.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math

from .errors import ConfigError

#: marks a setting without default (the key must be given)
REQUIRED = dataclasses.MISSING


def _num(v, key):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{key} must be a number (got {v!r})")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{key} must be finite (got {v})")
    return v


def number(v, key):
    return _num(v, key)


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


def unit_interval(v, key):
    v = _num(v, key)
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"{key} must lie in [0, 1] (got {v:g})")
    return v


def below_one(v, key):
    v = _num(v, key)
    if not 0.0 <= v < 1.0:
        raise ConfigError(f"{key} must lie in [0, 1) (got {v:g})")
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

    check.__doc__ = f"an integer >= {low}"
    return check


def seed_list(v, key):
    """A non-empty list of distinct integers >= 0."""
    if not isinstance(v, (list, tuple)) or not v:
        raise ConfigError(f"{key} must be a non-empty list of seeds, integers >= 0 (got {v!r})")
    seeds = [integer_ge(0)(x, f"{key}[{k}]") for k, x in enumerate(v)]
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{key} lists a seed twice (got {seeds}): each world needs its own")
    return seeds


#: the keys ``ensemble.vary`` may vary across worlds
VARIABLE_KEYS = ("plate.velocity", "material.tensile_strength", "material.shear_strength", "material.fracture_energy")


def vary_table(v, key):
    """One key of :data:`VARIABLE_KEYS` with a non-empty list of distinct positive values."""
    if not isinstance(v, dict) or len(v) != 1:
        raise ConfigError(f'{key} must be a table of one key, e.g. {{ "plate.velocity" = [0.5, 0.25] }} (got {v!r})')
    (name, values), = v.items()
    if name not in VARIABLE_KEYS:
        raise ConfigError(f"{key}: '{name}' cannot be varied across worlds; one of: {', '.join(VARIABLE_KEYS)}")
    if not isinstance(values, (list, tuple)) or not values:
        raise ConfigError(f"{key}.{name} must be a non-empty list of values (got {values!r})")
    out = [positive(x, f"{key}.{name}[{k}]") for k, x in enumerate(values)]
    if len(set(out)) != len(out):
        raise ConfigError(f"{key}.{name} lists a value twice (got {out})")
    return {name: out}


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

    check.__doc__ = "one of " + ", ".join(f'"{o}"' for o in options)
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


def zero_if_none(v, key):
    """A number >= 0, with None (from the Python API; TOML has no null) read as 0 (off)."""
    return 0.0 if v is None else non_negative(v, key)


def optional(check):
    """``check`` that also lets None (unset) and "auto" through."""

    def inner(v, key):
        if v is None or v == "auto":
            return None if v is None else "auto"
        return check(v, key)

    inner.__doc__ = check.__doc__
    return inner


def positive_or_list(v, key):
    if isinstance(v, (list, tuple)):
        if not v:
            raise ConfigError(f"{key} must not be empty")
        return [positive(x, f"{key}[{k}]") for k, x in enumerate(v)]
    return positive(v, key)


def setting(default=REQUIRED, check=None, unit: str = "", doc: str = ""):
    """A dataclass field declared once: its ``default`` (REQUIRED: none), the ``check`` that
    validates a given value, its ``unit`` (SI, "" for none) and its meaning ``doc``. Mutable defaults
    are copied per instance."""
    meta = {"check": check, "unit": unit, "doc": doc}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def check_fields(obj, prefix: str) -> None:
    """Run the declared check of every field of the dataclass ``obj`` (ConfigError names ``prefix.field``)."""
    for f in dataclasses.fields(obj):
        check = f.metadata.get("check")
        if check is not None:
            setattr(obj, f.name, check(getattr(obj, f.name), f"{prefix}.{f.name}"))
