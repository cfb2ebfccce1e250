"""Experiment grids, the resumable runner (with stub runs), results tables and figures from
hand-made results folders; one slow end-to-end `ridepool experiment ... --quick` on Chicago."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from simulator_client.experiments.grid import (
    DEFAULT_DAY,
    OTHER_DAY,
    QUICK_WINDOW_S,
    RunSpec,
    fleet_sizes,
    paper_grid,
    quick_paper_grid,
    round_half_up,
    run_name,
    sensitivity_grid,
)
from simulator_client.experiments.runner import run_grid, simulate_namespace
from simulator_client.report.figures import make_report
from simulator_client.report.tables import collect, markdown, write_tables

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# -- grids -------------------------------------------------------------------------------------


def test_fleet_sizes_are_five_and_seven_sixths_rounded_half_up() -> None:
    assert fleet_sizes(300) == (250, 300, 350)
    assert fleet_sizes(230) == (192, 230, 268)  # 191.67, 268.33
    assert fleet_sizes(3) == (3, 3, 4)  # 2.5 -> 3, 3.5 -> 4
    assert round_half_up(192.5) == 193  # round() would give 192
    with pytest.raises(ValueError, match="base fleet 0"):
        fleet_sizes(0)


def test_paper_grid_names_and_counts() -> None:
    specs = paper_grid(base_fleet=300)
    names = [s.name for s in specs]
    assert len(names) == len(set(names)) == 24 + 14
    first_day = [s for s in specs if s.day == DEFAULT_DAY]
    assert len(first_day) == 3 * (2 + 3 * 2)  # none, react once; qt, hor, sampling twice
    assert sorted({s.fleet for s in first_day}) == [250, 300, 350]
    assert names[:8] == [
        "none-f250",
        "react-f250",
        "qt-perfect-f250",
        "qt-myopic-f250",
        "hor-perfect-f250",
        "hor-myopic-f250",
        "sampling-perfect-f250",
        "sampling-myopic-f250",
    ]
    second = [s for s in specs if s.day == OTHER_DAY]
    assert {s.fleet for s in second} == {300}
    assert [s.name for s in second if s.repositioning == "sampling"] == [
        "0517-sampling-perfect-f300",
        "0517-sampling-myopic-f300",
        "0517-sampling-historical-f300",
        "0517-sampling-learned-f300",
    ]
    assert {s.forecast for s in specs if s.repositioning in ("none", "react")} == {None}
    assert all((s.start_s, s.end_s) == (0.0, 86400.0) for s in specs)


def test_quick_grid_is_small_and_on_the_morning_peak() -> None:
    specs = quick_paper_grid(base_fleet=30)
    assert len(specs) == 13
    assert {(s.start_s, s.end_s) for s in specs} == {QUICK_WINDOW_S}
    assert [s.name for s in specs if s.fleet != 30] == [
        "none-f25",
        "sampling-perfect-f25",
        "none-f35",
        "sampling-perfect-f35",
    ]
    assert specs[-1].name == "0517-sampling-historical-f30"


def test_sensitivity_grid_shares_the_base_run() -> None:
    specs = sensitivity_grid(base_fleet=230)
    assert len(specs) == 9
    assert {(s.horizon_s, s.samples) for s in specs} == {
        (h, n) for h in (1800.0, 2700.0, 3600.0) for n in (1, 3, 5)
    }
    base = [s for s in specs if (s.horizon_s, s.samples) == (2700.0, 3)]
    assert base == [s for s in paper_grid(base_fleet=230) if s.name == "sampling-perfect-f230"]
    assert run_name("sampling", "perfect", 230, horizon_s=1800.0, samples=5) == (
        "sampling-perfect-f230-h1800-n5"
    )


def test_simulate_arguments_of_a_spec() -> None:
    spec = RunSpec(
        name="x",
        repositioning="sampling",
        forecast="historical",
        fleet=30,
        day=OTHER_DAY,
        start_s=25200.0,
        end_s=27000.0,
        horizon_s=3600.0,
        samples=5,
    )
    assert spec.command("out") == (
        "ridepool simulate --fleet 30 --repositioning sampling --forecast historical "
        "--trips data/chicago/taxi_trips_2022-05-17.csv --start 7h --end 07h30m "
        "--horizon-s 3600 --samples 5 --out out"
    )
    args = simulate_namespace(spec, Path("out"))
    assert (args.fleet, args.repositioning, args.forecast) == (30, "sampling", "historical")
    assert (args.horizon_s, args.samples, args.gamma) == (3600.0, 5, 0.5)
    assert args.trips.name == "taxi_trips_2022-05-17.csv" and args.trips.exists()
    assert RunSpec.from_json(spec.to_json()) == spec


# -- the runner, with stub runs ----------------------------------------------------------------


def fake_kpis(spec: RunSpec, **over: Any) -> dict[str, Any]:
    """A kpis.json as `compute_kpis` writes it, with made-up but plausible numbers."""
    sampling = spec.repositioning == "sampling"
    share = {"none": 0.5, "react": 0.8, "qt": 0.7, "hor": 0.82, "sampling": 0.88}
    served_share = share[spec.repositioning] * (spec.fleet / 300) ** 0.3
    kpis: dict[str, Any] = {
        "fleet": spec.fleet,
        "start_s": spec.start_s,
        "end_s": spec.end_s,
        "repositioning": spec.repositioning,
        "forecast": spec.forecast or "none",
        "repositioning_params": (
            {"horizon_s": spec.horizon_s, "samples": spec.samples, "gamma": spec.gamma}
            if sampling
            else {}
        ),
        "requests": 1000,
        "served": round(1000 * served_share),
        "served_share": served_share,
        "vrh_per_vehicle_h": 10.0 * served_share,
        "empty_vkm_share": 0.2 + 0.01 * spec.samples,
        "repositioning_vkm_share": 0.0 if spec.repositioning == "none" else 0.05,
        "saved_distance": 0.1,
        "mean_wait_s": 200.0 - 10 * spec.samples,
        "mean_rel_detour": 0.15,
        "mean_occupancy": 1.3,
        "assignment_step_s": {"count": 10, "mean": 0.02, "p95": 0.05},
        "repositioning_step_s": (
            {"count": 4, "mean": spec.samples * spec.horizon_s / 2700, "p95": 2.0 * spec.samples}
            if spec.repositioning != "none"
            else {"count": 0, "mean": None, "p95": None}
        ),
    }
    kpis.update(over)
    return kpis


def stub_run(spec: RunSpec, folder: Path) -> Mapping[str, Any]:
    """Writes kpis.json and counts its calls in folder/../../calls.txt (module level: picklable)."""
    kpis = fake_kpis(spec)
    (folder / "kpis.json").write_text(json.dumps(kpis))
    with open(folder.parent.parent / "calls.txt", "a") as f:
        f.write(spec.name + "\n")
    return kpis


def calls(out: Path) -> list[str]:
    path = out / "calls.txt"
    return sorted(path.read_text().split()) if path.exists() else []


def test_a_finished_run_is_not_redone(tmp_path: Path) -> None:
    specs = sensitivity_grid(base_fleet=10, horizons_s=(1800.0,), samples=(1, 3))
    lines: list[str] = []
    first = run_grid(specs[:1], tmp_path, in_process=True, run_fn=stub_run, say=lines.append)
    assert first.done == [specs[0].name] and calls(tmp_path) == [specs[0].name]
    assert (tmp_path / "runs" / specs[0].name / "run.json").exists()
    second = run_grid(specs, tmp_path, in_process=True, run_fn=stub_run, say=lines.append)
    assert second.skipped == [specs[0].name] and second.done == [specs[1].name]
    assert calls(tmp_path) == sorted(s.name for s in specs)
    assert lines[-2] == f"[1/2] done already: {specs[0].name}"
    assert lines[-1].startswith(f"[2/2] {specs[1].name}") and "served" in lines[-1]
    third = run_grid(specs, tmp_path, in_process=True, run_fn=stub_run, say=lines.append)
    assert third.done == [] and len(third.skipped) == 2 and len(calls(tmp_path)) == 2


def test_an_interrupted_run_is_redone_and_a_failure_does_not_stop_the_grid(
    tmp_path: Path,
) -> None:
    specs = paper_grid(
        base_fleet=6,
        base_variants=[("none", None), ("react", None)],
        side_variants=[],
        other_day_variants=[],
    )
    leftover = tmp_path / "runs" / specs[0].name
    leftover.mkdir(parents=True)
    (leftover / "zones.csv").write_text("half written\n")  # no kpis.json: not finished

    def flaky(spec: RunSpec, folder: Path) -> Mapping[str, Any]:
        if spec.repositioning == "react":
            raise RuntimeError("solver crashed")
        return stub_run(spec, folder)

    lines: list[str] = []
    report = run_grid(specs, tmp_path, in_process=True, run_fn=flaky, say=lines.append)
    assert report.done == ["none-f6"]
    assert report.failed == {"react-f6": "RuntimeError: solver crashed"}
    assert not (leftover / "zones.csv").exists() and (leftover / "kpis.json").exists()
    assert not (tmp_path / "runs" / "react-f6").exists()
    assert any("react-f6 FAILED" in line for line in lines)


def test_a_finished_run_with_other_parameters_is_an_error(tmp_path: Path) -> None:
    spec = paper_grid(
        base_fleet=6, base_variants=[("none", None)], side_variants=[], other_day_variants=[]
    )[0]
    run_grid([spec], tmp_path, in_process=True, run_fn=stub_run, say=lambda _m: None)
    other = RunSpec(**{**spec.to_json(), "end_s": 3600.0})
    with pytest.raises(ValueError, match="other parameters"):
        run_grid([other], tmp_path, in_process=True, run_fn=stub_run, say=lambda _m: None)


def test_two_workers_run_everything_once(tmp_path: Path) -> None:
    specs = sensitivity_grid(base_fleet=10, horizons_s=(1800.0, 2700.0), samples=(1, 3))
    report = run_grid(specs, tmp_path, workers=2, run_fn=stub_run, say=lambda _m: None)
    assert sorted(report.done) == sorted(s.name for s in specs)
    assert calls(tmp_path) == sorted(s.name for s in specs)
    assert not list((tmp_path / "runs").glob(".*"))  # no partial folders left


# -- tables ------------------------------------------------------------------------------------


def write_run(out: Path, spec: RunSpec, **over: Any) -> None:
    folder = out / "runs" / spec.name
    folder.mkdir(parents=True)
    (folder / "kpis.json").write_text(json.dumps(fake_kpis(spec, **over)))
    record = {"spec": spec.to_json(), "command": spec.command(), "wall_s": 12.5}
    (folder / "run.json").write_text(json.dumps(record))


def test_tables_from_hand_made_runs(tmp_path: Path) -> None:
    grid = paper_grid(
        base_fleet=12, side_variants=[], other_day_variants=[("sampling", "historical")]
    )
    chosen = [
        s
        for s in grid
        if s.name
        in (
            "none-f12",
            "sampling-myopic-f12",
            "sampling-perfect-f12",
            "0517-sampling-historical-f12",
        )
    ]
    for spec in chosen:
        write_run(tmp_path, spec)
    write_run(
        tmp_path,
        sensitivity_grid(base_fleet=12, horizons_s=(1800.0,), samples=(5,))[0],
        served_share=0.9,
    )
    # a run without run.json (made by hand, or by `ridepool simulate`): the default day
    bare = tmp_path / "runs" / "react-f12"
    bare.mkdir()
    (bare / "kpis.json").write_text(json.dumps(fake_kpis(RunSpec("react-f12", "react", None, 12))))
    csv_path, md_path = write_tables(tmp_path)
    table = pd.read_csv(csv_path)
    assert list(table["name"]) == [
        "none-f12",
        "react-f12",
        "sampling-perfect-f12-h1800-n5",
        "sampling-perfect-f12",
        "sampling-myopic-f12",
        "0517-sampling-historical-f12",
    ]
    row = table.set_index("name").loc["sampling-perfect-f12"]
    assert (row["day"], row["forecast"], row["fleet"]) == (DEFAULT_DAY, "perfect", 12)
    assert (row["horizon_s"], row["samples"], row["wall_s"]) == (2700.0, 3, 12.5)
    assert row["repositioning_step_mean_s"] == pytest.approx(3.0)
    assert pd.isna(table.set_index("name").loc["react-f12", "wall_s"])
    text = md_path.read_text()
    assert "## Fleet size x algorithm x forecast, 2022-05-16" in text
    assert (
        "## 2022-05-17: perfect, myopic, historical (2022-05-16's demand) and learned forecast"
        in text
    )
    assert "## Sensitivity: sampling, perfect forecast, fleet 12, H x N_S" in text
    assert (
        "| none-f12 | 1 | 12 | none | - | 19.0 % | 1.90 h | 23.0 % | 0.0 % | 10.0 % | 170 s "
        "| - | - |" in text
    )
    assert "| 1800 s | 5 | 1 | 90.0 % |" in text


def test_markdown_of_no_runs() -> None:
    assert "No finished runs" in markdown(collect(Path("/nonexistent")))


# -- figures -----------------------------------------------------------------------------------


def write_tables_of_a_run(folder: Path, fleet: int, idle_scale: float) -> None:
    minutes = range(0, 24 * 60 + 1, 30)
    rows = []
    for m in minutes:
        busy = min(fleet, int(fleet * abs(((m / 60) % 12) - 6) / 6))
        rows.append(
            {
                "time_s": 60.0 * m,
                "clock": "",
                "idle": fleet - busy,
                "repositioning": 0,
                "to_pickup": busy // 4,
                "occupied_1": busy - busy // 4,
                "occupied_2": 0,
                "occupied_3": 0,
                "occupied_4": 0,
            }
        )
    pd.DataFrame(rows).to_csv(folder / "fleet_states.csv", index=False)
    zones = pd.DataFrame(
        {
            "zone": [0, 1, 2, -1],
            "centroid_node": [5, 9, 14, -1],
            "requests": [100, 40, 3, 2],
            "served": [60, 40, 1, 2],
            "unserved": [40, 0, 2, 0],
            "idle_vehicle_s": [3600.0 * idle_scale, 7200.0, 0.0, 10.0],
        }
    )
    zones.to_csv(folder / "zones.csv", index=False)
    geo = pd.DataFrame(
        {
            "zone": [0, 1, 2],
            "centroid_node": [5, 9, 14],
            "lon": [-87.65, -87.75, -87.60],
            "lat": [41.88, 41.95, 41.75],
        }
    )
    geo.to_csv(folder / "zone_geo.csv", index=False)


def test_figures_from_a_tiny_results_folder(tmp_path: Path) -> None:
    grid = paper_grid(base_fleet=12) + sensitivity_grid(
        base_fleet=12, horizons_s=(1800.0, 2700.0), samples=(1, 3)
    )
    specs = {s.name: s for s in grid}
    for spec in specs.values():
        write_run(tmp_path, spec)
    for name in ("none-f12", "sampling-perfect-f12"):
        write_tables_of_a_run(tmp_path / "runs" / name, 12, 5.0 if name == "none-f12" else 1.0)
    outline = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [
                        [
                            [-87.8, 41.7],
                            [-87.55, 41.7],
                            [-87.55, 42.0],
                            [-87.8, 42.0],
                            [-87.8, 41.7],
                        ]
                    ],
                },
            },
            {
                "type": "Feature",
                "properties": {},
                "geometry": {
                    "type": "MultiPolygon",
                    "coordinates": [
                        [[[-87.9, 41.95], [-87.8, 41.95], [-87.8, 42.0], [-87.9, 41.95]]]
                    ],
                },
            },
        ],
    }
    (tmp_path / "outline.geojson").write_text(json.dumps(outline))
    paths = make_report(tmp_path, outlines=tmp_path / "outline.geojson")
    names = sorted(p.name for p in paths)
    assert names == [
        "algorithms.png",
        "fleet_served_vrh.png",
        "fleet_states.png",
        f"forecasts_{OTHER_DAY}.png",
        "sensitivity.png",
        "unserved_map.png",
    ]
    for p in paths:
        assert p.parent == tmp_path / "figures"
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_figures_need_their_runs(tmp_path: Path) -> None:
    write_run(tmp_path, RunSpec("qt-perfect-f12", "qt", "perfect", 12))
    assert [p.name for p in make_report(tmp_path)] == ["algorithms.png"]
    assert make_report(tmp_path / "empty") == []


# -- end to end --------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.timeout(900)  # a cold cache builds both days' tables first
def test_quick_experiments_and_report_on_chicago(tmp_path: Path) -> None:
    from simulator_client.cli.main import main

    assert main(["experiment", "paper", "--quick", "--out", str(tmp_path)]) == 0
    assert main(["experiment", "sensitivity", "--quick", "--out", str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / "results.csv")
    assert len(table) == 13 + 3  # the sensitivity's (2700 s, 3) run is the paper grid's
    assert set(table["start_s"]) == {QUICK_WINDOW_S[0]}
    assert (table["requests"] > 1000).all() and (table["served_share"] > 0).all()
    for name in table["name"]:
        folder = tmp_path / "runs" / name
        assert (folder / "kpis.json").exists() and not (folder / "events.parquet").exists()
    assert main(["experiment", "paper", "--quick", "--out", str(tmp_path)]) == 0  # all skipped
    assert main(["report", str(tmp_path), "--in-place"]) == 0
    pngs = sorted((tmp_path / "figures").glob("*.png"))
    assert len(pngs) == 6 and all(p.stat().st_size > 10_000 for p in pngs)
