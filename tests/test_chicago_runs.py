"""Real runs on slices of the Chicago day: invariants, determinism, the command line."""

from __future__ import annotations

import json

import pytest

from dispatcher.types import AssignmentConfig
from repositioner.registry import make_repositioner
from services.scenario_build import ScenarioConfig, build_scenario
from simulator_client.cli.main import main
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import deterministic_kpis
from simulator_client.world.invariants import violations

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def chicago():
    return build_scenario(ScenarioConfig())


def run_slice(scenario, *, fleet=120, seed=3, config: AssignmentConfig | None = None):
    return run_embedded(
        scenario,
        fleet_size=fleet,
        repositioner=make_repositioner("none"),
        forecast=None,
        assignment_config=config or AssignmentConfig(),
        start_s=7 * 3600.0,
        end_s=8.5 * 3600.0,
        seed=seed,
        progress=False,
    )


def test_scenario_summary_matches_the_data(chicago):
    s = chicago.summary
    assert s["nodes"] == 2167 and s["edges"] == 6768
    assert s["rows_read"] == 14610
    assert s["requests"] == 11837
    assert s["dropped"] == {"outside_city": 2739, "same_node": 34}
    assert 2.2 < s["calibration_factor"] < 2.5
    assert 30 <= s["zones"] <= 150
    assert s["first_request_s"] >= 5 * 3600  # the file starts at 05:00


@pytest.mark.parametrize("method", ["v2rb", "insertion"])
def test_chicago_slice_keeps_every_invariant(chicago, method):
    result = run_slice(chicago, config=AssignmentConfig(method=method))
    k = result.kpis
    assert k["requests"] > 500
    assert 0 < k["served"] < k["requests"]  # the fleet is too small to serve everyone
    bad = violations(
        result.events,
        capacity_seats=chicago.params.capacity_seats,
        network=chicago.network,
        kpis=k,
    )
    assert bad == []


def test_same_seed_same_kpis_other_seed_other_kpis(chicago):
    a = deterministic_kpis(run_slice(chicago, seed=5).kpis)
    b = deterministic_kpis(run_slice(chicago, seed=5).kpis)
    c = deterministic_kpis(run_slice(chicago, seed=6).kpis)
    assert a == b
    assert a != c


def test_simulate_command_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "simulate",
            "--fleet",
            "80",
            "--start",
            "7h",
            "--end",
            "7h30m",
            "--out",
            str(out),
            "--no-progress",
            "--json",
        ]
    )
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads((out / "kpis.json").read_text())
    assert printed == written
    assert written["fleet"] == 80 and written["scenario"] == "chicago"
    for name in ("events.parquet", "fleet_states.csv", "zones.csv"):
        assert (out / name).stat().st_size > 0


def test_scenario_show_json_has_the_documented_keys(capsys):
    assert main(["scenario", "show", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("nodes", "edges", "zones", "requests", "calibration_factor", "dropped"):
        assert key in s


def test_fleetpy_example_runs(tmp_path, capsys):
    code = main(
        [
            "simulate",
            "--scenario",
            "fleetpy-example",
            "--demand",
            "example_100",
            "--fleet",
            "5",
            "--out",
            str(tmp_path),
            "--no-progress",
            "--json",
        ]
    )
    assert code == 0
    k = json.loads(capsys.readouterr().out)
    assert k["requests"] == 100 and k["served"] > 0


def test_bad_options_get_clear_errors(capsys):
    assert main(["simulate", "--fleet", "0", "--out", "/tmp/x", "--no-progress"]) == 2
    assert "--fleet 0" in capsys.readouterr().err
    assert (
        main(["simulate", "--fleet", "5", "--start", "9h", "--end", "8h", "--out", "/tmp/x"]) == 2
    )
    assert "--start 9h (09:00) is not before --end 8h" in capsys.readouterr().err
    assert main(["simulate", "--fleet", "5", "--start", "soon", "--out", "/tmp/x"]) == 2
    assert "cannot read time 'soon'" in capsys.readouterr().err
