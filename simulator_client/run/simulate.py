"""`ridepool simulate`: a scenario run embedded (one process, in-memory state)."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from services.ids import NodeId

if TYPE_CHECKING:
    from simulator_client.run.kpis import RunResult


def add_simulate_parser(sub: Any) -> None:
    from dispatcher.options import LOCK_ASSIGNED_HELP
    from repositioner.options import add_repositioning_options
    from services.cli_options import add_out_options, add_scenario_options, add_window_options
    from simulator_client.run.rules import add_rules_options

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
    add_window_options(g)
    add_out_options(g)
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--json", action="store_true", help="print kpis.json instead of the table")
    g.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="run seeds --seed .. --seed + K - 1, each in <out>/seed_<s>/, and report each KPI's "
        "mean, sd and 95 %% CI (table and <out>/seeds.json; default 1: one run in <out>)",
    )
    a = p.add_argument_group("assignment")
    a.add_argument(
        "--assignment",
        choices=("v2rb", "insertion"),
        default="v2rb",
        help="v2rb: bundles + ILP (paper, default); insertion: cheaper heuristic",
    )
    a.add_argument("--lock-assigned", action="store_true", help=LOCK_ASSIGNED_HELP)
    add_repositioning_options(p)
    add_rules_options(p)
    p.set_defaults(func=cmd_simulate)


def cmd_simulate(args: argparse.Namespace) -> int:
    started_s = time.perf_counter()
    from dataclasses import replace

    from dispatcher.options import assignment_config_of
    from services.cli_options import (
        out_folder,
        scenario_config,
        stderr_line,
        time_window_s,
        warn_if_no_trips,
    )
    from services.scenario_build import build_scenario
    from simulator_client.run.rules import apply_rules

    if args.fleet <= 0:
        raise ValueError(f"--fleet {args.fleet} must be a positive number of vehicles")
    if args.seeds < 1:
        raise ValueError(f"--seeds {args.seeds} must be at least 1")
    start_s, end_s = time_window_s(args.start, args.end, scenario=args.scenario)
    with out_folder(args.out, overwrite=args.overwrite):
        config = scenario_config(args)
        params, assignment = apply_rules(args, config.params, assignment_config_of(args))
        config = replace(config, params=params)
        scenario = build_scenario(config, progress=stderr_line)
        warn_if_no_trips(scenario.requests, start_s, end_s)
        if args.seeds == 1:
            result = _run_one(args, scenario, assignment, args.seed, start_s, end_s)
            return write_and_show(
                result, args.out, as_json=args.json, args=args, started_s=started_s
            )
        return _run_seeds(args, config, scenario, assignment, start_s, end_s)


def _run_one(
    args: argparse.Namespace,
    scenario: Any,
    assignment: Any,
    seed: int,
    start_s: float,
    end_s: float,
) -> RunResult:
    from repositioner.choices import (
        make_forecast_for,
        make_repositioner_for,
        repositioning_params,
    )
    from simulator_client.run.embedded import run_embedded
    from simulator_client.run.rules import placed_start_nodes, read_positions, rules_of

    seeded = argparse.Namespace(**{**vars(args), "seed": seed})
    repositioner = make_repositioner_for(seeded)
    forecast = make_forecast_for(seeded, scenario)
    placement = rules_of(args)["fleet_placement"]
    start_nodes: list[int] | None
    if args.initial_positions is not None:
        start_nodes = read_positions(args.initial_positions, scenario.network, args.fleet, seed)
    else:
        start_nodes = placed_start_nodes(placement, scenario, args.fleet, seed)
    return run_embedded(
        scenario,
        fleet_size=args.fleet,
        repositioner=repositioner,
        forecast=forecast,
        assignment_config=assignment,
        start_s=start_s,
        end_s=end_s,
        seed=seed,
        progress=not args.no_progress,
        repositioning_name=args.repositioning,
        repositioning_params=repositioning_params(seeded),
        forecast_name=args.forecast if forecast is not None else None,
        start_nodes=None if start_nodes is None else [NodeId(n) for n in start_nodes],
        rules_profile=args.rules,
        initial_positions=args.initial_positions,
        fleet_placement=placement,
    )


def _run_seeds(
    args: argparse.Namespace,
    config: Any,
    scenario: Any,
    assignment: Any,
    start_s: float,
    end_s: float,
) -> int:
    """K runs, seed by seed, each in its own sub-folder; the summary table and seeds.json."""
    from dataclasses import replace

    from services.scenario_build import build_scenario
    from simulator_client.run.seeds import format_seed_table, seed_summary

    seeds = list(range(args.seed, args.seed + args.seeds))
    runs = []
    for seed in seeds:
        t0 = time.perf_counter()
        if config.subsample is not None and seed != args.seed:  # the subsample follows the seed
            scenario = build_scenario(replace(config, seed=seed))
        result = _run_one(args, scenario, assignment, seed, start_s, end_s)
        wall_s = time.perf_counter() - t0
        folder = Path(args.out) / f"seed_{seed}"
        seeded = argparse.Namespace(**{**vars(args), "seed": seed, "seeds": 1})
        with contextlib.redirect_stdout(io.StringIO()):
            write_and_show(
                result, folder, as_json=True, args=seeded, started_s=t0, label=f"seed {seed}: "
            )
        runs.append({**result.kpis, "wall_s": wall_s})
    summary = seed_summary(seeds, runs)
    summary["rules"] = runs[0].get("rules")
    summary["scenario"] = runs[0].get("scenario")
    summary["fleet"] = args.fleet
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "seeds.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    if args.json:
        print(json.dumps(summary, sort_keys=True, indent=2))  # noqa: T201
    else:
        print(format_seed_table(summary))  # noqa: T201
        sys.stderr.write(f"outputs in {args.out} (seed_<s>/ per seed, seeds.json)\n")
    return 0


def write_and_show(
    result: RunResult,
    out: Path,
    *,
    as_json: bool,
    args: argparse.Namespace | None = None,
    started_s: float | None = None,
    label: str = "",
) -> int:
    """A run's outputs to `out` (with run.json when `args` are given: the command's arguments
    and its wall time since `started_s`), its KPIs to stdout (JSON, or a table and where the
    files went); the command's exit status. `label` prefixes the run's warning line (one run of
    several, e.g. "seed 3: ")."""
    from services.solver_counts import warning_line
    from simulator_client.run.kpis import format_kpi_table, write_outputs
    from simulator_client.run.outputs import run_record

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
        warning = label + warning
        if as_json:
            sys.stderr.write(warning + "\n")
        else:
            print(warning)  # noqa: T201
    return 0
