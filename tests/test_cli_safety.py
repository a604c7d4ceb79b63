"""The command line keeps a user's files safe and speaks in one line: ``--out`` onto a run is refused
unless ``--overwrite``, ``sieve`` and ``render`` never replace a run's files, unwritable folders, a
non-UTF-8 config, a full disk and a truncated frame are one ``granwarp: error:`` line with exit 2,
``--version``, ``--quiet`` prints errors only, ``render --all`` says when it skips the MP4."""

import errno
import io
import os
import shutil
import subprocess
import sys
import textwrap

import pytest
from helpers import TINY_RUN

import granwarp.output
import granwarp.simulation
from granwarp import __version__
from granwarp.cli import main
from granwarp.output import (
    check_run_folder,
    clear_run_outputs,
    pvd_entries,
    read_history,
)


def _config(folder, text=TINY_RUN, name="tiny.toml"):
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


def _one_error_line(capsys, code, *needles):
    """The stderr of a command that must have failed with exit 2 and one error line holding ``needles``."""
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("granwarp: error:"), err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A finished tiny run (its files must stay as they are: tests that change a run copy it)."""
    root = tmp_path_factory.mktemp("safety")
    assert main(["run", str(_config(root)), "--out", str(root / "run"), "--quiet"]) == 0
    return root / "run"


def _copy_run(run_dir, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(run_dir, dst)
    return dst


@pytest.fixture
def no_build(monkeypatch):
    """Make building a model fail loudly: a check that must come before meshing then shows it does."""

    def build(*args, **kwargs):
        raise AssertionError("the model was built before the --out folder was checked")

    monkeypatch.setattr(granwarp.simulation, "build_scene", build)


# ----------------------------------------------------------------------------- run --out onto a run
@pytest.mark.parametrize("marker", ["config.toml", "history.csv", "summary.json", "checkpoint.npz", "frames"])
def test_refuse_out_that_holds_a_run(tmp_path, capsys, no_build, marker):
    """Refuse --out onto a folder holding a run file, with one line naming --overwrite and --resume, before meshing."""
    out = tmp_path / "old"
    out.mkdir()
    if marker == "frames":
        (out / "frames").mkdir()
        (out / "frames" / "frame_00000.vtu").write_text("old")
    else:
        (out / marker).write_text("old")
    code = main(["run", str(_config(tmp_path)), "--out", str(out), "--quiet"])
    _one_error_line(capsys, code, "already holds a run", "--overwrite", "--resume", marker)
    assert sorted(p.name for p in out.iterdir()) == [marker]


def test_refuse_rerun_keeps_the_run_whole(run_dir, tmp_path, capsys, no_build):
    """Refuse a second run into a finished run's folder and check that no file of it changed."""
    run = _copy_run(run_dir, tmp_path)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    code = main(["run", str(_config(tmp_path)), "--out", str(run)])
    _one_error_line(capsys, code, "--overwrite", f"--resume {run}")
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_empty_existing_folder_is_used(tmp_path, capsys):
    """Run into an existing empty folder without --overwrite."""
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["run", str(_config(tmp_path)), "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    assert (out / "summary.json").is_file()


def test_overwrite_leaves_no_stale_frames(run_dir, tmp_path, capsys):
    """Rerun with --overwrite and fewer frames; check only the new run's files remain (no stale VTU, sieve folder)."""
    old = tmp_path / "old.toml"
    old.write_text(textwrap.dedent(TINY_RUN.replace("frames = 1", "frames = 4")))
    out = tmp_path / "run"
    assert main(["run", str(old), "--out", str(out), "--quiet"]) == 0
    assert main(["sieve", str(out), "--frame", "0"]) == 0
    assert len(list((out / "frames").glob("*.vtu"))) == 5 and (out / "sieve_frame_0").is_dir()
    new = TINY_RUN.replace("duration = 4.0e-7", "duration = 2.0e-7")
    code = main(["run", str(_config(tmp_path, new)), "--out", str(out), "--overwrite", "--quiet"])
    assert code == 0, capsys.readouterr().err
    listed = sorted(name for _, name in pvd_entries(out))
    assert sorted(f"frames/{p.name}" for p in (out / "frames").glob("*.vtu")) == listed and len(listed) == 2
    assert not (out / "sieve_frame_0").exists()
    assert read_history(out / "history.csv")["step"][-1] == 8  # 2e-7 s in 2.5e-8 s steps


def test_overwrite_keeps_the_old_run_when_the_config_fails(run_dir, tmp_path, capsys):
    """Give --overwrite with a mesh that cannot be made; check the error line and that the old run is untouched."""
    run = _copy_run(run_dir, tmp_path)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    bad = _config(tmp_path, TINY_RUN.replace("mesh_size = 0.008", "mesh_size = 0.05"))
    code = main(["run", str(bad), "--out", str(run), "--overwrite", "--quiet"])
    _one_error_line(capsys, code, "grains.mesh_size")
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_overwrite_refuses_a_folder_with_other_files(run_dir, tmp_path, capsys, no_build):
    """Refuse --overwrite on a run folder that also holds a file granwarp did not write, and delete nothing."""
    run = _copy_run(run_dir, tmp_path)
    (run / "notes.txt").write_text("mine")
    count = sum(1 for _ in run.rglob("*"))
    code = main(["run", str(_config(tmp_path)), "--out", str(run), "--overwrite", "--quiet"])
    _one_error_line(capsys, code, "notes.txt", "does not look like a run folder")
    assert sum(1 for _ in run.rglob("*")) == count


def test_overwrite_refuses_to_delete_the_config_it_runs(tmp_path, capsys, no_build):
    """Refuse --overwrite when the config being run is one of the files it would delete."""
    out = tmp_path / "run"
    out.mkdir()
    config = _config(out, name="config.toml")
    code = main(["run", str(config), "--out", str(out), "--overwrite", "--quiet"])
    _one_error_line(capsys, code, "which this run reads")
    assert config.read_text() == textwrap.dedent(TINY_RUN)


def test_overwrite_with_resume_is_refused(run_dir, capsys):
    """Refuse --overwrite together with --resume (one starts a run, the other continues one)."""
    code = main(["run", "--resume", str(run_dir), "--overwrite", "--quiet"])
    _one_error_line(capsys, code, "--overwrite", "--resume")


def test_clear_run_outputs_never_follows_links(tmp_path):
    """Clear a run folder whose frames/ is a link and check the link's target and other files survive."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.vtu").write_text("keep")
    out = tmp_path / "run"
    out.mkdir()
    (out / "frames").symlink_to(outside, target_is_directory=True)
    for name in ("config.toml", "history.csv", ".summary.json.abc123.tmp"):
        (out / name).write_text("old")
    (out / "render").mkdir()
    (out / "render" / "frame_00000_grain.png").write_text("old")
    check_run_folder(out, overwrite=True)
    removed = clear_run_outputs(out)
    assert len(removed) == 5 and list(out.iterdir()) == []
    assert (outside / "precious.vtu").read_text() == "keep"


# ----------------------------------------------------------------------------- unwritable --out
@pytest.mark.parametrize("kind", ["under /proc", "a regular file"])
def test_unwritable_out_is_refused_before_meshing(tmp_path, capsys, no_build, kind):
    """Refuse an --out that cannot be a folder (under /proc, an existing file) with one line, before any meshing."""
    if kind == "under /proc":
        if not os.path.isdir("/proc/self"):
            pytest.skip("no /proc here")
        out, needle = "/proc/granwarp_out", "cannot be written"
    else:
        out, needle = str(tmp_path / "taken"), "is a file"
        (tmp_path / "taken").write_text("a file")
    code = main(["run", str(_config(tmp_path)), "--out", out])
    _one_error_line(capsys, code, out, needle)


# ----------------------------------------------------------------------------- a config that is not UTF-8
def test_latin1_config_is_one_line(tmp_path, capsys, no_build):
    """Report a config with a Latin-1 comment as one line naming the file, the line and UTF-8."""
    path = tmp_path / "latin1.toml"
    path.write_bytes(textwrap.dedent(TINY_RUN).encode() + "# b\xe9ton arm\xe9\n".encode("latin-1"))
    code = main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    line = _one_error_line(capsys, code, str(path), "UTF-8", "0xe9")
    assert f"line {textwrap.dedent(TINY_RUN).count(chr(10)) + 1}" in line


# ----------------------------------------------------------------------------- a full disk
class _FullDisk(io.RawIOBase):
    """A file whose every write fails as on a full disk (``OSError(ENOSPC)`` without a file name)."""

    def writable(self):
        return True

    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _fill_atomic(monkeypatch, name):
    """Make the atomic writer's writes of ``name`` fail with ENOSPC (the temporary file's fd is matched)."""
    real = os.fdopen

    def fdopen(fd, *args, **kwargs):
        if name in os.readlink(f"/proc/self/fd/{fd}"):
            os.close(fd)
            return _FullDisk()
        return real(fd, *args, **kwargs)

    monkeypatch.setattr(granwarp.output.os, "fdopen", fdopen)


def _fill_history(monkeypatch, name):
    real = open

    def fake_open(path, *args, **kwargs):
        if os.path.basename(path) == name:
            return io.TextIOWrapper(io.BufferedWriter(_FullDisk()), newline="")
        return real(path, *args, **kwargs)

    monkeypatch.setattr(granwarp.output, "open", fake_open, raising=False)


def _fill_frames(monkeypatch, name):
    import meshio

    def write(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(meshio, "write", write)


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="matches files by /proc/self/fd")
@pytest.mark.parametrize(
    "fill,name",
    [(_fill_atomic, "summary.json"), (_fill_atomic, "config.toml"), (_fill_history, "history.csv"),
     (_fill_frames, "frame_00000.vtu")],
    ids=["summary.json", "config.toml", "history.csv", "frame"],
)
def test_full_disk_is_one_line_naming_the_file(tmp_path, capsys, monkeypatch, fill, name):
    """Fail a run's write with ENOSPC; check one line naming the file and the full disk, exit 2, no traceback."""
    fill(monkeypatch, name)
    code = main(["run", str(_config(tmp_path)), "--out", str(tmp_path / "o"), "--quiet"])
    line = _one_error_line(capsys, code, name, "the disk is full")
    assert str(tmp_path / "o") in line


# ----------------------------------------------------------------------------- sieve and render
def test_sieve_default_leaves_the_run_files(run_dir, tmp_path, capsys):
    """Sieve frame 0 and the last frame by default; check DIR/sieve_frame_N and the run's own sieve files unchanged."""
    run = _copy_run(run_dir, tmp_path)
    own = {n: (run / n).read_bytes() for n in ("fragments.csv", "sieve.csv", "sieve.png", "summary.json")}
    last = len(pvd_entries(run)) - 1
    for args, folder in ((["--frame", "0"], "sieve_frame_0"), ([], f"sieve_frame_{last}")):
        assert main(["sieve", str(run), *args]) == 0
        assert str(run / folder / "sieve.csv") in capsys.readouterr().err
        for n in ("fragments.csv", "sieve.csv", "sieve.png"):
            assert (run / folder / n).is_file()
    assert {n: (run / n).read_bytes() for n in own} == own


def test_sieve_out_onto_the_run_folder_is_refused(run_dir, capsys):
    """Refuse sieve --out DIR (the run folder itself) with one line."""
    before = (run_dir / "sieve.csv").read_bytes()
    code = main(["sieve", str(run_dir), "--frame", "0", "--out", str(run_dir)])
    _one_error_line(capsys, code, "is the run folder")
    assert (run_dir / "sieve.csv").read_bytes() == before


@pytest.mark.parametrize("target", ["sieve.png", "frames/frame_00000.png"])
def test_render_out_onto_a_run_file_is_refused(run_dir, capsys, target):
    """Refuse render --out onto a file the run wrote or into its frames/ folder, with one line."""
    code = main(["render", str(run_dir), "--out", str(run_dir / target), "--size", "320x240"])
    _one_error_line(capsys, code, "would replace the run's own")
    assert not (run_dir / "frames" / "frame_00000.png").exists()


def test_render_default_goes_to_the_render_folder(run_dir, tmp_path, capsys):
    """Render the last frame by default into DIR/render and check the run's files are unchanged."""
    run = _copy_run(run_dir, tmp_path)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert main(["render", str(run), "--size", "320x240"]) == 0
    made = {p for p in run.rglob("*") if p.is_file()} - set(before)
    assert made and all(run / "render" in p.parents for p in made)
    assert {p: p.read_bytes() for p in before} == before


@pytest.mark.parametrize("command", ["sieve", "render"])
def test_truncated_frame_is_one_line(run_dir, tmp_path, capsys, command):
    """Give sieve and render a truncated VTU frame; check one error line naming it, exit 2."""
    run = _copy_run(run_dir, tmp_path)
    frame = run / pvd_entries(run)[-1][1]
    data = frame.read_bytes()
    frame.write_bytes(data[: len(data) // 2])
    code = main([command, str(run)])
    out = capsys.readouterr()
    assert out.out == ""  # meshio prints nothing on stdout either
    assert code == 2, out.err
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("granwarp: error:") and str(frame) in lines[0], out.err
    assert "truncated or damaged" in lines[0]


def test_render_all_says_when_it_skips_the_mp4(run_dir, tmp_path, capsys, monkeypatch):
    """Render --all with no ffmpeg on PATH; check one line saying the MP4 was skipped for want of ffmpeg."""
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))
    assert main(["render", str(run_dir), "--all", "--out", str(tmp_path / "seq"), "--size", "320x240"]) == 0
    skipped = [line for line in capsys.readouterr().err.splitlines() if "MP4" in line]
    assert len(skipped) == 1 and "ffmpeg is not on PATH" in skipped[0], skipped
    assert not list((tmp_path / "seq").glob("*.mp4"))


# ----------------------------------------------------------------------------- --version and --quiet
def test_version(capsys):
    """Print 'granwarp X.Y.Z' with --version and exit 0."""
    assert main(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith(f"granwarp {__version__}") and len(out.splitlines()) == 1, out


def test_quiet_prints_nothing_on_success(tmp_path):
    """Run a tiny config with --quiet in a fresh process; check stdout and stderr are empty (no Warp banner or CUDA note)."""
    config = _config(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "granwarp.cli", "run", str(config), "--out", str(tmp_path / "o"), "--quiet"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == "", proc.stdout + proc.stderr


def test_quiet_still_prints_errors(tmp_path):
    """Run a bad config with --quiet in a fresh process; check stderr is exactly the one error line."""
    config = _config(tmp_path, TINY_RUN.replace("duration = 4.0e-7", "duration = -1.0"))
    proc = subprocess.run(
        [sys.executable, "-m", "granwarp.cli", "run", str(config), "--out", str(tmp_path / "o"), "--quiet"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("granwarp: error: simulation.duration"), proc.stderr
