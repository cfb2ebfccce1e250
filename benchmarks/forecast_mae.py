"""Forecast accuracy (not speed): MAE per bin and zone pair of each forecast on one Chicago day.

    python benchmarks/forecast_mae.py [--day data/chicago/taxi_trips_2022-05-17.csv]
        [--history data/chicago/taxi_trips_2022-05-16.csv] [--split]

Every 900 s tick of the day asks each forecast for the next 2,700 s in 900 s bins (as the
sampling repositioner does, with the snapshot's recent requests: the last hour) and compares
each bin with the day's requests per zone pair (`pair`), per origin zone (`origin`) and in
total (`total`).

`--split` fits the learned forecast's smoothing widths on the history day alone (the day the
case study scores is not read): its requests go at random (seed 20220516) to half A or half B,
the forecast is fitted on A and scored on B from 05:00 (the history's first hour) and back, for
each `volume_bins` x `window_bins`; the table is the mean of the two directions.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from repositioner.forecast_error import forecast_mae
from repositioner.forecast_learned import LearnedForecast
from repositioner.forecasts import make_forecast
from services.domain import Request
from services.scenario_build import ScenarioConfig, build_scenario, data_dir, make_requests
from services.trips import load_trips
from services.zones import Zoning

SPLIT_SEED = 20220516
VOLUME_BINS = (0, 1, 2, 4, 6)
WINDOW_BINS = (4, 8, 12)


def split_scores(history: Sequence[Request], zoning: Zoning) -> list[dict[str, float]]:
    """MAE of the learned forecast fitted on one random half of `history`, scored on the other."""
    u = np.random.default_rng(SPLIT_SEED).random(len(history))
    halves = (
        [r for r, x in zip(history, u, strict=True) if x < 0.5],
        [r for r, x in zip(history, u, strict=True) if x >= 0.5],
    )
    rows = []
    for volume_bins in VOLUME_BINS:
        for window_bins in WINDOW_BINS:
            scores = [
                forecast_mae(
                    LearnedForecast(
                        [fit], zoning, volume_bins=volume_bins, window_bins=window_bins
                    ),
                    score,
                    zoning,
                    start_s=5 * 3600.0,
                )
                for fit, score in (halves, halves[::-1])
            ]
            row = {key: float(np.mean([s[key] for s in scores])) for key in scores[0]}
            rows.append({"volume_bins": volume_bins, "window_bins": window_bins, **row})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    chicago = data_dir() / "chicago"
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--day", type=Path, default=chicago / "taxi_trips_2022-05-17.csv")
    p.add_argument("--history", type=Path, default=chicago / "taxi_trips_2022-05-16.csv")
    p.add_argument("--split", action="store_true", help="fit the widths on the history day alone")
    args = p.parse_args()
    sc = build_scenario(ScenarioConfig(trips=args.day))
    trips, _ = load_trips(args.history, sc.network, seed=0)
    history = make_requests(trips, sc.network, sc.params)
    if args.split:
        split_scores(history, sc.zoning)
        return
    out = {}
    for name in ("perfect", "myopic", "historical", "learned"):
        f = make_forecast(name, zoning=sc.zoning, requests=sc.requests, other_days=[history])
        out[name] = forecast_mae(f, sc.requests, sc.zoning)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
