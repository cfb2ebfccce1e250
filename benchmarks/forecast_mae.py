"""Forecast accuracy (not speed): MAE per bin and zone pair of each forecast on one Chicago day.

    python benchmarks/forecast_mae.py [--day data/chicago/taxi_trips_2022-05-17.csv]
        [--history data/chicago/taxi_trips_2022-05-16.csv]

Every 900 s tick of the day asks each forecast for the next 2,700 s in 900 s bins (as the
sampling repositioner does) and compares each bin with the day's requests per zone pair.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from repositioner.forecast_error import forecast_mae
from repositioner.forecasts import make_forecast
from services.scenario_build import ScenarioConfig, build_scenario, data_dir, make_requests
from services.trips import load_trips


def main() -> None:
    chicago = data_dir() / "chicago"
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--day", type=Path, default=chicago / "taxi_trips_2022-05-17.csv")
    p.add_argument("--history", type=Path, default=chicago / "taxi_trips_2022-05-16.csv")
    args = p.parse_args()
    sc = build_scenario(ScenarioConfig(trips=args.day))
    trips, _ = load_trips(args.history, sc.network, seed=0)
    history = make_requests(trips, sc.network, sc.params)
    out = {}
    for name in ("perfect", "myopic", "historical", "learned"):
        f = make_forecast(name, zoning=sc.zoning, requests=sc.requests, other_days=[history])
        out[name] = forecast_mae(f, sc.requests, sc.zoning)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
