"""Forecast accuracy (not speed): error per bin and zone pair of each forecast on one Chicago day.

    python benchmarks/forecast_mae.py [--day data/chicago/taxi_trips_2022-05-17.csv]
        [--history data/chicago/taxi_trips_2022-05-16.csv] [--split | --reverse]

Every 900 s tick of the day asks each forecast for the next 2,700 s in 900 s bins (as the
sampling repositioner does, with the snapshot's recent requests: the last hour) and compares
each bin with the day's requests per zone pair (`pair`), per origin zone (`origin`) and in
total (`total`): mean absolute errors, and mean squared ones (`pair_mse`, `origin_mse`;
`repositioner.forecast_validation`). `zero` (a forecast of no request) is a reference; the
learned forecast's two validated candidates (`CANDIDATE_1`, `CANDIDATE_2`, not its defaults)
are scored beside it.

The two validations of the learned forecast's parameters (`CANDIDATES`; neither scores `--day`
with a forecast fitted on `--history`):
- `--split`: the history day's requests go at random (seed 20220516) to half A or half B, the
  forecast is fitted on A and scored on B from 05:00 (the history's first hour) and back; the
  table is the mean of the two directions;
- `--reverse`: fitted on `--day`, scored on `--history` from 06:00 (its first hour, 05:00, would
  find no request in the hour before it: the 2022-05-16 export starts at 05:00).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from repositioner.forecast_error import forecast_errors
from repositioner.forecast_learned import LearnedForecast
from repositioner.forecast_validation import poisson_halves
from repositioner.forecasts import bin_count, make_forecast
from services.data_paths import data_dir
from services.domain import Request
from services.scenario_build import ScenarioConfig, build_scenario, make_requests
from services.trips import load_trips
from services.zones import Zoning

SPLIT_SEED = 20220516
SPLIT_START_S = 5 * 3600.0
REVERSE_START_S = 6 * 3600.0
CANDIDATE_1: dict[str, Any] = {
    "destination_window_bins": 24,
    "destination_pseudo_count": 1000.0,
    "pseudo_count": 100.0,
    "origin_pseudo_count": 30.0,
}
"""The validations' choice: destinations shrunk towards ± 6 h, k = 100, k_o = 30."""
CANDIDATE_2: dict[str, Any] = {"pseudo_count": 100.0, "origin_pseudo_count": 30.0}
"""The reverse direction's level pseudo-counts alone."""
CANDIDATES: list[dict[str, Any]] = [
    *({"volume_bins": v, "window_bins": w} for v in (0, 1, 2, 4, 6) for w in (4, 8, 12)),
    *(
        {"destination_window_bins": w, "destination_pseudo_count": a}
        for w in (12, 16, 24, 36)
        for a in (100.0, 300.0, 1000.0, 3000.0)
    ),
    *({"origin_pseudo_count": k} for k in (3.0, 20.0, 30.0, 50.0, 100.0, 1e9)),
    *({"pseudo_count": k} for k in (3.0, 30.0, 100.0, 300.0, 1000.0)),
    *({"level_decay_s": tau} for tau in (1800.0, 3600.0, 7200.0)),
    CANDIDATE_2,
    CANDIDATE_2 | {"level_decay_s": 7200.0},
    CANDIDATE_1,
]
"""LearnedForecast keyword arguments over its defaults (volume_bins 4, window_bins 8, no
destination shrinkage, k = k_o = 10, no level decay): each one row of `--split` / `--reverse`."""


class ZeroForecast:
    """No request anywhere: the reference an absolute error per zone pair flatters."""

    def __init__(self, zoning: Zoning) -> None:
        self.zone_count = zoning.zone_count

    def rates(
        self, now_s: float, *, horizon_s: float, bin_s: float, recent_requests: Sequence = ()
    ) -> np.ndarray:
        z = self.zone_count
        return np.zeros((bin_count(horizon_s, bin_s), z, z))


def validate(
    fits_and_scores: Sequence[tuple[Sequence[Request], Sequence[Request]]],
    zoning: Zoning,
    start_s: float,
) -> None:
    """For each candidate: errors of the learned forecast fitted on each `fit`, scored on its
    `score` from `start_s`, averaged over the pairs; one JSON line a candidate."""
    for params in CANDIDATES:
        scores = [
            forecast_errors(
                LearnedForecast([fit], zoning, **params), score, zoning, start_s=start_s
            )
            for fit, score in fits_and_scores
        ]
        row = {key: float(np.mean([s[key] for s in scores])) for key in scores[0]}
        print(json.dumps({"params": params, **row}), flush=True)


def main() -> None:
    chicago = data_dir() / "chicago"
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--day", type=Path, default=chicago / "taxi_trips_2022-05-17.csv")
    p.add_argument("--history", type=Path, default=chicago / "taxi_trips_2022-05-16.csv")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--split", action="store_true", help="validate on halves of the history")
    which.add_argument(
        "--reverse", action="store_true", help="validate fitted on --day, scored on --history"
    )
    args = p.parse_args()
    sc = build_scenario(ScenarioConfig(trips=args.day))
    trips, _ = load_trips(args.history, sc.network, seed=0)
    history = make_requests(trips, sc.network, sc.params)
    if args.split:
        halves = poisson_halves(history, SPLIT_SEED)
        validate([halves, halves[::-1]], sc.zoning, SPLIT_START_S)
        return
    if args.reverse:
        validate([(sc.requests, history)], sc.zoning, REVERSE_START_S)
        return
    out = {"zero": forecast_errors(ZeroForecast(sc.zoning), sc.requests, sc.zoning)}
    for name in ("perfect", "myopic", "historical", "learned"):
        f = make_forecast(name, zoning=sc.zoning, requests=sc.requests, other_days=[history])
        out[name] = forecast_errors(f, sc.requests, sc.zoning)
    for name, params in (("candidate 1", CANDIDATE_1), ("candidate 2", CANDIDATE_2)):
        f = LearnedForecast([history], sc.zoning, **params)
        out[f"learned, {name}"] = forecast_errors(f, sc.requests, sc.zoning)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
