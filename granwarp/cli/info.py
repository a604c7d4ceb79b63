"""``granwarp info``: the granwarp and Warp versions and the devices Warp sees."""

from __future__ import annotations

from ..version import __version__
from ..warp_config import quiet_warp


def add_info_parser(subparsers):
    """Add the ``info`` subcommand to an argparse ``subparsers`` object; returns its parser."""
    p = subparsers.add_parser("info", help="versions and devices")
    p.set_defaults(func=cmd_info)
    return p


def cmd_info(args) -> int:
    """Print the versions and devices on stdout; return 0."""
    wp = quiet_warp(quiet=False)

    print(f"granwarp {__version__}")
    print(f"warp {wp.config.version}")
    for d in wp.get_devices():
        print(f"device {d.alias}: {d.name}")
    if not wp.get_cuda_device_count():
        print("cuda: not available (no NVIDIA CUDA driver or GPU found): CPU only")
    return 0
