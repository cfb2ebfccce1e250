"""Benchmark: the paper-scale day (both taxi days stacked), this code next to another checkout.

    python benchmarks/bench_paper_day.py --old /tmp/old-speed [--start 16h --end 18h]
        [--fleet 460] [--repositioning sampling] [--workers 1] [--out /tmp/paper-day]

The stacked day: the rows of data/chicago/taxi_trips_2022-05-17.csv with their start date
changed to 05/16/2022, appended to taxi_trips_2022-05-16.csv (25,067 requests after the filters).
Runs `ridepool simulate` of the old checkout (its own .venv) and of this one, one after the other,
each in a fresh process (scenario cache warm), with sampling, the perfect forecast, H = 2700 s,
N_S = 3. Prints one JSON object per run (wall, CPU, peak memory, the machine's 1-minute load before
and after, the step-time statistics) and the deterministic KPIs that differ between the two
(none expected).

`--clock cpu` times the steps in CPU seconds of the process (`time.process_time` in place of
`time.perf_counter`): on a shared, overloaded machine the wall-clock step times mostly measure
the other sessions. Use it with `--workers 1 --old-workers 1` (a worker's CPU is not the
parent's).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
TIMING = ("assignment_step_s", "repositioning_step_s", "peak_memory_mb", "kernel_compile_s")
CPU_CLOCK = (
    "import sys, time; time.perf_counter = time.process_time\n"
    "try:\n from simulator_client.cli.main import main\n"
    "except ImportError:\n from simulator_client.cli import main\n"  # before the cli restructure
    "sys.exit(main(sys.argv[1:]))"
)


def stacked_trips(out: Path) -> Path:
    chicago = HERE / "data" / "chicago"
    first = (chicago / "taxi_trips_2022-05-16.csv").read_text().splitlines()
    second = (chicago / "taxi_trips_2022-05-17.csv").read_text().splitlines()[1:]
    moved = []
    for line in second:
        if not line.startswith("05/17/2022 "):
            raise ValueError(f"unexpected start timestamp in {line[:40]!r}")
        moved.append("05/16/2022 " + line[len("05/17/2022 ") :])
    path = out / "taxi_trips_2022-05-16+17.csv"
    path.write_text("\n".join(first + moved) + "\n")
    return path


def run(checkout: Path, trips: Path, out: Path, args: argparse.Namespace) -> dict:
    venv = checkout / ".venv" / "bin"
    head = [str(venv / "ridepool")]
    if args.clock == "cpu":
        head = [str(venv / "python"), "-c", CPU_CLOCK]
    cmd = [
        *head,
        "simulate",
        "--trips", str(trips),
        "--fleet", str(args.fleet),
        "--start", args.start,
        "--end", args.end,
        "--repositioning", args.repositioning,
        "--forecast", "perfect",
        "--horizon-s", "2700",
        "--samples", "3",
        "--out", str(out),
        "--no-progress",
        "--json",
    ]  # fmt: skip
    if args.workers is not None:
        cmd += ["--workers", args.workers]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    shutil.rmtree(out, ignore_errors=True)  # this benchmark's own folder: a fresh --out each time
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=checkout)
    wall_s = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    kpis = json.loads((out / "kpis.json").read_text())
    return {
        "checkout": str(checkout),
        "step_clock": args.clock,
        "wall_s": wall_s,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "peak_rss_mb": after.ru_maxrss / 1024.0,
        "load_1min_before": load_before,
        "load_1min_after": os.getloadavg()[0],
        "requests": kpis["requests"],
        "served_share": kpis["served_share"],
        "assignment_step_s": kpis["assignment_step_s"],
        "repositioning_step_s": kpis["repositioning_step_s"],
        "kpis": kpis,
    }


def differing_kpis(a: dict, b: dict, *, ignore: tuple[str, ...] = ()) -> dict[str, list]:
    """The kpis.json keys whose values differ between `a` and `b`, timing keys and `ignore`
    left out: {key: [a's, b's]}."""
    keys = (set(a) | set(b)) - set(TIMING) - set(ignore)
    return {k: [a.get(k), b.get(k)] for k in sorted(keys) if a.get(k) != b.get(k)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--old", type=Path, required=True, help="the other checkout (with .venv)")
    ap.add_argument("--start", default="0h")
    ap.add_argument("--end", default="24h")
    ap.add_argument("--fleet", type=int, default=460)
    ap.add_argument("--repositioning", default="sampling")
    ap.add_argument("--workers", default=None, help="--workers of the new code (default: its own)")
    ap.add_argument(
        "--old-workers",
        default=None,
        help="--workers of the old checkout (default: none passed, its own default; a checkout "
        "from before the option would reject it)",
    )
    ap.add_argument("--out", type=Path, default=Path("/tmp/paper-day"))
    ap.add_argument("--new-only", action="store_true", help="skip the old checkout")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall", help="step timer")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    trips = stacked_trips(args.out)
    results = {}
    if not args.new_only:
        old_args = argparse.Namespace(**{**vars(args), "workers": args.old_workers})
        results["old"] = run(args.old, trips, args.out / "old", old_args)
    results["new"] = run(HERE, trips, args.out / "new", args)
    report = {k: {x: y for x, y in v.items() if x != "kpis"} for k, v in results.items()}
    if "old" in results:
        report["differing_kpis"] = differing_kpis(
            results["old"]["kpis"], results["new"]["kpis"], ignore=("routing",)
        )
        report["wall_ratio"] = results["old"]["wall_s"] / results["new"]["wall_s"]
        report["cpu_ratio"] = results["old"]["cpu_s"] / results["new"]["cpu_s"]
    print(json.dumps(report, indent=2, sort_keys=True))


if __name__ == "__main__":
    sys.exit(main())
