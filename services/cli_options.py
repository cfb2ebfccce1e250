"""Command-line options and helpers shared by every package's commands.

The dispatcher's, the repositioner's and the simulator client's sub-commands all build a
scenario from the same options and print their progress and error lines the same way; these
live here, below them all, so that every import points down the layers (docs/ARCHITECTURE.md).
The command table itself (`ridepool` and its sub-commands) is `simulator_client.cli.main`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from services.cli_numbers import fraction, iso_date, seed_number
from services.network.core import DENSE_MAX_NODES, ROUTING_MODES
from services.scenario_build import FLEETPY_DEMANDS, SCENARIOS, ScenarioConfig
from services.timefmt import format_hhmm, parse_time_s


def stderr_line(msg: str) -> None:
    """`msg` as one line on stderr, flushed (progress and error lines of every command)."""
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def add_scenario_options(p: argparse.ArgumentParser, *, of_a_run: bool = False) -> None:
    """The scenario options every command that builds a scenario takes (one group). `of_a_run`:
    --scenario and --seed default to a finished run's own (`ridepool view`), not chicago and 0."""
    g = p.add_argument_group("scenario")
    g.add_argument(
        "--scenario",
        choices=SCENARIOS,
        default=None if of_a_run else "chicago",
        help="chicago: taxi day 2022-05-16 on the clipped TNTP network; fleetpy-example: "
        "FleetPy's example network and demand "
        + ("(default: the run's, from its kpis.json)" if of_a_run else "(default chicago)"),
    )
    g.add_argument(
        "--trips",
        type=input_file,
        default=None,
        help="chicago: another Chicago trips file: Data Portal CSV or API / BigQuery columns, "
        ".csv.gz or .zip (default the taxi day in data/chicago)",
    )
    g.add_argument(
        "--graphml",
        type=input_file,
        default=None,
        help="chicago: an osmnx GraphML street graph (default: the clipped TNTP network)",
    )
    g.add_argument(
        "--demand",
        default="example_400",
        help=f"fleetpy-example: a bundled demand ({', '.join(FLEETPY_DEMANDS)}; default "
        "example_400) or the path of a FleetPy demand CSV (rq_time,start,end,request_id)",
    )
    dates = g.add_mutually_exclusive_group()
    dates.add_argument(
        "--date",
        type=iso_date,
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
        type=fraction,
        default=None,
        help="keep this fraction of the requests, in (0, 1], drawn from the seed (default: all)",
    )
    g.add_argument(
        "--time-factor",
        type=float,
        default=None,
        help="travel-time factor on the network's free-flow times (default: calibrated to the "
        "trips' reported durations)",
    )
    g.add_argument(
        "--seed",
        type=seed_number,
        default=None if of_a_run else 0,
        help="seed for placement and the fleet "
        + ("(default: the run's, from its kpis.json)" if of_a_run else "(default 0)"),
    )
    g.add_argument(
        "--routing",
        choices=ROUTING_MODES,
        default="auto",
        help="travel times: dense all-pairs tables (memory-mapped from the cache), on-demand "
        f"Dijkstra rows (bounded cache), or auto: dense up to {DENSE_MAX_NODES:,} nodes "
        "(default auto)",
    )


CHICAGO_ONLY = ("trips", "graphml", "date", "all_dates")
"""Scenario options only the chicago scenario reads (`--demand` is fleetpy-example's)."""


def ignored_scenario_options(args: argparse.Namespace) -> list[str]:
    """The scenario options given that the chosen scenario does not read."""
    if args.scenario == "fleetpy-example":
        given = [k for k in CHICAGO_ONLY if getattr(args, k, None) not in (None, False)]
    else:
        given = ["demand"] if getattr(args, "demand", "example_400") != "example_400" else []
    return ["--" + k.replace("_", "-") for k in given]


def scenario_config(args: argparse.Namespace) -> ScenarioConfig:
    """The `ScenarioConfig` of the options `add_scenario_options` added; a warning line for an
    option the scenario does not read."""
    for option in ignored_scenario_options(args):
        stderr_line(
            f"ridepool: warning: {option} is not read by --scenario {args.scenario}; ignored"
        )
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
        routing=getattr(args, "routing", "auto"),
    )


# -- input files -------------------------------------------------------------------------------


def input_file(text: str) -> Path:
    """argparse type of an option naming a file to read: refused at once if it is missing, a
    folder or cannot be read, before any scenario loads (a file given is checked even where the
    command's other choices would not read it: naming a missing file is a mistake either way)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text!r}: no such file")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    if not os.access(path, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text!r} cannot be read (permission denied)")
    return path


# -- ports -------------------------------------------------------------------------------------

MAX_PORT = 65535


def tcp_port(text: str) -> int:
    """argparse type of a --port a server listens on and others are told: 1 to 65535."""
    return _port(text, lowest=1)


def tcp_port_or_any(text: str) -> int:
    """argparse type of a --port where 0 asks the system for any free port: 0 to 65535."""
    return _port(text, lowest=0)


def _port(text: str, *, lowest: int) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not lowest <= port <= MAX_PORT:
        why = "0 to 65535 (0: any free port)" if lowest == 0 else f"{lowest} to 65535"
        raise argparse.ArgumentTypeError(f"{text!r} is not a TCP port: {why}")
    return port


# -- times -------------------------------------------------------------------------------------

DEFAULT_END_S = {"chicago": 86400.0, "fleetpy-example": 7200.0}
"""The window's end when --end is not given, per scenario (its demand's span)."""
MAX_TIME_S = 48 * 3600.0
"""The latest --start / --end: two days after the scenario's midnight (trips of the next
morning stacked on a day, or a slice that runs past midnight)."""


def add_window_options(g: Any) -> None:
    """--start and --end (text: `time_window_s` reads and checks them)."""
    g.add_argument(
        "--start",
        default=None,
        metavar="TIME",
        help="window start, a time of the scenario's day: 7h, 7h30m, 7:30 or seconds "
        "(default 0h, midnight; 0h to 48h)",
    )
    g.add_argument(
        "--end",
        default=None,
        metavar="TIME",
        help="window end: requests before it are played (default 24h; fleetpy-example 2h; "
        "after --start, at most 48h)",
    )


def time_window_s(start: str | None, end: str | None, *, scenario: str) -> tuple[float, float]:
    """(start_s, end_s) of --start / --end (text as given, None: not given, then 0h and the
    scenario's `DEFAULT_END_S`), checked: 0 <= start < end <= 48 h. ValueError naming the
    option and its value otherwise."""
    start_s = time_option_s("--start", start, 0.0)
    end_s = time_option_s("--end", end, DEFAULT_END_S[scenario])
    if end_s <= start_s:
        said_end = f"--end {end}" if end is not None else f"--end (default {format_hhmm(end_s)})"
        raise ValueError(
            f"--start {start if start is not None else '0h'} ({format_hhmm(start_s)}) is not "
            f"before {said_end}: the window is start <= t < end, so give an --end after it "
            f"(at most {MAX_TIME_S / 3600:g}h)"
        )
    return start_s, end_s


def check_window_s(start_s: float, end_s: float) -> None:
    """0 <= start < end <= 48 h for times that are already seconds (settings, environment)."""
    for name, value in (("start", start_s), ("end", end_s)):
        if not 0.0 <= value <= MAX_TIME_S:
            raise ValueError(
                f"--{name} {value:g} s: must be between 0 and {MAX_TIME_S:g} s "
                f"({MAX_TIME_S / 3600:g}h)"
            )
    if end_s <= start_s:
        raise ValueError(f"--end {end_s:g} s must be after --start {start_s:g} s")


def time_option_s(option: str, text: str | None, default_s: float) -> float:
    """Seconds of a time option's text (`default_s` if None); ValueError naming the option
    and its value for unreadable text or a time outside 0 .. 48 h."""
    if text is None:
        return default_s
    try:
        value_s = parse_time_s(text)
    except ValueError as exc:
        raise ValueError(f"{option} {text}: {exc}") from None
    if not 0.0 <= value_s <= MAX_TIME_S:
        raise ValueError(
            f"{option} {text}: times run from 0h (the scenario's midnight) to "
            f"{MAX_TIME_S / 3600:g}h"
        )
    return value_s


def warn_if_no_trips(requests: Sequence[Any], start_s: float, end_s: float) -> bool:
    """One warning line on stderr if no request falls in [start_s, end_s) (the run goes on,
    with nothing to serve); True if it warned."""
    if any(start_s <= r.time_s < end_s for r in requests):
        return False
    span = (
        f"the scenario's {len(requests):,} trips request rides between "
        f"{format_hhmm(requests[0].time_s)} and {format_hhmm(requests[-1].time_s)}"
        if requests
        else "the scenario has no trips"
    )
    stderr_line(
        f"ridepool: warning: no trips in the window {format_hhmm(start_s)}-"
        f"{format_hhmm(end_s)} ({span}): the fleet has nothing to serve"
    )
    return True


# -- output folders ----------------------------------------------------------------------------


def add_out_options(p: Any, *, what: str = "the run's outputs", required: bool = True) -> None:
    """--out DIR and --overwrite (see `out_folder`)."""
    p.add_argument(
        "--out",
        type=Path,
        required=required,
        help=f"folder for {what}: made if missing; an existing non-empty folder only with "
        "--overwrite, a file never (no default: required)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty --out (files of the same name are replaced, others kept)",
    )


def check_out(out: Path, *, overwrite: bool, option: str = "--out") -> None:
    """ValueError (naming the option and path) unless `out` can take a run's files: missing
    (its nearest existing parent a writable folder), or an empty writable folder, or with
    `overwrite` any writable folder. Nothing is made."""
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise ValueError(f"{option} {out}: exists and is not a folder")
        if not overwrite and any(out.iterdir()):
            raise ValueError(
                f"{option} {out}: the folder is not empty (give --overwrite to write into it, "
                "or another folder)"
            )
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"{option} {out}: the folder is not writable")
        return
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{option} {out}: cannot make the folder ({parent} is a file)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {out}: cannot make the folder ({parent} is not writable)")


@contextlib.contextmanager
def out_folder(out: Path, *, overwrite: bool, option: str = "--out") -> Iterator[Path]:
    """`check_out`, then the folder made (with its missing parents). If the body raises, what
    was made here and is still empty goes again (empty sub-folders the run made in it too; a
    file is never removed), so a failed run leaves no empty folder behind; the exception goes
    on."""
    check_out(out, overwrite=overwrite, option=option)
    top = out  # the highest folder made here (None: `out` was there already)
    made: Path | None = None
    while not top.exists():
        made, top = top, top.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{option} {out}: cannot make the folder ({exc.strerror})") from None
    try:
        yield out
    except BaseException:
        if made is not None:
            _remove_empty_folders(made)
        raise


def _remove_empty_folders(root: Path) -> None:
    """Remove `root` and the folders under it that hold no file (deepest first)."""
    for folder in sorted((p for p in root.rglob("*") if p.is_dir()), reverse=True):
        with contextlib.suppress(OSError):
            folder.rmdir()  # fails, and stays, unless empty
    with contextlib.suppress(OSError):
        root.rmdir()
