"""`ridepool experiment paper|sensitivity` and `ridepool report`: the case study's grids,
tables and figures."""

from __future__ import annotations

import argparse
import functools
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from services.cli_numbers import positive_count
from services.cli_options import check_out, out_folder, stderr_line
from simulator_client.experiments.grid import (
    BASE_FLEET,
    OTHER_DAY,
    QUICK_BASE_FLEET,
    QUICK_WINDOW_S,
    RunSpec,
    paper_grid,
    quick_paper_grid,
    sensitivity_grid,
    with_seeds,
)
from simulator_client.experiments.runner import (
    GridReport,
    calibrated_factors,
    run_grid,
    simulate_run,
    warm_scenarios,
)

DEFAULT_OUT = Path("runs/experiments")
QUICK_OUT = Path("runs/experiments-quick")


def add_experiment_parsers(sub: Any) -> None:
    """The `experiment` and `report` subcommands."""
    exp = sub.add_parser(
        "experiment",
        help="run the paper's case-study grids (resumable, parallel)",
        description="Run a grid of embedded simulations, each into DIR/runs/<name>/; a run whose "
        "kpis.json exists is not redone. Writes DIR/results.csv and DIR/results.md.",
    )
    grids = exp.add_subparsers(dest="grid", required=True, metavar="GRID")
    paper = grids.add_parser(
        "paper",
        help="none/react/qt/hor/sampling x perfect/myopic x three fleet sizes, and the "
        "second taxi day with the historical forecast",
    )
    _grid_options(paper)
    paper.add_argument(
        "--base-fleet-only",
        action="store_true",
        help="only the base fleet (leave out base * 5/6 and base * 7/6)",
    )
    paper.add_argument(
        "--no-second-day",
        action="store_true",
        help="leave out the 2022-05-17 runs (perfect, myopic, historical, learned forecast)",
    )
    paper.set_defaults(func=cmd_experiment_paper)
    sens = grids.add_parser(
        "sensitivity",
        help="sampling (perfect forecast) at the base fleet: H in {1800, 2700, 3600} s x N_S in "
        "{1, 3, 5}",
    )
    _grid_options(sens)
    sens.set_defaults(func=cmd_experiment_sensitivity)

    report = sub.add_parser(
        "report",
        help="tables and PNG figures of a run folder or of a grid folder",
        description="DIR is a run folder (ridepool simulate/replay --out: kpis.json and its "
        "tables) or a grid folder (ridepool experiment --out: runs/*/kpis.json). Writes "
        "results.csv and results.md (one row per run) and the figures the runs allow (a run: "
        "fleet_states.png, waits.png; a grid: the paper's figures in figures/) into --out. "
        "Nothing is written into DIR unless --in-place.",
    )
    report.add_argument("dir", type=Path, metavar="DIR", help="a run folder or a grid folder")
    where = report.add_mutually_exclusive_group()
    where.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the folder for the tables and figures: made if missing; a non-empty folder only "
        "with --overwrite, a file never (no default: --out or --in-place)",
    )
    where.add_argument(
        "--in-place", action="store_true", help="write into DIR itself (as earlier versions did)"
    )
    report.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty --out (files of the same name are replaced)",
    )
    report.add_argument(
        "--figures",
        type=Path,
        default=None,
        help="grid: where the PNGs go (default OUT/figures)",
    )
    report.add_argument(
        "--base-fleet",
        type=positive_count,
        default=None,
        help="fleet of the fleet-state and map figures (default: the grid's middle size)",
    )
    report.set_defaults(func=cmd_report, report_parser=report)


def _grid_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"results folder (default {DEFAULT_OUT}; with --quick {QUICK_OUT}): a grid "
        "folder there is resumed; another non-empty folder only with --overwrite, a file never",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty --out that is not a grid folder (its files are kept)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="run every cell with seeds 0 .. K-1 (trips' times and nodes, fleet placement, "
        "repositioning draws); the report gives mean +- 95 %% CI over them (default 1 seed)",
    )
    p.add_argument(
        "--workers",
        type=positive_count,
        default=2,
        help="worker processes of the local Dask cluster: simulations run at once (default "
        "%(default)s)",
    )
    engine = p.add_mutually_exclusive_group()
    engine.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help="run on the Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786) instead of a "
        "local cluster; its workers must see --out and the scenario cache at the same paths "
        "(default: none, a local cluster of --workers processes)",
    )
    engine.add_argument(
        "--in-process",
        action="store_true",
        help="no Dask: run the simulations one after the other in this process",
    )
    p.add_argument(
        "--lock-assigned",
        action="store_true",
        help="v2rb: keep a request assigned but not yet picked up with its vehicle (default: "
        "any vehicle may take it, the paper's eq. 9)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"smoke test: 07:00-09:00 only, base fleet {QUICK_BASE_FLEET}",
    )
    p.add_argument(
        "--base-fleet",
        type=positive_count,
        default=None,
        help=f"base fleet size in vehicles (default {BASE_FLEET}: sampling with the perfect "
        f"forecast serves about 89 %% of the day; with --quick {QUICK_BASE_FLEET})",
    )
    p.add_argument(
        "--keep-events", action="store_true", help="keep each run's events.parquet (large)"
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="list the runs and their commands, run nothing (--out is checked, not made)",
    )


def _setup(args: argparse.Namespace) -> tuple[Path, int, tuple[float, float]]:
    default = QUICK_BASE_FLEET if args.quick else BASE_FLEET
    base = default if args.base_fleet is None else args.base_fleet
    out = args.out or (QUICK_OUT if args.quick else DEFAULT_OUT)
    window = QUICK_WINDOW_S if args.quick else (0.0, 86_400.0)
    return out, base, window


def cmd_experiment_paper(args: argparse.Namespace) -> int:
    out, base, window = _setup(args)
    if args.quick:
        specs = quick_paper_grid(base_fleet=base)
    else:
        specs = paper_grid(base_fleet=base, window=window)
    if args.no_second_day:
        specs = [s for s in specs if s.day != OTHER_DAY]
    if args.base_fleet_only:
        specs = [s for s in specs if s.fleet == base]
    return _run(args, _seeded(specs, args.seeds), out)


def cmd_experiment_sensitivity(args: argparse.Namespace) -> int:
    out, base, window = _setup(args)
    if args.quick:  # two H and two N_S: enough to draw the lines
        specs = sensitivity_grid(
            base_fleet=base, window=window, horizons_s=(1800.0, 2700.0), samples=(1, 3)
        )
    else:
        specs = sensitivity_grid(base_fleet=base, window=window)
    return _run(args, _seeded(specs, args.seeds), out)


def _seeded(specs: list[RunSpec], seeds: int) -> list[RunSpec]:
    """`with_seeds`, on the network seed 0 calibrates for each day."""
    if seeds < 1:
        raise ValueError(f"--seeds {seeds} must be at least 1")
    factors = calibrated_factors(specs) if seeds > 1 else None
    return with_seeds(specs, seeds, factors)


def _run(args: argparse.Namespace, specs: list[RunSpec], out: Path) -> int:
    from simulator_client.report.tables import write_tables

    if args.lock_assigned:
        specs = [replace(s, lock_assigned=True) for s in specs]
    resume = (out / "runs").is_dir()  # a grid folder: its finished runs are kept
    check_out(out, overwrite=args.overwrite or resume)  # --dry-run too; nothing is made here
    if args.dry_run:
        for spec in specs:
            print(f"{spec.name:<36} {spec.command(str(out / 'runs' / spec.name))}")  # noqa: T201
        return 0
    run_fn = functools.partial(simulate_run, keep_events=True) if args.keep_events else None
    where = (
        "in this process" if args.in_process
        else f"on the Dask scheduler {args.cluster}" if args.cluster
        else f"on a local Dask cluster of {args.workers} workers"
    )  # fmt: skip
    with out_folder(out, overwrite=args.overwrite or resume):
        stderr_line(f"{len(specs)} runs into {out}/runs/, {where}")
        report = run_grid(
            specs,
            out,
            workers=args.workers,
            cluster=args.cluster,
            in_process=args.in_process,
            run_fn=run_fn,
            prepare=warm_scenarios,
            say=stderr_line if args.no_progress else _above_the_bar,
            progress=not args.no_progress,
        )
        csv_path, md_path = write_tables(out)
    stderr_line(_summary(report, csv_path, md_path))
    return 1 if report.failed else 0


def _summary(report: GridReport, csv_path: Path, md_path: Path) -> str:
    minutes = report.wall_s / 60.0
    text = (
        f"{len(report.done)} runs done, {len(report.skipped)} done already, "
        f"{len(report.failed)} failed, in {minutes:.1f} min; tables {csv_path} and {md_path}"
    )
    if report.failed:
        text += "\nfailed: " + ", ".join(sorted(report.failed))
    return text


def cmd_report(args: argparse.Namespace) -> int:
    from services.run_folders import not_a_run
    from simulator_client.report.figures import make_report
    from simulator_client.report.single_run import is_run_folder, report_run
    from simulator_client.report.tables import write_tables

    parser = args.report_parser
    single, grid = is_run_folder(args.dir), (args.dir / "runs").is_dir()
    if not single and not grid:
        parser.error(
            not_a_run(args.dir)
            or f"{args.dir} is neither a run folder (no kpis.json) nor a grid folder (no runs/)"
        )
    if args.out is None and not args.in_place:
        parser.error(
            f"give --out DIR for the tables and figures, or --in-place to write into {args.dir}"
        )
    out = args.dir if args.in_place else args.out
    try:
        check_out(out, overwrite=args.overwrite or args.in_place)
    except ValueError as exc:
        parser.error(str(exc))
    with out_folder(out, overwrite=True):
        if single:
            paths = report_run(args.dir, out)
        else:
            csv_path, md_path = write_tables(args.dir, dest=out)
            fig_dir = args.figures if args.figures is not None else out / "figures"
            paths = [csv_path, md_path]
            paths += make_report(args.dir, fig_dir=fig_dir, base_fleet=args.base_fleet)
    for p in paths:
        print(p)  # noqa: T201
    return 0


def _above_the_bar(msg: str) -> None:
    from tqdm import tqdm

    tqdm.write(msg, file=sys.stderr)
