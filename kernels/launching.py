"""Launching a step's kernels: directly, or recorded once and replayed.

``wp.launch`` packs its arguments in Python on every call (about 18 us for a three-argument kernel
on a CPU core, more for the contact kernels' dozens); a recorded ``wp.Launch`` replays in about 4 us.
The solver records the launches (and memsets and copies) of a step once per set of arrays, in their
order, and replays them while the arrays stay the same: the step is the same sequence a CUDA graph
captures, so what keeps a captured graph valid (the arrays and the scalars passed) keeps a recording
valid too. The stage launchers call :func:`launch` and :func:`run`; outside a recording they launch
at once. A stage must launch through them: a direct ``wp.launch`` (or memset, or copy) in a step runs
once, while the step is recorded, and never in its replays.
"""

from contextlib import contextmanager

import warp as wp

_recordings = []


def launch(kernel, dim, inputs=(), outputs=(), device=None):
    """``wp.launch(kernel, dim, inputs, outputs, device)``, or its recorded command appended to the
    current recording."""
    if _recordings:
        cmd = wp.launch(kernel, dim=dim, inputs=list(inputs), outputs=list(outputs), device=device, record_cmd=True)
        _recordings[-1].append(cmd.launch)
    else:
        wp.launch(kernel, dim=dim, inputs=list(inputs), outputs=list(outputs), device=device)


def run(operation):
    """Call ``operation()`` (a memset, a copy, a recorded launch), or append it to the current recording."""
    if _recordings:
        _recordings[-1].append(operation)
    else:
        operation()


@contextmanager
def recording(into: list):
    """While active, :func:`launch` and :func:`run` append to ``into`` instead of executing."""
    _recordings.append(into)
    try:
        yield into
    finally:
        _recordings.pop()
