"""Benchmark: loading a 1,000,000-row Chicago trips file, this checkout against an older one.

    git worktree add /tmp/old-loader 3f69cb4
    python benchmarks/bench_loader.py --old /tmp/old-loader [--rows 1000000] [--gzip]

The file is made in a temporary folder from the rows of the bundled taxi days (drawn with
replacement, trip seconds and miles jittered by up to ±10 %, start times kept but all moved to
2022-05-16, so the file holds one date as the loader wants), in the Data Portal's column layout.
Each loader runs in its own child process with the code's folder first on `sys.path`: the
child loads the Chicago network (from the cache), resets its peak-RSS counter
(`/proc/self/clear_refs`), calls `load_trips` on the file, and reports the wall time of that
call, the process's peak RSS during it (VmHWM, the network's ~220 MB included) and the RSS
before it. Prints one JSON object with both results and the ratios (old / new).
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
DAYS = ("taxi_trips_2022-05-16.csv", "taxi_trips_2022-05-17.csv")

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from services.network import load_tntp_chicago
from services.trips import load_trips
chicago = Path(sys.argv[1]) / "data" / "chicago"
tntp = chicago / "network_tntp"
net = load_tntp_chicago(tntp / "ChicagoRegional_net.tntp",
                        tntp / "ChicagoRegional_node_wgs84.csv",
                        chicago / "city_boundary.geojson")

def status(field):
    for line in open("/proc/self/status"):
        if line.startswith(field):
            return int(line.split()[1]) / 1024.0
before_mb = status("VmRSS:")
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # reset VmHWM to the current RSS
t0 = time.perf_counter()
table, report = load_trips(Path(sys.argv[2]), net, seed=0)
wall_s = time.perf_counter() - t0
print(json.dumps({
    "wall_s": round(wall_s, 2),
    "peak_rss_mb": round(status("VmHWM:"), 1),
    "rss_before_load_mb": round(before_mb, 1),
    "process_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    "read": report.read,
    "kept": report.kept,
}))
"""


def make_file(folder: Path, rows: int, *, seed: int, compress: bool) -> Path:
    """`rows` trips drawn from the bundled taxi days, seconds and miles jittered."""
    chicago = ROOT / "data" / "chicago"
    days = pd.concat([pd.read_csv(chicago / d, dtype=str, keep_default_na=False) for d in DAYS])
    rng = np.random.default_rng(seed)
    out = days.iloc[rng.integers(0, len(days), size=rows)].reset_index(drop=True)
    for column, decimals in (("TRIP_SECONDS", 0), ("TRIP_MILES", 2)):
        value = pd.to_numeric(out[column], errors="coerce")
        jittered = (value * rng.uniform(0.9, 1.1, size=rows)).round(decimals)
        text = jittered.map(lambda v, d=decimals: "" if v != v else f"{v:.{d}f}")
        out[column] = text
    start = out["TRIP_START_TIMESTAMP"]
    out["TRIP_START_TIMESTAMP"] = "05/16/2022" + start.str.slice(10)
    path = folder / ("trips_1m.csv.gz" if compress else "trips_1m.csv")
    if compress:
        with gzip.open(path, "wt", newline="", compresslevel=6) as fh:
            out.to_csv(fh, index=False)
    else:
        out.to_csv(path, index=False)
    return path


def run_loader(code_root: Path, path: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(code_root))
    result = subprocess.run(
        [sys.executable, "-c", CHILD, str(code_root), str(path)],
        env=env,
        capture_output=True,
        text=True,
        cwd=code_root,
    )
    if result.returncode != 0:
        raise SystemExit(f"the loader of {code_root} failed:\n{result.stderr}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--old", type=Path, default=None, help="a checkout of the older code")
    parser.add_argument("--gzip", action="store_true", help="write and load the file gzipped")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench_loader_"))
    try:
        path = make_file(folder, args.rows, seed=args.seed, compress=args.gzip)
        result: dict[str, object] = {
            "rows": args.rows,
            "file": path.name,
            "file_mb": round(path.stat().st_size / 2**20, 1),
            "load_average": os.getloadavg(),
            "new": run_loader(ROOT, path),
        }
        if args.old is not None:
            old = run_loader(args.old.resolve(), path)
            new = result["new"]
            assert isinstance(new, dict)
            result["old"] = old
            result["wall_ratio_old_over_new"] = round(old["wall_s"] / new["wall_s"], 2)
            result["peak_ratio_old_over_new"] = round(old["peak_rss_mb"] / new["peak_rss_mb"], 2)
        print(json.dumps(result, indent=2))  # noqa: T201
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
