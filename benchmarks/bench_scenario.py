"""Benchmark: cold scenario build, warm load, and one best insertion into a 4-stop schedule.

    python benchmarks/bench_scenario.py [--scenario chicago] [--insertions 5000]

Prints one JSON object. The cold build runs in a subprocess with an empty cache folder; the warm
load in a fresh subprocess reusing that folder (so imports are counted in both, as a user sees it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

CHILD = """
import time, sys
t0 = time.perf_counter()
from services.scenario_build import ScenarioConfig, build_scenario
s = build_scenario(ScenarioConfig(name=sys.argv[1]))
print(time.perf_counter() - t0, s.summary["requests"], s.summary["zones"])
"""


def timed_build(scenario: str, cache: str) -> tuple[float, str]:
    env = dict(os.environ, RIDEPOOL_CACHE_DIR=cache)
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", CHILD, scenario],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    wall = time.perf_counter() - t0
    return wall, " ".join(out[1:])


def insertion_timings(scenario_name: str, count: int, seed: int) -> list[float]:
    """Median-able timings of best_insertion of a random request into random 4-stop schedules."""
    from services.domain import VehiclePlan
    from services.ids import VehicleId
    from services.scenario_build import ScenarioConfig, build_scenario
    from services.schedules import Timing, best_insertion

    sc = build_scenario(ScenarioConfig(name=scenario_name))
    net, params = sc.network, sc.params
    timing = Timing(net.tt_flat, net.node_count, params.boarding_s)
    rng = np.random.default_rng(seed)
    reqs = sc.requests
    by_id = {r.id: r for r in reqs}
    cases = []
    # Build feasible 4-stop schedules from pairs of real requests close in time and space.
    while len(cases) < 200:
        a = reqs[int(rng.integers(len(reqs)))]
        near = [r for r in reqs if 0 <= r.time_s - a.time_s < 300 and r.id != a.id][:30]
        if len(near) < 2:
            continue
        b, c = near[int(rng.integers(len(near)))], near[int(rng.integers(len(near)))]
        if c.id == b.id:
            continue
        v = VehiclePlan(VehicleId(0), a.origin, a.time_s, params.capacity_seats)
        s1 = best_insertion(v, (), a, by_id, timing)
        s2 = s1 and best_insertion(v, s1.schedule, b, by_id, timing)
        if s2 and len(s2.schedule) == 4:
            cases.append((v, s2.schedule, c))
    times = []
    for k in range(count):
        v, sched, c = cases[k % len(cases)]
        t0 = time.perf_counter()
        best_insertion(v, sched, c, by_id, timing)
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="chicago")
    ap.add_argument("--insertions", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        cold_s, what = timed_build(args.scenario, cache)
        warm = [timed_build(args.scenario, cache)[0] for _ in range(3)]
    ins = insertion_timings(args.scenario, args.insertions, args.seed)
    print(
        json.dumps(
            {
                "scenario": args.scenario,
                "built": what,
                "cold_build_s": round(cold_s, 2),
                "warm_load_s_median": round(float(np.median(warm)), 2),
                "insertion_4_stops_us_median": round(float(np.median(ins)) * 1e6, 1),
                "insertion_4_stops_us_p95": round(float(np.percentile(ins, 95)) * 1e6, 1),
                "insertions": len(ins),
                "target": {"cold_build_s": 60, "warm_load_s": 2, "insertion_us_median": 50},
            }
        )
    )


if __name__ == "__main__":
    main()
