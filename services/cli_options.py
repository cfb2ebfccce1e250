"""Command-line options and helpers shared by every package's commands.

The dispatcher's, the repositioner's and the simulator client's sub-commands all build a
scenario from the same options and print their progress and error lines the same way; these
live here, below them all, so that every import points down the layers (docs/ARCHITECTURE.md).
The command table itself (`ridepool` and its sub-commands) is `simulator_client.cli.main`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.scenario_build import FLEETPY_DEMANDS, SCENARIOS, ScenarioConfig


def stderr_line(msg: str) -> None:
    """`msg` as one line on stderr, flushed (progress and error lines of every command)."""
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    """The scenario options every command that builds a scenario takes (one group)."""
    g = p.add_argument_group("scenario")
    g.add_argument(
        "--scenario",
        choices=SCENARIOS,
        default="chicago",
        help="chicago: taxi day 2022-05-16 on the clipped TNTP network (default); "
        "fleetpy-example: FleetPy's example network and demand",
    )
    g.add_argument(
        "--trips",
        type=Path,
        default=None,
        help="chicago: another Chicago Data Portal trips export (taxi or TNC columns)",
    )
    g.add_argument(
        "--graphml",
        type=Path,
        default=None,
        help="chicago: an osmnx GraphML street graph instead of the TNTP network",
    )
    g.add_argument(
        "--demand",
        choices=FLEETPY_DEMANDS,
        default="example_400",
        help="fleetpy-example: which demand file (default example_400)",
    )
    dates = g.add_mutually_exclusive_group()
    dates.add_argument(
        "--date",
        default=None,
        help="keep only trips starting on this date YYYY-MM-DD (default: the file must hold one)",
    )
    dates.add_argument(
        "--all-dates",
        action="store_true",
        help="a trips file of several dates: stack them all on one day (by time of day)",
    )
    g.add_argument(
        "--subsample",
        type=float,
        default=None,
        help="keep this fraction of the requests (0-1], drawn from the seed",
    )
    g.add_argument(
        "--time-factor",
        type=float,
        default=None,
        help="travel-time factor instead of the calibrated one",
    )
    g.add_argument(
        "--seed", type=int, default=0, help="seed for placement and the fleet (default 0)"
    )


def scenario_config(args: argparse.Namespace) -> ScenarioConfig:
    """The `ScenarioConfig` of the options `add_scenario_options` added."""
    return ScenarioConfig(
        name=args.scenario,
        trips=args.trips,
        graphml=args.graphml,
        demand=args.demand,
        date=args.date,
        all_dates=getattr(args, "all_dates", False),
        subsample=args.subsample,
        seed=args.seed,
        time_factor=args.time_factor,
    )
