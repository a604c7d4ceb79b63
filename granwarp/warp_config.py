"""Warp's global settings as granwarp uses them."""

from __future__ import annotations

import warp as wp


def quiet_warp():
    """Silence Warp's banner, module-load lines and warnings below errors (also the initializer of
    worker processes, so they print nothing either). Returns the ``warp`` module."""
    wp.config.quiet = True
    if hasattr(wp, "LOG_ERROR"):  # Warp >= 1.19 logs by level
        wp.config.log_level = wp.LOG_ERROR
    return wp
