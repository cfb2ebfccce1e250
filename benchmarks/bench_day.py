"""Benchmark: the whole default Chicago day embedded, and its assignment (and repositioning) steps.

    python benchmarks/bench_day.py [--fleet 200] [--repositioning none] [--forecast perfect]
                                   [--start 0h --end 24h] [--assignment v2rb]

Prints one JSON object: wall time of the run (scenario load excluded and reported apart), the
per-batch assignment step (median, p95, max), the repositioning step, and the served share.
"""

from __future__ import annotations

import argparse
import json
import time

from dispatcher.types import AssignmentConfig
from repositioner.forecasts import make_forecast
from repositioner.registry import make_repositioner
from services.scenario_build import ScenarioConfig, build_scenario
from services.timefmt import parse_time_s
from simulator_client.run.embedded import run_embedded


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--fleet", type=int, default=200)
    ap.add_argument("--repositioning", default="none")
    ap.add_argument("--forecast", default="perfect")
    ap.add_argument("--assignment", default="v2rb", choices=("v2rb", "insertion"))
    ap.add_argument("--start", default="0h")
    ap.add_argument("--end", default="24h")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    scenario = build_scenario(ScenarioConfig(seed=args.seed))
    load_s = time.perf_counter() - t0
    forecast = None
    if args.repositioning not in ("none", "react"):
        forecast = make_forecast(args.forecast, zoning=scenario.zoning, requests=scenario.requests)
    t1 = time.perf_counter()
    result = run_embedded(
        scenario,
        fleet_size=args.fleet,
        repositioner=make_repositioner(args.repositioning),
        forecast=forecast,
        assignment_config=AssignmentConfig(method=args.assignment),
        start_s=parse_time_s(args.start),
        end_s=parse_time_s(args.end),
        seed=args.seed,
        progress=False,
    )
    run_s = time.perf_counter() - t1
    k = result.kpis
    print(
        json.dumps(
            {
                "fleet": args.fleet,
                "repositioning": args.repositioning,
                "forecast": args.forecast if forecast is not None else None,
                "assignment": args.assignment,
                "window": [args.start, args.end],
                "scenario_load_s": round(load_s, 2),
                "run_wall_s": round(run_s, 1),
                "assignment_step_s": k["assignment_step_s"],
                "repositioning_step_s": k["repositioning_step_s"],
                "requests": k["requests"],
                "served_share": k["served_share"],
                "targets": {"assignment_median_s": 0.3, "assignment_p95_s": 1.5, "day_wall_s": 600},
            }
        )
    )


if __name__ == "__main__":
    main()
