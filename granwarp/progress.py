"""Progress of a run on stderr: a bar redrawn in place on a terminal, plain lines otherwise.

What it shows: the percentage of the stop criterion reached (a callable, so that any criterion can
feed it: the simulated time over ``simulation.duration`` by default, or e.g. the largest of several
fractions), the simulated time, the step, the broken beams, tet-steps per second of stepping and the
wall time left. On a TTY the line is redrawn with ``\\r`` at most every ``tty_interval`` s; when
stderr is a file or a pipe (batch jobs, logs) a plain line is written every ``interval`` s.
"""

from __future__ import annotations

import math
import sys
import time


def format_seconds(s: float) -> str:
    """``1h02m``, ``3m05s`` or ``12s`` for a duration in seconds; ``?`` when unknown."""
    if s is None or not math.isfinite(s) or s < 0:
        return "?"
    s = round(s)
    if s >= 3600:
        return f"{s // 3600}h{(s % 3600) // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


class Progress:
    """Progress report of a run.

    Args:
        block_count: blocks (tets) of the model, for the tet-steps per second.
        fraction: callable returning how far the run is toward its stop criterion, 0..1.
        quiet: print nothing.
        stream: where to write (default ``sys.stderr``).
        interval: seconds between plain lines when ``stream`` is not a TTY.
        tty_interval: seconds between redraws of the bar on a TTY.
        width: characters of the bar.
    """

    def __init__(self, block_count, fraction, quiet=False, stream=None, interval=5.0, tty_interval=0.25, width=24):
        self.blocks = block_count
        self.fraction = fraction
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        try:
            self.tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self.tty = False
        self.interval = tty_interval if self.tty else interval
        self.width = width
        self._last = None
        self._last_step = None
        self._drawn = 0

    def start(self, step: int):
        """Mark the start of stepping at ``step`` (for the rate and the time left of this run)."""
        self._t0 = time.perf_counter()
        self._step0 = step
        self._f0 = self.fraction()
        self._last = self._t0

    def line(self, step: int, sim_time: float, stepping_seconds: float, broken=None) -> str:
        """The text of one report (without line end); ``broken`` is a callable giving the broken-beam count."""
        f = min(max(float(self.fraction()), 0.0), 1.0)
        elapsed = time.perf_counter() - self._t0
        rate = (step - self._step0) * self.blocks / stepping_seconds if stepping_seconds > 0 else 0.0
        done = f - self._f0
        left = elapsed * (1.0 - f) / done if done > 0 else float("nan")
        filled = round(f * self.width)
        bar = "[" + "#" * filled + "-" * (self.width - filled) + "]"
        broken_text = f"  broken {broken()}" if broken is not None else ""
        return (
            f"{bar} {100.0 * f:5.1f}%  t = {sim_time:.4g} s  step {step}{broken_text}  "
            f"{rate:.3g} tet-steps/s  left {format_seconds(left)}"
        )

    def update(self, step: int, sim_time: float, stepping_seconds: float, broken=None, force: bool = False):
        """Report if due (or ``force``, unless this step was just reported); ``stepping_seconds``: wall
        seconds of stepping since :meth:`start`."""
        if self.quiet:
            return
        now = time.perf_counter()
        if not force and now - self._last < self.interval:
            return
        if force and step == self._last_step:
            return
        self._last = now
        self._last_step = step
        text = self.line(step, sim_time, stepping_seconds, broken)
        if self.tty:
            pad = max(0, self._drawn - len(text))
            self.stream.write("\r" + text + " " * pad)
            self._drawn = len(text)
        else:
            self.stream.write("granwarp: " + text + "\n")
        self.stream.flush()

    def close(self):
        """End the bar's line on a TTY (so later messages start on a fresh line)."""
        if not self.quiet and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = 0
