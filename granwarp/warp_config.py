"""Warp's global settings as granwarp uses them: its console messages.

Importing granwarp (:func:`default_messages`, called by ``granwarp/__init__.py``) raises ``warp.config.log_level`` from Warp's default (``warp.LOG_INFO``) to
``warp.LOG_WARNING``: Warp's banner ("Warp 1.x initialized: ...") and its line per loaded or compiled
kernel module stay off, its warnings and errors still show. A level set before granwarp is imported
(anything but the default) is left alone, and nothing changes when the environment has
``GRANWARP_WARP_VERBOSE=1``; after the import, ``warp.config.log_level = warp.LOG_INFO`` brings the
messages back. (A Warp older than 1.19, which has no log level, gets ``warp.config.quiet = True``.)
Messages that Warp's native library prints itself, such as its warning on a machine without a CUDA
driver, are not Warp log messages and still appear.

The commands initialize Warp through :func:`quiet_warp`, which also hides the native library's
no-CUDA-driver warning.
"""

from __future__ import annotations

import os
import sys
import tempfile

import warp as wp

#: what Warp's native library prints on stderr when a machine has no CUDA driver (every command would
#: show it; the device list of ``granwarp info`` says the same)
NO_CUDA_DRIVER = "Could not find or load the NVIDIA CUDA driver"


#: environment variable that keeps Warp's info messages (banner, module loads) when set to 1
VERBOSE_ENV = "GRANWARP_WARP_VERBOSE"


def default_messages() -> bool:
    """Turn Warp's info messages off unless the user asked for them (see the module docstring).
    Returns True when granwarp left the user's choice or Warp's messages as they were."""
    if os.environ.get(VERBOSE_ENV, "").strip().lower() in ("1", "true", "yes", "on"):
        return True
    config = wp.config
    if hasattr(wp, "LOG_INFO") and hasattr(config, "log_level"):  # Warp >= 1.19 logs by level
        if config.log_level != wp.LOG_INFO:
            return True  # the user chose a level
        config.log_level = wp.LOG_WARNING
        return False
    if getattr(config, "quiet", True):
        return True
    config.quiet = True
    return False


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
