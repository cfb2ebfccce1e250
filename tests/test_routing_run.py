"""Whole runs with on-demand routing equal dense runs, event for event, even when the row cache
is small enough to drop rows all the time (a synthetic city from the benchmark's generator)."""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path

import pytest

from dispatcher.types import AssignmentConfig
from repositioner.forecasts import make_forecast
from repositioner.registry import make_repositioner
from services.scenario_build import ScenarioConfig, build_scenario
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import TIMING_KPIS

REPO = Path(__file__).resolve().parents[1]


def _generator():
    path = REPO / "benchmarks" / "gen_synthetic_network.py"
    spec = importlib.util.spec_from_file_location("gen_synthetic_network", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("city")
    _generator().write(root, nodes=900, requests=120, hours=1.0, seed=3)
    return root


def _run(scenario, repositioning: str | None):
    repositioner = forecast = None
    if repositioning == "sampling":
        repositioner = make_repositioner("sampling", samples=1, horizon_s=900.0, workers=1)
        forecast = make_forecast("perfect", zoning=scenario.zoning, requests=scenario.requests)
    elif repositioning is not None:
        repositioner = make_repositioner(repositioning)
    return run_embedded(
        scenario,
        fleet_size=6,
        repositioner=repositioner,
        forecast=forecast,
        assignment_config=AssignmentConfig(method="v2rb"),
        start_s=0.0,
        end_s=3600.0,
        seed=1,
        progress=False,
    )


def _scenarios(city: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("RIDEPOOL_DATA_DIR", str(city))
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path))
    dense = build_scenario(ScenarioConfig(name="fleetpy-example", routing="dense"))
    lazy = build_scenario(ScenarioConfig(name="fleetpy-example", routing="on-demand"))
    return dense, lazy


@pytest.mark.parametrize("repositioning", [None, "react"])
def test_on_demand_run_equals_dense_run(
    city: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, repositioning: str | None
) -> None:
    dense, lazy = _scenarios(city, tmp_path, monkeypatch)
    assert dense.network.routing == "dense" and lazy.network.routing == "on-demand"
    small = replace(lazy.network, row_capacity=64)  # far fewer rows than are in play over a run
    lazy = replace(lazy, network=small)
    a, b = _run(dense, repositioning), _run(lazy, repositioning)
    assert small.rows is not None and small.rows.computed > 2 * small.rows.capacity  # it dropped
    assert a.events == b.events
    drop = {*TIMING_KPIS, "routing"}
    assert {k: v for k, v in a.kpis.items() if k not in drop} == {
        k: v for k, v in b.kpis.items() if k not in drop
    }
    assert (a.kpis["routing"], b.kpis["routing"]) == ("dense", "on-demand")
    assert a.kpis["served"] > 0


def test_sampling_with_on_demand_routing_is_refused(
    city: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _, lazy = _scenarios(city, tmp_path, monkeypatch)
    with pytest.raises(ValueError, match="sampling repositioning needs dense routing"):
        _run(lazy, "sampling")
