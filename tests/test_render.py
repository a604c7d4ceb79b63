"""``granwarp render``: PNG pictures of saved frames (boundary faces, colour modes, views, sequences)."""

import textwrap

import numpy as np
import pytest
from helpers import TINY_RUN, bipyramid

from granwarp.cli import main
from granwarp.render import COLORS, VIEWS, boundary_faces


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("render")
    config = root / "run.toml"
    config.write_text(textwrap.dedent(TINY_RUN))
    assert main(["run", str(config), "--out", str(root / "run"), "--quiet"]) == 0
    return root / "run"


def _image(path):
    import matplotlib.image

    return matplotlib.image.imread(path)


def _check_picture(path, width, height):
    image = _image(path)
    assert image.shape[:2] == (height, width)
    rgb = image[..., :3]
    assert rgb.std() > 0.05, "not blank"
    coloured = np.ptp(rgb, axis=2) > 0.05  # pixels that are neither white nor grey: the blocks
    assert coloured.mean() > 0.02, "blocks visible"
    return image


@pytest.mark.parametrize("color", COLORS)
def test_render_each_colour(run_dir, tmp_path, capsys, color):
    """Render the last frame in each colour mode and check a non-blank PNG of the asked size."""
    out = tmp_path / f"{color}.png"
    assert main(["render", str(run_dir), "--color", color, "--out", str(out), "--size", "480x360"]) == 0
    assert str(out) in capsys.readouterr().err
    _check_picture(out, 480, 360)


@pytest.mark.parametrize("view", sorted(VIEWS))
def test_render_each_view_with_beams(run_dir, tmp_path, view):
    """Render frame 0 from each view with the beams drawn and check a non-blank PNG."""
    out = tmp_path / f"{view}.png"
    assert main(["render", str(run_dir), "--frame", "0", "--view", view, "--beams", "--out", str(out), "--size", "320x240"]) == 0
    _check_picture(out, 320, 240)


def test_views_differ(run_dir, tmp_path):
    """Check that the top and front views are different pictures (the camera moves)."""
    a, b = tmp_path / "top.png", tmp_path / "front.png"
    for view, out in (("top", a), ("front", b)):
        assert main(["render", str(run_dir), "--view", view, "--out", str(out), "--size", "320x240"]) == 0
    assert np.abs(_image(a) - _image(b)).mean() > 0.01


def test_render_all_writes_a_sequence(run_dir, tmp_path):
    """Render every frame with --all and check one PNG per frames.pvd entry."""
    from granwarp.output import pvd_entries

    out = tmp_path / "seq"
    assert main(["render", str(run_dir), "--all", "--color", "velocity", "--out", str(out), "--size", "320x240"]) == 0
    count = len(pvd_entries(run_dir))
    assert count >= 2
    for k in range(count):
        _check_picture(out / f"frame_{k:05d}.png", 320, 240)


@pytest.mark.parametrize(
    "args,message",
    [
        (["--frame", "99"], "out of range"),
        (["--size", "big"], "--size"),
        (["--size", "10x10"], "at least 64x64"),
    ],
)
def test_render_mistakes_are_one_line(run_dir, tmp_path, capsys, args, message):
    """Check that a bad frame index or size gives one error line and exit code 2."""
    code = main(["render", str(run_dir), "--out", str(tmp_path / "x.png"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err


def test_render_missing_folder(tmp_path, capsys):
    """Check that a folder that is not a run gives one error line and exit code 2."""
    assert main(["render", str(tmp_path / "nothing")]) == 2
    assert "run folder not found" in capsys.readouterr().err


def test_boundary_faces_drop_the_glued_face():
    """Check that an intact beam hides the shared face of two glued tets and that normals point outward."""
    points, tets = bipyramid()
    verts = points[tets].astype(float)
    tri, block, normal = boundary_faces(verts, np.zeros((0, 2), dtype=np.int64))
    assert len(tri) == 8
    tri, block, normal = boundary_faces(verts, np.array([[0, 1]]))
    assert len(tri) == 6 and np.bincount(block).tolist() == [3, 3]
    # no face left in the glue plane z = 0, and each normal points away from its tet's centroid
    assert not np.any(np.all(np.abs(tri[:, :, 2]) < 1e-12, axis=1))
    centroid = verts.mean(axis=1)[block]
    outward = np.einsum("fi,fi->f", normal, tri.mean(axis=1) - centroid)
    assert np.all(outward > 0)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, rtol=1e-12)
    # the winding agrees with the normal
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("fi,fi->f", cross, normal) > 0)


def test_render_all_makes_a_video_with_ffmpeg(run_dir, tmp_path, monkeypatch):
    """Put a stand-in ffmpeg on PATH and check --all calls it on the numbered images and reports the MP4."""
    import os
    import stat

    from granwarp.render import render_run

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "ffmpeg_args.txt"
    fake = bin_dir / "ffmpeg"
    fake.write_text(f'#!/bin/sh\necho "$@" > {log}\nfor last; do :; done\n: > "$last"\n')
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    paths, video = render_run(run_dir, color="damage", out=tmp_path / "seq", size=(320, 240))
    assert video == tmp_path / "seq" / "damage.mp4" and video.is_file()
    args = log.read_text().split()
    assert args[args.index("-i") + 1] == str(tmp_path / "seq" / "frame_%05d.png")
    assert [p.name for p in paths] == [f"frame_{k:05d}.png" for k in range(len(paths))]
