"""A seeded grid on Dask distributed (a local cluster of 2 worker processes), with the real run
function on the small FleetPy example: every run once, the same KPIs as the in-process runner,
resumable, seeds that change the draws; and the grid's seeds and run order."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from simulator_client.experiments.grid import (
    DAY_S,
    OTHER_DAY,
    RunSpec,
    cell_name,
    paper_grid,
    run_order,
    with_seeds,
)
from simulator_client.experiments.runner import run_grid, simulate_namespace
from simulator_client.run.kpis import deterministic_kpis

END_S = 900.0


def tiny_grid(seeds: int) -> list[RunSpec]:
    cells = [
        RunSpec(name=f"{rep}-f8", repositioning=rep, forecast=fc, fleet=8, end_s=END_S,
                scenario="fleetpy-example")
        for rep, fc in (("none", None), ("sampling", "perfect"))
    ]  # fmt: skip
    return with_seeds(cells, seeds)


def kpis_of(out: Path) -> dict[str, dict]:
    return {
        p.parent.name: deterministic_kpis(json.loads(p.read_text()))
        for p in sorted((out / "runs").glob("*/kpis.json"))
    }


@pytest.fixture(scope="module")
def in_process(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    out = tmp_path_factory.mktemp("in-process")
    report = run_grid(tiny_grid(2), out, in_process=True, say=lambda _m: None)
    assert not report.failed
    return kpis_of(out)


def test_the_seeds_of_a_cell_are_different_draws(in_process: dict[str, dict]) -> None:
    assert sorted(in_process) == ["none-f8", "none-f8-s1", "sampling-f8", "sampling-f8-s1"]
    assert {k: v["seed"] for k, v in in_process.items()} == {
        k: (1 if k.endswith("-s1") else 0) for k in in_process
    }
    for cell in ("none-f8", "sampling-f8"):
        a, b = in_process[cell], in_process[f"{cell}-s1"]
        assert a["requests"] == b["requests"]  # the same day
        assert a["mean_wait_s"] != b["mean_wait_s"]  # another fleet placement (and draws)


def test_two_dask_workers_give_the_in_process_results_and_resume(
    tmp_path: Path, in_process: dict[str, dict]
) -> None:
    specs = tiny_grid(2)
    lines: list[str] = []
    first = run_grid(specs, tmp_path, workers=2, say=lines.append)
    assert sorted(first.done) == sorted(s.name for s in specs) and not first.failed
    assert kpis_of(tmp_path) == in_process
    assert not list((tmp_path / "runs").glob(".*"))  # partial folders renamed
    # an interrupted grid: one run lost, one left half written; the others are not redone
    lost, half = tmp_path / "runs" / "sampling-f8-s1", tmp_path / "runs" / "none-f8"
    for path in (lost, half / "kpis.json"):
        if path.is_dir():
            for f in path.iterdir():
                f.unlink()
            path.rmdir()
        else:
            path.unlink()
    partial = tmp_path / "runs" / ".sampling-f8-s1.partial"  # where the lost run was going
    partial.mkdir()
    (partial / "zones.csv").write_text("half written\n")
    kept = {p.parent.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*/kpis.json")}
    second = run_grid(specs, tmp_path, workers=2, say=lines.append)
    assert sorted(second.done) == ["none-f8", "sampling-f8-s1"]
    assert sorted(second.skipped) == sorted(s.name for s in specs if s.name not in second.done)
    assert kpis_of(tmp_path) == in_process
    assert not list((tmp_path / "runs").glob(".*"))
    for name, mtime in kept.items():
        assert (tmp_path / "runs" / name / "kpis.json").stat().st_mtime_ns == mtime
    assert any(line.startswith("[2/4] done already:") for line in lines)


# -- seeds and order ---------------------------------------------------------------------------


def test_with_seeds_names_seeds_and_network() -> None:
    cells = paper_grid(
        base_fleet=10, base_variants=[("none", None)], side_variants=[],
        other_day_variants=[("qt", "perfect")],
    )  # fmt: skip
    seeded = with_seeds(cells, 3, {"2022-05-16": 2.5, OTHER_DAY: 2.4})
    assert [(s.name, s.seed, s.time_factor) for s in seeded] == [
        ("none-f10", 0, None),
        ("none-f10-s1", 1, 2.5),
        ("none-f10-s2", 2, 2.5),
        ("0517-qt-perfect-f10", 0, None),
        ("0517-qt-perfect-f10-s1", 1, 2.4),
        ("0517-qt-perfect-f10-s2", 2, 2.4),
    ]
    assert [cell_name(s.name, s.seed) for s in seeded] == [c.name for c in cells for _ in "abc"]
    assert with_seeds(cells, 1) == cells
    with pytest.raises(ValueError, match="--seeds 0"):
        with_seeds(cells, 0)
    args = simulate_namespace(seeded[4], Path("x"))  # the seed reaches the scenario and run
    assert (args.seed, args.time_factor, args.fleet) == (1, 2.4, 10)


def test_runs_start_seed_by_seed_the_longest_first() -> None:
    cells = [
        RunSpec(name=rep, repositioning=rep, forecast=None, fleet=100, end_s=DAY_S)
        for rep in ("none", "sampling")
    ]
    order = [s.name for s in sorted(with_seeds(cells, 2), key=run_order)]
    assert order == ["sampling", "none", "sampling-s1", "none-s1"]
