"""Ctrl-C and SIGTERM during ``granwarp run``: a checkpoint, flushed outputs, a resume hint, exit code 130."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from granwarp import checkpoint as ck
from granwarp.output import read_history

# one coarse grain on a floor, contact on, a duration far beyond what the test waits for
LONG_RUN = """
[simulation]
device = "cpu"
duration = 1.0
dt = 2.5e-8
output_interval = 2.0e-7
[grains]
diameter = 0.02
mesh_size = 0.008
centers = [[0.0, 0.0, 0.0101]]
velocity = [0.0, 0.0, -1.0]
[[walls]]
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
[output]
frames = 1000
"""


def _rows(path):
    try:
        return path.read_text().count("\n") - 1
    except FileNotFoundError:
        return 0


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_writes_checkpoint_and_exits_130(tmp_path, signum):
    """Send a signal to a running CLI run; check exit 130, a loadable checkpoint, flushed history and the resume hint."""
    config = tmp_path / "long.toml"
    config.write_text(textwrap.dedent(LONG_RUN))
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "granwarp.cli", "run", str(config), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120.0
        while _rows(out / "history.csv") < 3:  # the run has started stepping
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "the run did not start within 120 s"
            time.sleep(0.05)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if "resume" in line]
    assert len(lines) == 1, err
    assert f"granwarp run --resume {out} --set simulation.duration=1.0" in lines[0]
    assert "Traceback" not in err

    data = ck.read_checkpoint(out / ck.CHECKPOINT_NAME)
    step = data["extra"]["step"]
    assert 0 < step < 20_000_000
    history = read_history(out / "history.csv")
    assert history["step"][-1] <= step  # every row flushed, none past the checkpoint
    assert not list(out.glob(".*.tmp")) and not list((out / "frames").glob(".*"))

    # the checkpoint continues: a few more steps, then a normal finish
    stop = (step + 10) * 2.5e-8
    done = subprocess.run(
        [sys.executable, "-m", "granwarp.cli", "run", "--resume", str(out), "--quiet", "--set", f"simulation.duration={stop!r}"],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert ck.read_checkpoint(out / ck.CHECKPOINT_NAME)["extra"]["step"] == step + 10
