"""The repositioning options of every command that runs a repositioner (`ridepool simulate`,
`repositioner`, `replay`, `up`, the experiment grid): one definition, the same names, defaults
and help everywhere."""

from __future__ import annotations

import argparse

from repositioner.forecasts import FORECAST_NAMES
from repositioner.registry import REPOSITIONER_NAMES
from services.cli_numbers import positive_count, positive_seconds, unit_interval
from services.cli_options import input_file

REPOSITIONING = REPOSITIONER_NAMES
FORECASTS = FORECAST_NAMES


def add_repositioning_options(p: argparse.ArgumentParser) -> None:
    """--repositioning, --forecast, --history-trips and the sampling parameters (one group)."""
    r = p.add_argument_group("repositioning")
    r.add_argument(
        "--repositioning",
        choices=REPOSITIONING,
        default="none",
        help="algorithm run every 900 s (default none)",
    )
    r.add_argument(
        "--forecast",
        choices=FORECASTS,
        default="perfect",
        help="demand forecast for qt, hor and sampling (default perfect)",
    )
    r.add_argument(
        "--history-trips",
        type=input_file,
        default=None,
        help="historical and learned forecasts: trips export of another day, or of several "
        "(each date one history day) (default: the other taxi day in data/chicago)",
    )
    r.add_argument(
        "--horizon-s",
        type=positive_seconds,
        default=2700.0,
        help="sampling: horizon H in s (default %(default)g s)",
    )
    r.add_argument(
        "--samples",
        type=positive_count,
        default=3,
        help="sampling: number of samples N_S (default %(default)s)",
    )
    r.add_argument(
        "--gamma",
        type=unit_interval,
        default=0.5,
        help="sampling: discount factor γ, in [0, 1] (default %(default)g)",
    )
    r.add_argument(
        "--workers",
        type=workers_arg,
        default="auto",
        help="sampling: processes for the samples, a count or 'auto': at each step the first "
        "sample runs in this process, the others on one process each (up to the cores free) "
        "only if it took 0.25 s of CPU or more (default auto; results do not depend on it)",
    )


def workers_arg(text: str) -> int | str:
    """argparse type of --workers: a count >= 1 or 'auto'."""
    try:
        return parse_workers(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def parse_workers(value: int | str) -> int | str:
    """A worker count (>= 1) or "auto"; anything else is a ValueError naming the value."""
    if value == "auto":
        return "auto"
    try:
        count = int(value)
    except (TypeError, ValueError):
        raise ValueError(f"workers must be a count >= 1 or 'auto', got {value!r}") from None
    if count < 1 or str(count) != str(value).strip():
        raise ValueError(f"workers must be a count >= 1 or 'auto', got {value!r}")
    return count
