"""`ridepool simulate`: a scenario run embedded (one process, in-memory state)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from simulator_client.timefmt import parse_time_s

if TYPE_CHECKING:
    from dispatcher.types import AssignmentConfig
    from simulator_client.kpis import RunResult

REPOSITIONING = ("none", "react", "qt", "hor", "sampling")
FORECASTS = ("perfect", "myopic", "historical", "learned")
LOCK_ASSIGNED_HELP = (
    "v2rb: keep a request assigned but not yet picked up with its vehicle (faster; default: any "
    "vehicle may take it at the next batch, the paper's eq. 9)"
)


def add_simulate_parser(sub: Any) -> None:
    from simulator_client.cli import add_scenario_options

    p = sub.add_parser(
        "simulate",
        help="run a scenario embedded: dispatcher, repositioner and world in one process",
        description="Run a scenario embedded (one process, in-memory state). Writes kpis.json, "
        "events.parquet, requests.parquet, vehicles.parquet, fleet_states.csv, zones.csv, "
        "zones.geojson and run.json to --out (docs/OUTPUTS.md) and prints the KPI table.",
    )
    add_scenario_options(p)
    g = p.add_argument_group("run")
    g.add_argument("--fleet", type=int, required=True, help="number of vehicles")
    g.add_argument(
        "--start",
        default=None,
        help="simulation start, e.g. 0h, 7h30m (default 0h; fleetpy-example 0h)",
    )
    g.add_argument(
        "--end", default=None, help="last request time, e.g. 24h (default 24h; fleetpy-example 2h)"
    )
    g.add_argument("--out", type=Path, required=True, help="output folder (created)")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--json", action="store_true", help="print kpis.json instead of the table")
    a = p.add_argument_group("assignment")
    a.add_argument(
        "--assignment",
        choices=("v2rb", "insertion"),
        default="v2rb",
        help="v2rb: bundles + ILP (paper, default); insertion: cheaper heuristic",
    )
    a.add_argument("--lock-assigned", action="store_true", help=LOCK_ASSIGNED_HELP)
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
        type=Path,
        default=None,
        help="historical and learned forecasts: trips export of another day (default: the "
        "other taxi day in data/chicago)",
    )
    r.add_argument("--horizon-s", type=float, default=2700.0, help="sampling horizon H (2700)")
    r.add_argument("--samples", type=int, default=3, help="sampling: number of samples N_S (3)")
    r.add_argument("--gamma", type=float, default=0.5, help="sampling: discount γ (0.5)")
    r.add_argument(
        "--workers",
        type=workers_arg,
        default="auto",
        help="sampling: processes for the samples, a count or 'auto': one per sample up to the "
        "cores free at each step (default auto; results do not depend on it)",
    )
    p.set_defaults(func=cmd_simulate)


def workers_arg(text: str) -> int | str:
    """argparse type of --workers: a count >= 1 or 'auto'."""
    from repositioner.sampling import parse_workers

    try:
        return parse_workers(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def assignment_config_of(args: argparse.Namespace) -> AssignmentConfig:
    """The `AssignmentConfig` of --assignment and --lock-assigned."""
    from dispatcher.types import AssignmentConfig

    return AssignmentConfig(
        method=args.assignment, reassign_unpicked=not getattr(args, "lock_assigned", False)
    )


def cmd_simulate(args: argparse.Namespace) -> int:
    started_s = time.perf_counter()
    from services.scenario_build import build_scenario
    from simulator_client.choices import (
        make_forecast_for,
        make_repositioner_for,
        repositioning_params,
    )
    from simulator_client.cli import _stderr, scenario_config
    from simulator_client.embedded import run_embedded

    if args.fleet <= 0:
        raise ValueError(f"--fleet {args.fleet} must be a positive number of vehicles")
    fleetpy = args.scenario == "fleetpy-example"
    start_s = parse_time_s(args.start) if args.start else 0.0
    end_s = parse_time_s(args.end) if args.end else (7200.0 if fleetpy else 86400.0)
    if end_s <= start_s:
        raise ValueError(f"--end {args.end} must be after --start {args.start}")
    scenario = build_scenario(scenario_config(args), progress=_stderr)
    repositioner = make_repositioner_for(args)
    forecast = make_forecast_for(args, scenario)
    result = run_embedded(
        scenario,
        fleet_size=args.fleet,
        repositioner=repositioner,
        forecast=forecast,
        assignment_config=assignment_config_of(args),
        start_s=start_s,
        end_s=end_s,
        seed=args.seed,
        progress=not args.no_progress,
        repositioning_name=args.repositioning,
        repositioning_params=repositioning_params(args),
        forecast_name=args.forecast if forecast is not None else None,
    )
    return write_and_show(result, args.out, as_json=args.json, args=args, started_s=started_s)


def write_and_show(
    result: RunResult,
    out: Path,
    *,
    as_json: bool,
    args: argparse.Namespace | None = None,
    started_s: float | None = None,
) -> int:
    """A run's outputs to `out` (with run.json when `args` are given: the command's arguments
    and its wall time since `started_s`), its KPIs to stdout (JSON, or a table and where the
    files went); the command's exit status."""
    from services.solver_counts import warning_line
    from simulator_client.kpis import format_kpi_table, write_outputs
    from simulator_client.outputs import run_record

    write_outputs(result, out)
    if args is not None:
        wall_s = time.perf_counter() - (started_s if started_s is not None else time.perf_counter())
        record = run_record(
            command=str(getattr(args, "command", "") or ""),
            argv=sys.argv,
            arguments=vars(args),
            wall_s=wall_s,
        )
        (Path(out) / "run.json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    if as_json:
        print(json.dumps(result.kpis, sort_keys=True, indent=2))  # noqa: T201
    else:
        print(format_kpi_table(result.kpis))  # noqa: T201
        sys.stderr.write(f"outputs in {out}\n")
    warning = warning_line(result.kpis.get("solver"))
    if warning is not None:  # with the summary; on stderr when stdout is JSON for a script
        if as_json:
            sys.stderr.write(warning + "\n")
        else:
            print(warning)  # noqa: T201
    return 0
