"""Warp's global settings as granwarp uses them."""

from __future__ import annotations

import os
import sys
import tempfile

import warp as wp

#: what Warp's native library prints on stderr when a machine has no CUDA driver (every command would
#: show it; the device list of ``granwarp info`` says the same)
NO_CUDA_DRIVER = "Could not find or load the NVIDIA CUDA driver"


def quiet_warp(quiet=True):
    """Initialize Warp without its banner, module-load lines or the native library's warning about a
    missing CUDA driver; return the ``warp`` module. Also the initializer of worker processes, so
    they print nothing either.

    Warp's Python messages go through its logger (errors only from here on); the CUDA driver probe
    prints from C straight onto file descriptor 2, so it runs with that descriptor sent to a temporary
    file, whose lines are passed on afterwards: all but the no-driver warning, or with ``quiet`` only
    those that report an error.
    """
    wp.config.quiet = True  # Warp < 1.19
    if hasattr(wp, "LOG_ERROR"):  # Warp >= 1.19 logs by level
        wp.config.log_level = wp.LOG_ERROR
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable descriptor 2: nothing to keep clean
        wp.init()
        return wp
    with tempfile.TemporaryFile() as sink:
        try:
            os.dup2(sink.fileno(), 2)
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        lines = sink.read().decode(errors="replace").splitlines()
    for line in lines:
        if line.strip() and NO_CUDA_DRIVER not in line and (not quiet or "error" in line.lower()):
            print(line, file=sys.stderr)
    return wp
