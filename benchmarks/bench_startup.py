"""Benchmark: a whole short `ridepool` process, this code next to another checkout, alternated.

    python benchmarks/bench_startup.py --old /tmp/startup-old [--reps 5] [--out /tmp/startup-bench]

Each repetition runs, for the old checkout (its own .venv) and for this one, in alternating order
(old first in even repetitions, new first in odd ones), each in a fresh process under
`/usr/bin/time`:
  - `ridepool --help` and `ridepool simulate --help`;
  - FleetPy's example scenario without repositioning (`ridepool simulate --scenario
    fleetpy-example --demand example_400 --fleet 10 --repositioning none`), scenario cache warm
    ($RIDEPOOL_CACHE_DIR; one untimed run of each checkout first warms it and numba's kernel
    cache).
Records per process: user and system CPU seconds, wall seconds, peak resident memory (MB,
`/usr/bin/time`'s %M) and the machine's 1-minute load before it. Prints one JSON line per process,
then per command the medians of old and new and their ratios, and whether the two runs'
deterministic KPIs (kpis.json without the timing keys) are identical.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_paper_day import HERE, differing_kpis  # noqa: E402

FLEETPY = [
    "simulate",
    "--scenario",
    "fleetpy-example",
    "--demand",
    "example_400",
    "--fleet",
    "10",
    "--repositioning",
    "none",
    "--overwrite",
    "--no-progress",
]
COMMANDS = {
    "help": ["--help"],
    "simulate_help": ["simulate", "--help"],
    "fleetpy_run": FLEETPY,
}


def timed(checkout: Path, argv: list[str]) -> dict:
    """One process of `checkout`'s ridepool: CPU, wall, peak memory, load before."""
    exe = checkout / ".venv" / "bin" / "ridepool"
    load_before = os.getloadavg()[0]
    fmt = "TIMED %U %S %e %M"
    done = subprocess.run(
        ["/usr/bin/time", "-f", fmt, str(exe), *argv],
        capture_output=True,
        text=True,
        check=False,
    )
    line = [x for x in done.stderr.splitlines() if x.startswith("TIMED ")][-1]
    user_s, sys_s, wall_s, max_kb = (float(x) for x in line.split()[1:])
    if done.returncode != 0:
        raise RuntimeError(f"{exe} {' '.join(argv)} exited {done.returncode}: {done.stderr}")
    return {
        "user_s": user_s,
        "sys_s": sys_s,
        "cpu_s": round(user_s + sys_s, 3),
        "wall_s": wall_s,
        "peak_mb": round(max_kb / 1024.0, 1),
        "load_1min_before": round(load_before, 2),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", type=Path, required=True, help="old checkout (with its .venv)")
    ap.add_argument("--new", type=Path, default=HERE, help="new checkout (default: this one)")
    ap.add_argument("--reps", type=int, default=5, help="repetitions (default 5)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/startup-bench"), help="run folders")
    args = ap.parse_args()
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    args.out.mkdir(parents=True, exist_ok=True)
    for name, tree in trees.items():  # warm the scenario cache and numba's kernels
        timed(tree, [*FLEETPY, "--out", str(args.out / f"warm-{name}")])
    results: dict[str, dict[str, list[dict]]] = {c: {"old": [], "new": []} for c in COMMANDS}
    for rep in range(args.reps):
        order = ("old", "new") if rep % 2 == 0 else ("new", "old")
        for command, argv in COMMANDS.items():
            for name in order:
                extra = ["--out", str(args.out / f"{name}-{rep}")] if argv is FLEETPY else []
                row = timed(trees[name], [*argv, *extra])
                row.update(command=command, tree=name, rep=rep)
                results[command][name].append(row)
                print(json.dumps(row), flush=True)
    summary = {}
    for command, by_tree in results.items():
        med = {
            name: {
                key: statistics.median(r[key] for r in rows)
                for key in ("cpu_s", "wall_s", "peak_mb", "load_1min_before")
            }
            for name, rows in by_tree.items()
        }
        med["cpu_ratio_old_over_new"] = round(med["old"]["cpu_s"] / med["new"]["cpu_s"], 2)
        med["wall_ratio_old_over_new"] = round(med["old"]["wall_s"] / med["new"]["wall_s"], 2)
        summary[command] = med
    differing = {}
    for rep in range(args.reps):
        old = json.loads((args.out / f"old-{rep}" / "kpis.json").read_text())
        new = json.loads((args.out / f"new-{rep}" / "kpis.json").read_text())
        differing.update(differing_kpis(old, new))
    summary["fleetpy_differing_kpis"] = differing
    print(json.dumps(summary, indent=2))
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if not differing else 1


if __name__ == "__main__":
    sys.exit(main())
