"""The progress report: a redrawn bar on a terminal, plain lines in logs, nothing when quiet."""

import io

from granwarp.progress import Progress, format_seconds


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _progress(stream, fraction, **kw):
    p = Progress(1000, lambda: fraction[0], stream=stream, **kw)
    p.start(0)
    return p


def test_plain_lines_when_not_a_terminal():
    """Check that a log gets whole lines with percent, time, rate and time left, at most one per interval."""
    stream, fraction = io.StringIO(), [0.0]
    p = _progress(stream, fraction, interval=3600.0)
    fraction[0] = 0.25
    p.update(250, 2.5e-4, 0.5, broken=lambda: 7, force=True)
    p.update(260, 2.6e-4, 0.6)  # not due within the hour
    p.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1 and "\r" not in stream.getvalue()
    line = lines[0]
    assert line.startswith("granwarp: [######------------------]")
    assert " 25.0%" in line and "t = 0.00025 s" in line and "step 250" in line and "broken 7" in line
    assert "5e+05 tet-steps/s" in line  # 250 steps x 1000 tets in 0.5 s of stepping


def test_bar_redrawn_on_a_terminal():
    """Check that a terminal gets one line redrawn with carriage returns and ended by close()."""
    stream, fraction = _Terminal(), [0.0]
    p = _progress(stream, fraction, tty_interval=0.0)
    for k in range(1, 5):
        fraction[0] = k / 4
        p.update(k, k * 1e-6, 0.1 * k)
    p.close()
    text = stream.getvalue()
    assert text.count("\r") == 4 and text.count("\n") == 1 and text.endswith("\n")
    assert "100.0%" in text.split("\r")[-1]


def test_forced_report_of_the_same_step_is_not_repeated():
    """Check that the closing forced report does not repeat a step that was just shown."""
    stream, fraction = io.StringIO(), [1.0]
    p = _progress(stream, fraction, interval=0.0)
    p.update(10, 1e-6, 0.1)
    p.update(10, 1e-6, 0.1, force=True)
    assert len(stream.getvalue().splitlines()) == 1


def test_quiet_prints_nothing():
    """Check that a quiet progress writes nothing, forced or not."""
    stream, fraction = _Terminal(), [0.5]
    p = _progress(stream, fraction, quiet=True, tty_interval=0.0)
    p.update(5, 1e-6, 0.1, force=True)
    p.close()
    assert stream.getvalue() == ""


def test_time_left_text():
    """Check the compact durations of the time left."""
    assert format_seconds(12.4) == "12s"
    assert format_seconds(185) == "3m05s"
    assert format_seconds(3720) == "1h02m"
    assert format_seconds(float("nan")) == "?"
