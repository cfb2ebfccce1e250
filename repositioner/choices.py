"""Turning command-line choices into a repositioner and a forecast."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from repositioner.base import Forecast, Repositioner
from repositioner.forecasts import make_forecast
from repositioner.registry import make_repositioner
from services.data_paths import data_dir
from services.scenario import Scenario
from services.scenario_build import DEFAULT_TRIPS, make_requests
from services.trips import load_trip_days

OTHER_TAXI_DAY = "taxi_trips_2022-05-17.csv"


def repositioning_params(args: argparse.Namespace) -> dict[str, Any]:
    """The algorithm's parameters as recorded in kpis.json (not the worker count: the results
    do not depend on it, so two runs that differ only in it have identical KPIs)."""
    if args.repositioning == "sampling":
        return {"horizon_s": args.horizon_s, "samples": args.samples, "gamma": args.gamma}
    return {}


def make_repositioner_for(args: argparse.Namespace) -> Repositioner:
    params = repositioning_params(args)
    if args.repositioning == "sampling":
        params["workers"] = args.workers
    return make_repositioner(args.repositioning, **params)


def history_trips_path(args: argparse.Namespace) -> Path:
    """The other taxi day unless --history-trips names a file."""
    if args.history_trips is not None:
        return Path(args.history_trips)
    chicago = data_dir() / "chicago"
    current = Path(args.trips).name if args.trips else DEFAULT_TRIPS
    return chicago / (OTHER_TAXI_DAY if current == DEFAULT_TRIPS else DEFAULT_TRIPS)


def make_forecast_for(args: argparse.Namespace, scenario: Scenario) -> Forecast | None:
    """The forecast the chosen algorithm uses (None for algorithms that use none)."""
    if args.repositioning in ("none", "react"):
        return None
    if args.forecast in ("historical", "learned"):
        # each date of the history file is one history day (a one-day export: one day)
        days = load_trip_days(history_trips_path(args), scenario.network, seed=args.seed)
        others = [make_requests(trips, scenario.network, scenario.params) for trips in days]
        return make_forecast(args.forecast, zoning=scenario.zoning, other_days=others)
    return make_forecast(args.forecast, zoning=scenario.zoning, requests=scenario.requests)
