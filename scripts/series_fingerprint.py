"""Fingerprint the time series of the shipped scenarios, in-process and across processes.

Runs `map-testbed simulate` and `map-testbed run` (the stable user commands) for every shipped
scenario and controller, and prints one JSON object {"<scenario>/<controller>/<path>": sha256 of
timeseries.csv}. Run it before and after a refactor and diff the two outputs: equal hashes mean
byte-identical series.

    python scripts/series_fingerprint.py --out /tmp/fp_before > before.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

SCENARIOS = ("open_loop_step", "paper_tracking", "paper_disturbance_noise",
             "paper_delay_underestimate")
CONTROLLERS = ("lpv", "pi", "manual")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for the result folders")
    ap.add_argument("--cli", default=str(Path(sys.executable).parent / "map-testbed"))
    ap.add_argument("--no-ros", action="store_true", help="in-process runs only")
    args = ap.parse_args()
    out = Path(args.out)
    paths = ("simulate",) if args.no_ros else ("simulate", "run")
    hashes: dict[str, str] = {}
    for sc in SCENARIOS:
        for kind in CONTROLLERS:
            for path in paths:
                d = out / f"{sc}_{kind}_{path}"
                cmd = [args.cli, path, sc, "--controller", kind, "--out", str(d)]
                if path == "simulate":
                    cmd.append("--quiet")
                proc = subprocess.run(cmd, capture_output=True, text=True)
                key = f"{sc}/{kind}/{path}"
                if proc.returncode != 0:
                    hashes[key] = f"FAILED {proc.returncode}: {proc.stderr.strip()[-200:]}"
                else:
                    hashes[key] = hashlib.sha256((d / "timeseries.csv").read_bytes()).hexdigest()
                print(key, hashes[key][:16], file=sys.stderr, flush=True)
    print(json.dumps(hashes, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
