"""Tests for granwarp.postprocess: fragments and sieving of arrays, of a run folder and of a Simulation."""

from __future__ import annotations

import argparse
import itertools
import json
import textwrap

import helpers  # noqa: F401  (quiet Warp)
import numpy as np
import pytest

from granwarp.cli.sieve import add_sieve_parser, cmd_sieve
from granwarp.errors import ConfigError, GranwarpError
from granwarp.output import read_frame, write_frame, write_pvd
from granwarp.postprocess import (
    analyze_fragments,
    fragment_labels,
    grain_size,
    postprocess_run,
    sieve_frame,
)

DENSITY = 2500.0
APERTURES = [10.0, 16.0, 25.0]  # mm


# ----------------------------------------------------------------------------------
# A tiny run folder: two boxes of Kuhn tets, the upper one cut in two halves
# ----------------------------------------------------------------------------------


def kuhn_box(n, size, origin):
    """Block vertices (T, 4, 3) of a box split into n[0] x n[1] x n[2] cells of 6 Kuhn tets each."""
    axes = [np.linspace(0.0, s, k + 1) for s, k in zip(size, n)]
    cells = []
    for i, j, k in itertools.product(*(range(m) for m in n)):
        lo = np.array([axes[0][i], axes[1][j], axes[2][k]])
        hi = np.array([axes[0][i + 1], axes[1][j + 1], axes[2][k + 1]])
        for perm in itertools.permutations(range(3)):
            corner = lo.copy()
            tet = [corner.copy()]
            for a in perm:
                corner[a] = hi[a]
                tet.append(corner.copy())
            cells.append(tet)
    return np.asarray(cells) + np.asarray(origin)


def face_beams(verts):
    """(B, 2) pairs of tets sharing a face (found by their rounded vertex coordinates)."""
    keys = {}
    pairs = []
    for t, tet in enumerate(verts):
        pts = [tuple(np.round(p, 9)) for p in tet]
        for face in itertools.combinations(pts, 3):
            key = tuple(sorted(face))
            if key in keys:
                pairs.append((keys[key], t))
            else:
                keys[key] = t
    return np.asarray(pairs, dtype=np.int64)


def two_boxes():
    """Two 30 x 20 x 10 mm boxes (grain 0 at the bottom, grain 1 on top), face beams, a cut.

    The cut breaks every beam of grain 1 across the plane x = 15 mm, so grain 1 falls into
    two 15 x 20 x 10 mm halves (L, I, S = 20, 15, 10 mm); grain 0 stays whole (30, 20, 10).
    """
    size = (0.030, 0.020, 0.010)
    b0 = kuhn_box((2, 1, 1), size, (0.0, 0.0, 0.0))
    b1 = kuhn_box((2, 1, 1), size, (0.0, 0.0, 0.050))
    verts = np.concatenate([b0, b1])
    grain = np.repeat([0, 1], len(b0))
    beams = face_beams(verts)
    cx = verts.mean(axis=1)[:, 0]
    i, j = beams[:, 0], beams[:, 1]
    cut = (grain[i] == 1) & ((cx[i] < 0.015) != (cx[j] < 0.015))
    assert cut.any() and not (grain[i] != grain[j]).any()
    return verts, grain, beams, ~cut


def moved(verts, grain):
    """The boxes after 'the impact': grain 1's halves pulled apart and dropped below grain 0."""
    out = verts.copy()
    cx = verts.mean(axis=1)[:, 0]
    g1 = grain == 1
    out[g1] += np.array([0.0, 0.0, -0.100])
    out[g1 & (cx < 0.015)] += np.array([-0.005, 0.0, 0.0])
    out[g1 & (cx >= 0.015)] += np.array([0.005, 0.0, 0.0])
    return out


def make_run(root, beams_in_frames=True):
    """Write config.toml, frames/frame_00000.vtu (intact), frame_00001.vtu (cut, moved), frames.pvd."""
    verts, grain, beams, intact = two_boxes()
    run = root / "run"
    (run / "frames").mkdir(parents=True)
    (run / "config.toml").write_text(
        f"[material]\ndensity = {DENSITY}\n\n[output]\nframes = 2\nbeams_in_frames = {str(beams_in_frames).lower()}\n"
    )
    states = [(verts, np.ones(len(beams), bool)), (moved(verts, grain), intact)]
    entries = []
    for k, (v, ok) in enumerate(states):
        name = f"frames/frame_{k:05d}.vtu"
        data = {"grain": grain.astype(np.int32), "velocity": np.zeros((len(v), 3))}
        lines = beams[ok] if beams_in_frames else None
        write_frame(run / name, v, data, lines, v.mean(axis=1) if beams_in_frames else None)
        entries.append((1e-3 * k, name))
    write_pvd(run / "frames.pvd", entries)
    return run, verts, grain, beams, intact


def grain_centers(verts, grain):
    vol = np.abs(np.einsum("ni,ni->n", np.cross(verts[:, 1] - verts[:, 0], verts[:, 2] - verts[:, 0]),
                           verts[:, 3] - verts[:, 0])) / 6.0
    c = verts.mean(axis=1)
    return np.stack([np.bincount(grain, vol * c[:, k]) / np.bincount(grain, vol) for k in range(3)], axis=1)


# ----------------------------------------------------------------------------------
# Arrays
# ----------------------------------------------------------------------------------


def test_analyze_fragments_sieves_the_halves(tmp_path):
    """Check that the cut box gives 3 fragments and the hand-computed passing percentages per layer."""
    verts, grain, beams, intact = two_boxes()
    s = analyze_fragments(
        moved(verts, grain), grain, grain_centers(verts, grain), DENSITY, beams, intact,
        tmp_path, layers=2, apertures_mm=APERTURES, d0=0.030,
    )
    assert s["fragment_count"] == 3
    assert s["broken_grains"] == 1
    assert s["percent_passing_10mm"] == pytest.approx(0.0)
    assert s["percent_passing_16mm"] == pytest.approx(50.0)
    assert s["percent_passing_25mm"] == pytest.approx(100.0)
    assert s["largest_fragment_fraction"] == pytest.approx(0.5)
    assert s["fragment_mass"] == pytest.approx(2 * DENSITY * 0.03 * 0.02 * 0.01)
    assert s["sieve_layer_mass"] == pytest.approx([DENSITY * 6e-6, DENSITY * 6e-6])
    assert s["t10"] == pytest.approx(0.0) and s["t10_by_layer"] == pytest.approx([0.0, 0.0])
    assert s["sieve_rule"] == "intermediate" and s["sieve_layers"] == 2

    rows = np.genfromtxt(tmp_path / "fragments.csv", delimiter=",", names=True)
    assert len(rows) == 3
    dims = np.stack([rows["L"], rows["I"], rows["S"]], axis=1)
    order = np.argsort(rows["grain"], kind="stable")
    np.testing.assert_allclose(dims[order], [[0.03, 0.02, 0.01], [0.02, 0.015, 0.01], [0.02, 0.015, 0.01]], atol=1e-12)
    # the layer is the *initial* one: grain 1 started on top although it now lies below grain 0
    assert list(rows["layer"][order]) == [0, 1, 1]
    sv = np.genfromtxt(tmp_path / "sieve.csv", delimiter=",", names=True)
    np.testing.assert_allclose(sv["percent_passing_layer_0"], [0, 0, 100])
    np.testing.assert_allclose(sv["percent_passing_layer_1"], [0, 100, 100])
    assert (tmp_path / "sieve.png").stat().st_size > 1000


def test_bed_layers_sieve_the_fragments_where_they_lie(tmp_path):
    """Check that the height layers of the bed after loading hold grain 1's halves at the bottom and
    grain 0 on top (it started on top of grain 0), in sieve_by_height.csv and the summary."""
    verts, grain, beams, intact = two_boxes()
    s = analyze_fragments(
        moved(verts, grain), grain, grain_centers(verts, grain), DENSITY, beams, intact,
        tmp_path, layers=2, apertures_mm=APERTURES, d0=0.030,
    )
    assert s["sieve_height_layer_mass"] == pytest.approx([DENSITY * 6e-6, DENSITY * 6e-6])
    sv = np.genfromtxt(tmp_path / "sieve_by_height.csv", delimiter=",", names=True)
    np.testing.assert_allclose(sv["percent_passing"], np.genfromtxt(tmp_path / "sieve.csv", delimiter=",", names=True)["percent_passing"])
    # by height the layers swap: the cut halves (grain 1) lie in the bottom band now
    np.testing.assert_allclose(sv["percent_passing_layer_0"], [0, 100, 100])
    np.testing.assert_allclose(sv["percent_passing_layer_1"], [0, 0, 100])


def test_bed_layers_bands_and_a_flat_bed():
    """Check the bands of bed_layers (bottom 0, the top point in the top band, clipped) and that a
    bed of no height puts everything in layer 0."""
    from granwarp.fragments import bed_layers

    np.testing.assert_array_equal(bed_layers([0.0, 0.29, 0.31, 0.99, 1.0, 1.2, -0.1], 0.0, 1.0, 3), [0, 0, 0, 2, 2, 2, 0])
    np.testing.assert_array_equal(bed_layers([0.34, 0.5], 0.0, 1.0, 3), [1, 1])
    np.testing.assert_array_equal(bed_layers([0.5, 0.5], 0.5, 0.5, 3), [0, 0])
    assert bed_layers([], 0.0, 1.0).shape == (0,)


def test_d0_defaults_to_largest_grain_size(tmp_path):
    """Check that d0 defaults to the largest grain's L and that grain_size measures each grain."""
    verts, grain, beams, intact = two_boxes()
    np.testing.assert_allclose(grain_size(verts, grain), [0.03, 0.03], atol=1e-12)
    s = analyze_fragments(verts, grain, grain_centers(verts, grain), DENSITY, beams, intact, None)
    assert s["t10_d0"] == pytest.approx(0.03)
    assert not list(tmp_path.iterdir())  # out_dir=None writes nothing


def test_fragment_labels_follow_intact_beams():
    """Check that fragment_labels gives the connected components over the intact beams only."""
    beams = np.array([[0, 1], [1, 2], [3, 4], [2, 3]])
    labels = fragment_labels(6, beams, [1, 1, 1, 0])
    assert labels.tolist() == [0, 0, 0, 1, 1, 2]
    assert fragment_labels(3, np.zeros((0, 2), int), np.zeros(0, bool)).tolist() == [0, 1, 2]


@pytest.mark.parametrize("kwargs,needle", [
    ({"apertures_mm": [1.0, -2.0]}, "apertures"),
    ({"apertures_mm": []}, "apertures"),
    ({"layers": 0}, "layers"),
    ({"rule": "biggest"}, "rule"),
    ({"d0": -1.0}, "d0"),
])
def test_analyze_fragments_rejects_bad_options(kwargs, needle):
    """Check that bad sieve options raise a ConfigError naming the option."""
    verts, grain, beams, intact = two_boxes()
    with pytest.raises(ConfigError, match=needle):
        analyze_fragments(verts, grain, grain_centers(verts, grain), DENSITY, beams, intact, None, **kwargs)


# ----------------------------------------------------------------------------------
# A saved run folder
# ----------------------------------------------------------------------------------


def test_read_frame_recovers_blocks_grains_and_intact_beams(tmp_path):
    """Check that read_frame gives back the vertices, grains and intact beams written by write_frame."""
    run, verts, grain, beams, intact = make_run(tmp_path)
    v, fields, b = read_frame(run / "frames/frame_00001.vtu")
    np.testing.assert_array_equal(v, moved(verts, grain))
    np.testing.assert_array_equal(fields["grain"], grain)
    np.testing.assert_array_equal(b, beams[intact])


def test_sieve_frame_reproduces_analyze_fragments(tmp_path):
    """Check that sieve_frame on the saved last frame gives what analyze_fragments gives from the arrays."""
    run, verts, grain, beams, intact = make_run(tmp_path)
    ref_dir = tmp_path / "ref"
    ref = analyze_fragments(
        moved(verts, grain), grain, grain_centers(verts, grain), DENSITY, beams, intact,
        ref_dir, layers=2, apertures_mm=APERTURES,
        d0=float(grain_size(verts, grain).max()),
    )
    s = sieve_frame(run, layers=2, apertures_mm=APERTURES)
    assert s.pop("frame") == 1 and s.pop("frame_file") == "frames/frame_00001.vtu"
    assert s.pop("frame_time") == pytest.approx(1e-3)
    assert s == ref
    for name in ("fragments.csv", "sieve.csv"):  # the default folder is DIR/sieve_frame_N
        assert (run / "sieve_frame_1" / name).read_text() == (ref_dir / name).read_text()
    assert (run / "sieve_frame_1" / "sieve.png").is_file()
    # frame -1 is the last one; frame 0 is the intact pair
    assert sieve_frame(run, frame=-1, layers=2, apertures_mm=APERTURES, out_dir=tmp_path / "last")["fragment_count"] == 3
    first = sieve_frame(run, frame=0, layers=2, apertures_mm=APERTURES, out_dir=tmp_path / "first")
    assert first["fragment_count"] == 2 and first["broken_grains"] == 0
    assert first["percent_passing_16mm"] == pytest.approx(0.0)


def test_sieve_frame_takes_layers_from_the_first_frame(tmp_path):
    """Check that the layers come from frame 0 and from the frame itself when frame 0 is gone."""
    run, *_ = make_run(tmp_path)
    s = sieve_frame(run, layers=2, apertures_mm=APERTURES, out_dir=tmp_path / "a")
    assert s["t10_by_layer"] == [0.0, 0.0]
    rows = np.genfromtxt(tmp_path / "a/fragments.csv", delimiter=",", names=True)
    assert sorted(zip(rows["grain"], rows["layer"])) == [(0, 0), (1, 1), (1, 1)]
    (run / "frames/frame_00000.vtu").unlink()
    sieve_frame(run, layers=2, apertures_mm=APERTURES, out_dir=tmp_path / "b")
    rows = np.genfromtxt(tmp_path / "b/fragments.csv", delimiter=",", names=True)
    assert sorted(zip(rows["grain"], rows["layer"])) == [(0, 1), (1, 0), (1, 0)]  # grain 1 now lies lower


def _sieve_args(*argv):
    parser = argparse.ArgumentParser()
    add_sieve_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["sieve", *argv])


def test_cmd_sieve_writes_outputs(tmp_path, capsys):
    """Check that cmd_sieve returns 0, writes the three files into --out and reports on one line."""
    run, *_ = make_run(tmp_path)
    args = _sieve_args(str(run), "--frame", "1", "--layers", "2", "--apertures", "10,16,25", "--out", str(tmp_path / "o"))
    assert args.func is cmd_sieve
    assert cmd_sieve(args) == 0
    for name in ("fragments.csv", "sieve.csv", "sieve.png"):
        assert (tmp_path / "o" / name).is_file()
    err = capsys.readouterr().err.strip()
    assert "3 fragments" in err and len(err.splitlines()) == 1


def _no_frames(root):
    run = root / "nf"
    run.mkdir()
    (run / "config.toml").write_text("[material]\ndensity = 2500.0\n")
    return run


def _empty_pvd(root):
    run = _no_frames(root)
    write_pvd(run / "frames.pvd", [])
    return run


def _no_beams(root):
    return make_run(root, beams_in_frames=False)[0]


def _no_config(root):
    run, *_ = make_run(root)
    (run / "config.toml").unlink()
    return run


CMD_ERRORS = [
    ("missing dir", lambda r: r / "nope", (), "DIR"),
    ("no frames", _no_frames, (), "frames.pvd"),
    ("empty pvd", _empty_pvd, (), "frames.pvd"),
    ("bad frame", lambda r: make_run(r)[0], ("--frame", "2"), "--frame"),
    ("bad negative frame", lambda r: make_run(r)[0], ("--frame", "-3"), "--frame"),
    ("bad apertures", lambda r: make_run(r)[0], ("--apertures", "1,abc"), "--apertures"),
    ("negative aperture", lambda r: make_run(r)[0], ("--apertures", "1,-2"), "--apertures"),
    ("empty apertures", lambda r: make_run(r)[0], ("--apertures", ","), "--apertures"),
    ("bad layers", lambda r: make_run(r)[0], ("--layers", "0"), "--layers"),
    ("bad rule", lambda r: make_run(r)[0], ("--rule", "biggest"), "--rule"),
    ("no beams in frames", _no_beams, (), "beams_in_frames"),
    ("no config", _no_config, (), "config.toml"),
]


@pytest.mark.parametrize("name,make,extra,needle", CMD_ERRORS, ids=[c[0] for c in CMD_ERRORS])
def test_cmd_sieve_errors_name_the_argument(tmp_path, name, make, extra, needle):
    """Check that each user mistake raises a one-line GranwarpError naming the argument."""
    run = make(tmp_path)
    with pytest.raises(GranwarpError) as exc:
        cmd_sieve(_sieve_args(str(run), *extra))
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg


# ----------------------------------------------------------------------------------
# A real (tiny) simulation
# ----------------------------------------------------------------------------------

SPHERE = """
[simulation]
duration = 1.0e-6
device = "cpu"
[grains]
diameter = 0.02
mesh_size = 0.008
centers = [[0.0, 0.0, 0.011]]
[[walls]]
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
[output]
frames = 2
"""


def test_postprocess_run_on_a_simulation(tmp_path):
    """Check that an unbroken sphere is one fragment, with labels, files, and the same answer from its frames."""
    from granwarp.config import load_config
    from granwarp.simulation import Simulation

    path = tmp_path / "sphere.toml"
    path.write_text(textwrap.dedent(SPHERE))
    sim = Simulation(load_config(path), out_dir=tmp_path / "run")
    sim.run()
    summary, labels = postprocess_run(sim)
    assert summary["fragment_count"] == 1 and summary["broken_grains"] == 0
    json.dumps(summary, allow_nan=False)  # ready for summary.json
    assert labels.shape == (sim.model.block_count,) and not labels.any()
    assert summary["largest_fragment_fraction"] == pytest.approx(1.0)
    assert summary["t10"] == pytest.approx(0.0)
    assert 0.017 < summary["t10_d0"] <= 0.0201  # the meshed sphere's size
    mass = sim.cfg.material.density * sim.model.host["block_volume"].sum()
    assert summary["fragment_mass"] == pytest.approx(mass, rel=1e-5)
    for name in ("fragments.csv", "sieve.csv", "sieve.png"):
        assert (tmp_path / "run" / name).is_file()
    # a block whose beams all break becomes a fragment of its own
    intact = sim.state.beam_intact.numpy()
    beams = sim.model.host["beam_blocks"]
    lone = fragment_labels(sim.model.block_count, beams, intact * ~np.any(beams == 0, axis=1))
    assert lone.max() == 1 and lone[0] == 0 and (lone[1:] == 1).all()

    from_frames = sieve_frame(tmp_path / "run", out_dir=tmp_path / "again")
    assert from_frames["fragment_count"] == 1
    for key, value in summary.items():
        if isinstance(value, float):
            assert from_frames[key] == pytest.approx(value, rel=1e-5, abs=1e-9), key
