"""FleetPy's rules (services.service_rules, simulator_client.run.rules): floored release, the
detour limit from the start of boarding, the profile and its options, kpis.json's record,
--demand by path, initial positions from a CSV, and `simulate --seeds`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import Timing, check, dropoff_stop, pickup_stop, stop_times
from simulator_client.cli.main import build_parser, main
from simulator_client.run.seeds import summarise

FLEETPY = ServiceParams(release="floored", detour_limit="fleetpy")
DATA = Path(__file__).resolve().parents[1] / "data" / "fleetpy_example"


def make(t: float, params: ServiceParams, direct_s: float = 100.0) -> Request:
    return Request.create(
        RequestId(1),
        t,
        NodeId(0),
        NodeId(1),
        direct_time_s=direct_s,
        direct_distance_m=1000.0,
        params=params,
    )


@pytest.mark.parametrize(("t", "released"), [(0.0, 0.0), (59.9, 0.0), (60.0, 60.0), (97.0, 60.0)])
def test_floored_release_moves_the_request_time_and_its_window(t, released):
    r = make(t, FLEETPY)
    assert r.time_s == released
    assert r.latest_pickup_s == released + 360.0
    paper = make(t, ServiceParams())
    assert paper.time_s == t and paper.latest_pickup_s == t + 360.0


def test_detour_limits_in_ride_seconds():
    assert make(0.0, ServiceParams()).max_ride_time_s == pytest.approx(140.0)
    # FleetPy: 1.4 x (100 + 30) from the start of boarding = 152 s from the departure
    assert make(0.0, FLEETPY).max_ride_time_s == pytest.approx(1.4 * 130.0 - 30.0)
    with pytest.raises(ValueError, match="detour_limit 'loose' is unknown"):
        ServiceParams(detour_limit="loose")


@pytest.mark.parametrize(
    ("rule", "drive_s", "ok"),
    [("fleetpy", 152.0, True), ("fleetpy", 153.0, False), ("paper", 140.0, True),
     ("paper", 141.0, False)],
)  # fmt: skip
def test_detour_limit_is_measured_from_the_start_of_boarding(rule, drive_s, ok):
    """A 100 s direct trip driven in `drive_s` after 30 s boarding: FleetPy allows arrival by
    boarding start + 1.4 x (100 + 30) = 182 s, the paper by departure + 1.4 x 100 = 170 s."""
    params = ServiceParams(detour_limit=rule)
    r = make(0.0, params)
    tm = Timing(tt_flat=[0.0, drive_s, drive_s, 0.0], node_count=2, boarding_s=30.0)
    v = VehiclePlan(VehicleId(0), NodeId(0), 0.0, 4)
    sched = (pickup_stop(r), dropoff_stop(r))
    times = stop_times(v, sched, {r.id: r}, tm)
    assert (times[0].begin_s, times[1].arrival_s) == (0.0, 30.0 + drive_s)
    got = check(v, sched, {r.id: r}, tm)
    assert (got is None) == ok, got


def test_profile_and_each_rule_alone():
    from simulator_client.run.rules import rules_of

    parse = build_parser().parse_args
    base = ["simulate", "--fleet", "1", "--out", "x"]
    assert rules_of(parse(base)) == {
        "release": "request",
        "detour_limit": "paper",
        "objective": "system-time",
        "fleet_placement": "uniform",
    }
    fp = rules_of(parse([*base, "--rules", "fleetpy"]))
    assert fp == {
        "release": "floored",
        "detour_limit": "fleetpy",
        "objective": "distance-and-user-times",
        "reassign_unpicked": True,
        "fleet_placement": "fleetpy",
    }
    mixed = rules_of(parse([*base, "--rules", "fleetpy", "--lock-assigned", "--objective",
                            "system-time"]))  # fmt: skip
    assert mixed["reassign_unpicked"] is False and mixed["objective"] == "system-time"
    assert mixed["release"] == "floored"
    alone = rules_of(parse([*base, "--release", "floored"]))
    assert alone["release"] == "floored" and alone["detour_limit"] == "paper"
    assert "reassign_unpicked" not in alone  # the paper profile keeps AssignmentConfig's default


RUN = ["--scenario", "fleetpy-example", "--demand", "example_100", "--fleet", "4", "--end", "10m"]


def test_kpis_record_the_rules_and_waits_count_from_the_release(tmp_path, capsys):
    out = tmp_path / "fp"
    assert main(["simulate", *RUN, "--rules", "fleetpy", "--no-progress", "--out", str(out)]) == 0
    kpis = json.loads((out / "kpis.json").read_text())
    assert kpis["rules"] == {
        "profile": "fleetpy",
        "release": "floored",
        "detour_limit": "fleetpy",
        "reassign_unpicked": True,
        "objective": "distance-and-user-times",
        "value_of_time_ct_per_s": 0.45833,
        "distance_cost_ct_per_m": 0.0694,
        "fleet_placement": "fleetpy",
        "initial_positions": "FleetPy's draw",
    }
    assert kpis["params"]["release"] == "floored"
    import pandas as pd

    reqs = pd.read_parquet(out / "requests.parquet")
    assert len(reqs) > 0
    assert all(float(t) % 60.0 == 0.0 for t in reqs["request_time_s"])
    served = reqs[reqs["status"] == "served"]
    assert (served["wait_s"] == served["pickup_s"] - served["request_time_s"]).all()


def test_demand_by_path_and_a_bad_name(tmp_path, capsys):
    lines = (DATA / "demand" / "example_100.csv").read_text().splitlines()
    path = tmp_path / "mine.csv"
    path.write_text("\n".join(lines[:11]) + "\n")
    assert main(["scenario", "show", "--scenario", "fleetpy-example", "--demand", str(path),
                 "--json"]) == 0  # fmt: skip
    shown = json.loads(capsys.readouterr().out)
    assert shown["requests"] == 10 and shown["source"] == "mine.csv"
    assert shown["zones_given"] is True  # FleetPy's own zones, not the set cover's
    assert main(["scenario", "show", "--scenario", "fleetpy-example", "--demand", str(path)]) == 0
    zones = [line for line in capsys.readouterr().out.splitlines() if line.startswith("zones")]
    assert zones == ["zones               6 (the scenario's own, read from its files)"]
    assert main(["scenario", "show", "--scenario", "fleetpy-example", "--demand", "x3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "demand 'x3' is neither a bundled demand" in err[0]
    assert main(["scenario", "show", "--scenario", "fleetpy-example", "--demand",
                 "example_x3_1200", "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["requests"] == 1200


def test_initial_positions_from_a_csv(tmp_path, capsys):
    nodes = [2992, 2967, 2966, 2983]
    path = tmp_path / "init.csv"
    path.write_text("vehicle_id,node_index\n" + "".join(f"{k},{n}\n" for k, n in enumerate(nodes)))
    out = tmp_path / "run"
    argv = ["simulate", *RUN, "--initial-positions", str(path), "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    from services.scenario_build import ScenarioConfig, build_scenario

    net = build_scenario(ScenarioConfig(name="fleetpy-example", demand="example_100")).network
    kpis = json.loads((out / "kpis.json").read_text())
    assert kpis["rules"]["initial_positions"] == str(path)
    assert kpis["rules"]["fleet_placement"] == "file"
    from simulator_client.run.rules import read_positions

    assert read_positions(path, net, 4, 0) == [net.node_of_external(n) for n in nodes]
    with pytest.raises(ValueError, match="4 rows for --fleet 5 vehicles"):
        read_positions(path, net, 5, 0)


def test_seeds_write_one_folder_each_and_the_summary(tmp_path, capsys, monkeypatch):
    import services.solver_counts

    # every run warns: each seed's warning line must say which seed it is of
    monkeypatch.setattr(services.solver_counts, "warning_line", lambda block: "warning: shortcut")
    out = tmp_path / "seeds"
    argv = ["simulate", *RUN, "--seed", "3", "--seeds", "3", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    table = captured.out
    assert "mean over 3 seeds" in table and "95 % CI" in table
    warnings = [line for line in captured.err.splitlines() if "warning: shortcut" in line]
    assert warnings == [f"seed {s}: warning: shortcut" for s in (3, 4, 5)], captured.err
    summary = json.loads((out / "seeds.json").read_text())
    assert summary["seeds"] == [3, 4, 5]
    per_seed = [json.loads((out / f"seed_{s}" / "kpis.json").read_text()) for s in (3, 4, 5)]
    assert [k["seed"] for k in per_seed] == [3, 4, 5]
    for key in ("served", "mean_wait_s", "vkm"):
        got = summary["kpis"][key]
        values = [float(k[key]) for k in per_seed]
        assert got["values"] == values
        assert got["mean"] == pytest.approx(sum(values) / 3)
    assert not (out / "kpis.json").exists()


def test_summary_statistics():
    s = summarise([1.0, 2.0, 3.0, 4.0])
    assert s["mean"] == 2.5
    assert s["sd"] == pytest.approx(math.sqrt(5.0 / 3.0))
    half = 3.182446305284263 * math.sqrt(5.0 / 3.0) / 2.0  # t(0.975, 3)
    assert s["ci95"] == pytest.approx([2.5 - half, 2.5 + half])
    one = summarise([7.0])
    assert one["sd"] is None and one["ci95"] is None


def test_run_json_says_which_scenario_options_were_ignored(tmp_path, capsys):
    trips = tmp_path / "trips.csv"
    trips.write_text("not read\n")
    out = tmp_path / "run"
    assert main(["simulate", *RUN, "--trips", str(trips), "--no-progress", "--out", str(out)]) == 0
    assert "warning: --trips is not read by --scenario fleetpy-example" in capsys.readouterr().err
    record = json.loads((out / "run.json").read_text())
    assert record["ignored_options"] == ["--trips"] and record["arguments"]["trips"] == str(trips)
    plain = tmp_path / "plain"
    assert main(["simulate", *RUN, "--no-progress", "--out", str(plain)]) == 0
    assert json.loads((plain / "run.json").read_text())["ignored_options"] == []
