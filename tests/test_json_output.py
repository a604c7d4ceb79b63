"""Every JSON file granwarp writes is strict JSON: NaN and infinities are ``null``, never bare words."""

import json
import math
import textwrap

import numpy as np
import pytest

from granwarp.cli import main
from granwarp.output import strict_json, write_json


def _strict_loads(text):
    """``json.loads`` that raises on NaN, Infinity and -Infinity, as strict JSON readers do."""

    def refuse(word):
        raise ValueError(f"not strict JSON: {word}")

    return json.loads(text, parse_constant=refuse)


def test_write_json_writes_non_finite_as_null(tmp_path):
    """Write NaN and +-inf (Python, numpy scalars, inside arrays and nested dicts); check null and a strict parse."""
    data = {
        "nan": float("nan"),
        "inf": math.inf,
        "minus_inf": -math.inf,
        "np_nan": np.float32("nan"),
        "np_inf": np.float64("-inf"),
        "array": np.array([1.5, np.nan, np.inf]),
        "nested": {"list": [1, (2.0, float("nan"))], "ok": np.int64(3)},
        "fine": 0.25,
    }
    path = tmp_path / "x.json"
    write_json(path, data)
    back = _strict_loads(path.read_text())
    assert back == {
        "nan": None,
        "inf": None,
        "minus_inf": None,
        "np_nan": None,
        "np_inf": None,
        "array": [1.5, None, None],
        "nested": {"list": [1, [2.0, None]], "ok": 3},
        "fine": 0.25,
    }


def test_strict_json_keeps_finite_values_exact():
    """Check that finite floats survive strict_json bit for bit."""
    values = [0.1, 1e-300, -2.5e300, np.float64(1 / 3)]
    assert _strict_loads(strict_json(values)) == [float(v) for v in values]


# a grain at rest without gravity: nothing goes in, so the energy balance error is NaN
AT_REST = """
[simulation]
device = "cpu"
duration = 2.0e-7
dt = 2.5e-8
gravity = [0.0, 0.0, 0.0]
[grains]
diameter = 0.02
mesh_size = 0.008
centers = [[0.0, 0.0, 0.05]]
[output]
frames = 0
"""


def test_summary_json_is_strict(tmp_path):
    """Run a grain at rest (energy balance error NaN); check summary.json parses strictly with null there."""
    config = tmp_path / "rest.toml"
    config.write_text(textwrap.dedent(AT_REST))
    assert main(["run", str(config), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    summary = _strict_loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["energy_balance_error"] is None
    assert summary["steps"] == 8


def test_calibration_cache_is_strict(tmp_path):
    """Write a calibration cache entry holding NaN; check it parses strictly."""
    from granwarp.calibration.cache import write_result

    path = tmp_path / "calibration_x.json"
    write_result(path, "key", {"beam_young": 1.0e10, "scatter": float("nan")})
    assert _strict_loads(path.read_text()) == {"key": "key", "result": {"beam_young": 1.0e10, "scatter": None}}


@pytest.mark.parametrize("word", ["NaN", "Infinity", "-Infinity"])
def test_strict_loads_refuses_bare_words(word):
    """Check that the strict parser used here rejects each bare non-finite word (so the tests above can fail)."""
    with pytest.raises(ValueError, match="not strict JSON"):
        _strict_loads(f'{{"x": {word}}}')
