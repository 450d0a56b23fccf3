"""Fingerprint the time series of the shipped scenarios, in-process and across processes.

Runs `map-testbed simulate` and `map-testbed run` (the stable user commands) for every shipped
scenario and controller, and prints one JSON object {"<scenario>/<controller>/<path>": sha256 of
timeseries.csv}. Run it before and after a refactor and diff the two outputs: equal hashes mean
byte-identical series.

    python scripts/series_fingerprint.py --out /tmp/fp_before > before.json

Columns appended since a reference was taken (e.g. the scheduling estimator's sd columns) change
every whole-file hash; ``--drop-columns`` hashes the CSV with those columns removed, re-written
as the result writer writes it, so the older columns can still be compared byte for byte::

    python scripts/series_fingerprint.py --out /tmp/fp --drop-columns \
        K_sd_mmhg_h_per_ml,T_sd_s,tau_sd_s,scheduling_source > after.json
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import subprocess
import sys
from pathlib import Path

SCENARIOS = ("open_loop_step", "paper_tracking", "paper_disturbance_noise",
             "paper_delay_underestimate")
CONTROLLERS = ("lpv", "pi", "manual")


def csv_hash(path: Path, drop: set[str]) -> str:
    """SHA-256 of the CSV at ``path`` without the columns in ``drop`` (csv module's dialect)."""
    if not drop:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    missing = drop - set(rows[0])
    if missing:
        raise SystemExit(f"{path}: no column {sorted(missing)}")
    keep = [i for i, name in enumerate(rows[0]) if name not in drop]
    buf = io.StringIO(newline="")
    writer = csv.writer(buf)
    for row in rows:
        writer.writerow([row[i] for i in keep])
    return hashlib.sha256(buf.getvalue().encode("utf-8")).hexdigest()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for the result folders")
    ap.add_argument("--cli", default=str(Path(sys.executable).parent / "map-testbed"))
    ap.add_argument("--no-ros", action="store_true", help="in-process runs only")
    ap.add_argument("--drop-columns", default="",
                    help="comma list of columns to leave out of each hash (appended columns)")
    ap.add_argument("--hash-only", action="store_true",
                    help="do not run: hash the result folders already in --out")
    args = ap.parse_args()
    drop = {c.strip() for c in args.drop_columns.split(",") if c.strip()}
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
                key = f"{sc}/{kind}/{path}"
                proc = (subprocess.CompletedProcess(cmd, 0, "", "") if args.hash_only
                        else subprocess.run(cmd, capture_output=True, text=True))
                if proc.returncode != 0:
                    hashes[key] = f"FAILED {proc.returncode}: {proc.stderr.strip()[-200:]}"
                else:
                    hashes[key] = csv_hash(d / "timeseries.csv", drop)
                print(key, hashes[key][:16], file=sys.stderr, flush=True)
    print(json.dumps(hashes, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
