"""``granwarp calibrate CONFIG [--out CONFIG_OUT]``: fit the beam parameters to the material.

Runs the stiffness calibration (virtual compression of a cube at the config's mesh size) and the
strength calibration (crushing of the config's sphere, Hiramatsu-Oka), prints what it found and
writes a runnable config with ``beam_young``, ``beam_poisson``, ``beam_tensile_strength``,
``beam_shear_strength`` and ``calibrated = true`` in its ``[material]``. The results are cached,
so a second call, or a run with ``calibrated = true``, reuses them.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..calibration.strength import calibrate_config
from ..config import MaterialConfig, dumps, load_config
from ..errors import ConfigError
from ..warp_config import quiet_warp


def add_calibrate_parser(subparsers):
    """Add the ``calibrate`` subcommand to an argparse ``subparsers`` object; returns its parser."""
    p = subparsers.add_parser(
        "calibrate",
        help="fit the beam parameters to [material] young, poisson, tensile_strength",
        description=(
            "Find the beam modulus and shear parameter whose lattice has the material's young and poisson "
            "(static virtual compression of a cube), and the beam strength whose sphere crushes at the "
            "Hiramatsu-Oka force of tensile_strength; write them into a config."
        ),
    )
    p.add_argument("config", help="TOML configuration file")
    p.add_argument("--out", default=None, help="calibrated config to write (default: CONFIG with suffix .calibrated.toml)")
    p.add_argument("--device", help="cpu or cuda:0 for the crushing runs (overrides simulation.device)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    p.add_argument("--orientations", type=int, default=3, help="random orientations of the crushed sphere (default 3)")
    p.add_argument("--stiffness-only", action="store_true", help="skip the strength calibration (crushing runs)")
    p.add_argument("--plate-speed", type=float, default=None, help="crushing plate speed in m/s")
    p.add_argument("--jobs", type=int, default=1, help="orientations crushed at once, one process each (default 1; on the CPU, up to the core count)")
    p.add_argument("--start", type=float, default=None, metavar="PA", help="first beam tensile strength tried, in Pa (default: the material's tensile_strength)")
    p.add_argument("--no-cache", action="store_true", help="recompute even when a cached result exists")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_calibrate)
    return p


def cmd_calibrate(args) -> int:
    """Run ``granwarp calibrate``; user mistakes raise :class:`granwarp.errors.GranwarpError` (one line)."""
    quiet_warp(args.quiet)
    cfg = load_config(args.config, args.set)
    if args.orientations < 1:
        raise ConfigError(f"--orientations must be at least 1 (got {args.orientations})")
    rig = {}
    if args.plate_speed is not None:
        if not args.plate_speed > 0.0:
            raise ConfigError(f"--plate-speed must be positive in m/s (got {args.plate_speed})")
        rig["plate_speed"] = args.plate_speed
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1 (got {args.jobs})")
    if args.start is not None and not args.start > 0.0:
        raise ConfigError(f"--start must be a positive beam tensile strength in Pa (got {args.start})")

    def log(msg):
        if not args.quiet:
            print(f"granwarp: {msg}", file=sys.stderr, flush=True)

    material, report = calibrate_config(
        cfg, strength=not args.stiffness_only, orientations=args.orientations, device=args.device, log=log, use_cache=not args.no_cache, jobs=args.jobs, start=args.start, **rig
    )
    s = report["stiffness"]
    print(
        f"stiffness: beam_young = {s['beam_young']:.6g} Pa, beam_poisson = {s['beam_poisson']:.6g} "
        f"(lattice E/E_beam {s['young_ratio']:.4f}, nu {s['lattice_poisson']:.4f}; reachable nu {s['poisson_range'][0]:.3f} to {s['poisson_range'][1]:.3f})"
    )
    if "strength" in report:
        t = report["strength"]
        print(
            f"strength: beam_tensile_strength = {t['beam_tensile_strength']:.6g} Pa, beam_shear_strength = {t['beam_shear_strength']:.6g} Pa "
            f"(crushing {t['mean_force']:.1f} N vs Hiramatsu-Oka {t['target_force']:.1f} N, scatter {100 * t['scatter']:.1f}% over {t['orientations']} orientations)"
        )
    else:
        material.pop("beam_tensile_strength", None)
        material.pop("beam_shear_strength", None)
        material["calibrated"] = False  # the strengths are not calibrated: give the beams explicit values only
    cfg.material = MaterialConfig(**material)
    out = Path(args.out) if args.out else Path(args.config).with_suffix(".calibrated.toml")
    header = f"# calibrated by 'granwarp calibrate {args.config}' (see granwarp/calibration/)\n"
    out.write_text(header + dumps(cfg))
    print(f"wrote {out}")
    return 0
