"""Running a grid: each `RunSpec` in its own folder, on Dask (`experiments_dask`), resumably.

A run is written to `DIR/runs/.<name>.partial/` and renamed to `DIR/runs/<name>/` when complete
(kpis.json, requests.parquet, vehicles.parquet, fleet_states.csv, zones.csv, zones.geojson,
zone_geo.csv, run.json; events.parquet if kept), so an
interrupted run leaves no kpis.json behind, and a run whose kpis.json exists is not redone.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from services.cli_options import stderr_line
from services.json_file import read_json
from simulator_client.experiments.grid import RunSpec, run_order

# -- running -----------------------------------------------------------------------------------

RunFn = Callable[[RunSpec, Path], Mapping[str, Any]]
"""`run(spec, folder) -> kpis`: writes the run's outputs (at least kpis.json) into `folder`."""


@dataclass
class GridReport:
    done: list[str]
    skipped: list[str]
    failed: dict[str, str]
    wall_s: float


def run_grid(
    specs: Sequence[RunSpec],
    out_dir: Path,
    *,
    workers: int = 2,
    cluster: str | None = None,
    in_process: bool = False,
    run_fn: RunFn | None = None,
    prepare: Callable[[Sequence[RunSpec]], None] | None = None,
    say: Callable[[str], None] | None = None,
    progress: bool = False,
) -> GridReport:
    """Run every spec whose `out_dir/runs/<name>/kpis.json` is missing.

    The runs go to Dask (`experiments_dask`): a local cluster of `workers` processes, or the
    scheduler at `cluster`; `in_process` runs them one after the other in this process
    instead. `run_fn` defaults to `simulate_run`; on Dask it must be picklable (module level).
    A failed run is reported and the others go on. A finished run recorded with other
    parameters under the same name is a ValueError (remove it or choose another folder).
    `prepare(todo)` runs first, in this process, if anything is left to do (`warm_scenarios`).
    `progress` shows a progress bar (tqdm) on Dask; `say` gets one line per finished run."""
    if workers < 1:
        raise ValueError(f"--workers {workers} must be at least 1")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate run names in the grid: {sorted(names)}")
    run_fn = run_fn or simulate_run
    say = say or stderr_line
    runs_dir = Path(out_dir) / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    report = GridReport([], [], {}, 0.0)
    todo: list[RunSpec] = []
    for spec in specs:
        if finished(runs_dir / spec.name, spec):
            report.skipped.append(spec.name)
        else:
            todo.append(spec)
    n, k = len(specs), len(report.skipped)
    if k:
        say(f"[{k}/{n}] done already: {', '.join(report.skipped)}")
    todo.sort(key=run_order)
    if todo and prepare is not None:
        prepare(todo)
    with _engine(todo, runs_dir, run_fn, workers, cluster, in_process, progress) as outcomes:
        for spec, outcome in outcomes:
            k += 1
            if isinstance(outcome, BaseException):
                report.failed[spec.name] = f"{type(outcome).__name__}: {outcome}"
                say(f"[{k}/{n}] {spec.name} FAILED: {report.failed[spec.name]}")
            else:
                report.done.append(spec.name)
                say(f"[{k}/{n}] {progress_line(spec.name, *outcome)}")
    report.wall_s = time.perf_counter() - t0
    return report


Outcome = tuple[RunSpec, tuple[Mapping[str, Any], float] | BaseException]


@contextmanager
def _engine(
    todo: Sequence[RunSpec],
    runs_dir: Path,
    run_fn: RunFn,
    workers: int,
    cluster: str | None,
    in_process: bool,
    progress: bool,
) -> Iterator[Iterable[Outcome]]:
    if in_process or not todo:
        yield _in_process(todo, runs_dir, run_fn)
        return
    from simulator_client.experiments.on_dask import dask_client, run_on_dask

    local = min(workers, len(todo))
    with dask_client(workers=local, address=cluster) as client:
        yield run_on_dask(todo, runs_dir, run_fn, client, progress=progress)


def _in_process(todo: Sequence[RunSpec], runs_dir: Path, run_fn: RunFn) -> Iterator[Outcome]:
    for spec in todo:
        try:
            yield spec, execute_run(run_fn, spec, runs_dir)
        except Exception as exc:  # reported, and the grid goes on
            yield spec, exc


def finished(folder: Path, spec: RunSpec) -> bool:
    """True if `folder` holds a finished run of `spec`."""
    if not (folder / "kpis.json").exists():
        return False
    recorded = folder / "run.json"
    if recorded.exists():
        old = RunSpec.from_json(read_json(recorded)["spec"])
        if old != spec:
            raise ValueError(
                f"{folder} holds a finished run with other parameters ({old}); "
                "remove it or choose another --out"
            )
    return True


def execute_run(run_fn: RunFn, spec: RunSpec, runs_dir: Path) -> tuple[Mapping[str, Any], float]:
    """Run `spec` into a hidden folder, add run.json, rename to `runs_dir/<name>`."""
    final = runs_dir / spec.name
    tmp = runs_dir / f".{spec.name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()
    kpis = run_fn(spec, tmp)
    wall_s = time.perf_counter() - t0
    record = {"spec": spec.to_json(), "command": spec.command(str(final)), "wall_s": wall_s}
    (tmp / "run.json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return kpis, wall_s


def progress_line(name: str, kpis: Mapping[str, Any], wall_s: float) -> str:
    def pct(key: str) -> str:
        v = kpis.get(key)
        return "-" if v is None else f"{100 * v:.1f} %"

    wait = kpis.get("mean_wait_s")
    vrh = kpis.get("vrh_per_vehicle_h")
    step = (kpis.get("repositioning_step_s") or {}).get("mean")
    return (
        f"{name:<34} served {pct('served_share'):>7}  "
        f"VRH {'-' if vrh is None else f'{vrh:.2f} h':>7}  empty {pct('empty_vkm_share'):>7}  "
        f"wait {'-' if wait is None else f'{wait:.0f} s':>5}  "
        f"repositioning step {'-' if step is None else f'{step:.2f} s'}  ({wall_s:.0f} s)"
    )


# -- the real runner ---------------------------------------------------------------------------


def simulate_namespace(spec: RunSpec, out_dir: Path) -> argparse.Namespace:
    """The arguments `ridepool simulate` would get for `spec` (its own parser and defaults)."""
    from services.data_paths import data_dir
    from simulator_client.run.simulate import add_simulate_parser

    parser = argparse.ArgumentParser(prog="ridepool")
    add_simulate_parser(parser.add_subparsers(dest="command"))
    argv = spec.simulate_argv(trips_dir=data_dir() / "chicago")
    return parser.parse_args(["simulate", *argv, "--out", str(out_dir), "--no-progress"])


@lru_cache(maxsize=2)
def _scenario(config: Any) -> Any:
    from services.scenario_build import build_scenario

    return build_scenario(config)


def simulate_run(spec: RunSpec, out_dir: Path, *, keep_events: bool = False) -> dict[str, Any]:
    """`ridepool simulate` for `spec` into `out_dir`, without events.parquet unless asked."""
    from dispatcher.options import assignment_config_of
    from repositioner.choices import (
        make_forecast_for,
        make_repositioner_for,
        repositioning_params,
    )
    from services.cli_options import scenario_config
    from simulator_client.run.embedded import run_embedded
    from simulator_client.run.kpis import write_outputs

    args = simulate_namespace(spec, out_dir)
    scenario = _scenario(scenario_config(args))
    forecast = make_forecast_for(args, scenario)
    result = run_embedded(
        scenario,
        fleet_size=args.fleet,
        repositioner=make_repositioner_for(args),
        forecast=forecast,
        assignment_config=assignment_config_of(args),
        start_s=spec.start_s,
        end_s=spec.end_s,
        seed=args.seed,
        progress=False,
        repositioning_name=args.repositioning,
        repositioning_params=repositioning_params(args),
        forecast_name=args.forecast if forecast is not None else None,
    )
    write_outputs(result, out_dir)
    if not keep_events:
        (out_dir / "events.parquet").unlink(missing_ok=True)
    write_zone_geo(scenario, out_dir / "zone_geo.csv")
    return result.kpis


def warm_scenarios(specs: Sequence[RunSpec]) -> None:
    """Build the scenario of each day the specs need once, here, so its tables (network,
    zones) are cached on disk before the workers start (each would otherwise build a cold one
    itself). Seed 0's: the other seeds run on its network (`with_seeds`), so share its tables."""
    from dataclasses import replace

    from services.cli_options import scenario_config
    from services.scenario_build import build_scenario

    seed0 = {replace(s, seed=0, time_factor=None) for s in specs}
    configs = {scenario_config(simulate_namespace(s, Path("."))) for s in seed0}
    for config in sorted(configs, key=str):
        build_scenario(config, progress=stderr_line)


def calibrated_factors(specs: Sequence[RunSpec]) -> dict[str, float]:
    """The time factor seed 0 calibrates for each day of `specs` (its scenario is built here,
    and so cached on disk for the workers)."""
    from dataclasses import replace

    from services.cli_options import scenario_config
    from services.scenario_build import build_scenario

    factors: dict[str, float] = {}
    for spec in specs:
        if spec.day not in factors:
            seed0 = replace(spec, seed=0, time_factor=None)
            config = scenario_config(simulate_namespace(seed0, Path(".")))
            factors[spec.day] = float(
                build_scenario(config, progress=stderr_line).network.time_factor
            )
    return factors


def write_zone_geo(scenario: Any, path: Path) -> None:
    """zone, centroid_node (external id), lon, lat of each zone centroid (for the map figures)."""
    import pandas as pd

    nodes = scenario.zoning.centroids
    frame = pd.DataFrame(
        {
            "zone": range(len(nodes)),
            "centroid_node": scenario.network.external_ids[nodes],
            "lon": scenario.network.lon[nodes],
            "lat": scenario.network.lat[nodes],
        }
    )
    frame.to_csv(path, index=False)
