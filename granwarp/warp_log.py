"""Warp's console messages for granwarp users: its init banner and "Module ... load" lines are off.

Importing granwarp raises ``warp.config.log_level`` from Warp's default (``warp.LOG_INFO``) to
``warp.LOG_WARNING``: Warp's banner ("Warp 1.x initialized: ...") and its line per loaded or compiled
kernel module stay off, its warnings and errors still show. A level set before granwarp is imported
(anything but the default) is left alone, and nothing changes when the environment has
``GRANWARP_WARP_VERBOSE=1``; after the import, ``warp.config.log_level = warp.LOG_INFO`` brings the
messages back. (A Warp older than 1.19, which has no log level, gets ``warp.config.quiet = True``.)
Messages that Warp's native library prints itself, such as its warning on a machine without a CUDA
driver, are not Warp log messages and still appear.
"""

from __future__ import annotations

import os

import warp as wp

#: environment variable that keeps Warp's info messages (banner, module loads) when set to 1
VERBOSE_ENV = "GRANWARP_WARP_VERBOSE"


def quiet_warp() -> bool:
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


quiet_warp()
