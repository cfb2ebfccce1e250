"""`ridepool report` of a seeded grid: each cell's mean ± 95 % CI (Student's t over the seeds)
in the tables, error bars in the figures; which differences the intervals separate."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_experiments import PNG_MAGIC, fake_kpis

from simulator_client.experiments.grid import RunSpec, paper_grid, with_seeds
from simulator_client.report.cells import cells, separated, t_half_width
from simulator_client.report.figures import make_report
from simulator_client.report.tables import collect, write_tables

SERVED = {"none-f12": (0.60, 0.62, 0.64), "sampling-perfect-f12": (0.80, 0.86, 0.83)}


def test_the_t_interval_of_known_samples() -> None:
    # n = 3, s = 1: t(0.975, 2) = 4.302653 (table value), half width 4.302653 / sqrt(3)
    assert t_half_width([1.0, 2.0, 3.0]) == pytest.approx(4.302653 / math.sqrt(3), rel=1e-6)
    # n = 5, s = sqrt(2.5): t(0.975, 4) = 2.776445
    values = [1.0, 2.0, 3.0, 4.0, 5.0]
    assert t_half_width(values) == pytest.approx(2.776445 * math.sqrt(2.5) / math.sqrt(5))
    assert math.isnan(t_half_width([4.0])) and math.isnan(t_half_width([]))
    assert t_half_width([2.0, 2.0, 2.0]) == 0.0
    assert t_half_width([1.0, None, 3.0, float("nan")]) == pytest.approx(  # type: ignore[list-item]
        12.706205 * math.sqrt(2.0) / math.sqrt(2)
    )


def seeded_folder(out: Path, served: dict[str, tuple[float, ...]]) -> None:
    base = paper_grid(
        base_fleet=12, base_variants=[("none", None), ("sampling", "perfect")], side_variants=[],
        other_day_variants=[],
    )  # fmt: skip
    for spec in with_seeds(base, len(next(iter(served.values())))):
        folder = out / "runs" / spec.name
        folder.mkdir(parents=True)
        share = served[spec.name.removesuffix(f"-s{spec.seed}")][spec.seed]
        kpis = fake_kpis(spec, served_share=share, seed=spec.seed)
        (folder / "kpis.json").write_text(json.dumps(kpis))
        record = {"spec": spec.to_json(), "command": spec.command(), "wall_s": 10.0}
        (folder / "run.json").write_text(json.dumps(record))


def test_cells_of_a_seeded_grid(tmp_path: Path) -> None:
    seeded_folder(tmp_path, SERVED)
    runs = collect(tmp_path)
    assert list(runs["name"]) == [
        "none-f12", "none-f12-s1", "none-f12-s2",
        "sampling-perfect-f12", "sampling-perfect-f12-s1", "sampling-perfect-f12-s2",
    ]  # fmt: skip
    assert list(runs["cell"]) == ["none-f12"] * 3 + ["sampling-perfect-f12"] * 3
    by_cell = cells(runs).set_index("name")
    assert list(by_cell.index) == ["none-f12", "sampling-perfect-f12"]
    none = by_cell.loc["none-f12"]
    assert (none["seeds"], none["seed_list"], none["first_run"]) == (3, "0 1 2", "none-f12")
    assert none["served_share"] == pytest.approx(0.62)
    assert none["served_share_ci"] == pytest.approx(t_half_width(SERVED["none-f12"]))
    assert none["mean_wait_s_ci"] == 0.0  # the same in every seed
    assert separated(none, by_cell.loc["sampling-perfect-f12"], "served_share")


def test_overlapping_intervals_do_not_rank() -> None:
    a = {"x": 0.50, "x_ci": 0.02}
    assert separated(a, {"x": 0.53, "x_ci": 0.005}, "x")
    assert not separated(a, {"x": 0.53, "x_ci": 0.015}, "x")
    assert not separated(a, {"x": 0.60, "x_ci": math.nan}, "x")  # one seed: no interval


def test_the_markdown_gives_mean_and_interval(tmp_path: Path) -> None:
    seeded_folder(tmp_path, SERVED)
    csv_path, md_path = write_tables(tmp_path)
    assert len(pd.read_csv(csv_path)) == 6  # every run
    table = pd.read_csv(tmp_path / "cells.csv").set_index("name")
    ci = 100 * table.loc["sampling-perfect-f12", "served_share_ci"]
    text = md_path.read_text()
    assert "95 % confidence interval" in text
    assert f"| sampling-perfect-f12 | 3 | 12 | sampling | perfect | 83.0 ± {ci:.1f} % |" in text
    assert "| 170 ± 0 s |" in text  # mean wait, the same in each seed


def test_figures_draw_the_intervals(tmp_path: Path) -> None:
    wide, narrow = tmp_path / "wide", tmp_path / "narrow"
    seeded_folder(wide, SERVED)
    seeded_folder(narrow, {k: (np.mean(v),) * 3 for k, v in SERVED.items()})
    figures = {}
    for folder in (wide, narrow):
        paths = make_report(folder)
        assert sorted(p.name for p in paths) == ["algorithms.png", "fleet_served_vrh.png"]
        assert all(p.read_bytes().startswith(PNG_MAGIC) for p in paths)
        figures[folder.name] = {p.name: p.read_bytes() for p in paths}
    # the same means; only the error bars differ (zero width when every seed agrees)
    assert figures["wide"]["algorithms.png"] != figures["narrow"]["algorithms.png"]


def test_a_seeded_spec_round_trips_through_run_json() -> None:
    spec = with_seeds([RunSpec("qt-perfect-f12", "qt", "perfect", 12)], 2, {"2022-05-16": 2.3})[1]
    assert RunSpec.from_json(json.loads(json.dumps(spec.to_json()))) == spec
    assert spec.simulate_argv()[-4:] == ["--seed", "1", "--time-factor", "2.3"]
