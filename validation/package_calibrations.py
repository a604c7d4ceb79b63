"""Copy calibration results from cache folders into the table shipped with granwarp.

``granwarp/calibrations.json`` lets ``[material] calibrated = true`` run on a clean checkout (no
calibration cache yet): each entry is a cache file's key without the gmsh version, its result and
where it came from. Entries of the current CALIBRATION_REVISION only; a newer result for the same
key replaces the older one.

    python validation/package_calibrations.py ~/.cache/granwarp/calibration_*.json --source "CPU, 2026-12-13"
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from granwarp.calibration.cache import CALIBRATION_REVISION, PACKAGED_CALIBRATIONS, _packaged_key
from granwarp.output import strict_json


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+", help="calibration_*.json cache files")
    p.add_argument("--source", required=True, help="where the results were computed (device, date)")
    args = p.parse_args(argv)
    try:
        table = json.loads(PACKAGED_CALIBRATIONS.read_text())
    except FileNotFoundError:
        table = {"entries": []}
    by_key = {_packaged_key(e["kind"], e["params"]): e for e in table["entries"]}
    for name in args.files:
        data = json.loads(Path(name).read_text())
        key = json.loads(data["key"])
        if key.get("revision") != CALIBRATION_REVISION:
            print(f"skip {name}: revision {key.get('revision')} (current {CALIBRATION_REVISION})")
            continue
        kind, gmsh = key.pop("kind"), key.pop("gmsh", None)
        key.pop("revision")
        entry = {"kind": kind, "params": key, "result": data["result"], "source": f"{args.source}; gmsh {gmsh}"}
        by_key[_packaged_key(kind, key)] = entry
        print(f"add {kind} mesh_size {key['mesh_size']:g} m from {name}")
    table["entries"] = sorted(by_key.values(), key=lambda e: (e["kind"], json.dumps(e["params"], sort_keys=True)))
    PACKAGED_CALIBRATIONS.write_text(strict_json(table, indent=1) + "\n")
    print(f"wrote {PACKAGED_CALIBRATIONS} ({len(table['entries'])} entries)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
