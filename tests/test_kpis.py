"""KPIs and tables by hand for a tiny event log; the embedded runner end to end, deterministic."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tiny_world import greedy_assign, line_network, make_request, one_zone, random_repositioner

from dispatcher.types import AssignmentConfig
from services.domain import ServiceParams
from services.scenario import Scenario
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import (
    compute_kpis,
    deterministic_kpis,
    fleet_state_table,
    format_kpi_table,
    write_outputs,
    zone_table,
)
from simulator_client.world.events import (
    Assigned,
    DroppedOff,
    Moved,
    PickedUp,
    Rejected,
    RepositioningEnded,
    RepositioningStarted,
    RequestReceived,
    VehicleState,
    events_frame,
    read_events,
)
from simulator_client.world.invariants import violations

PARAMS = ServiceParams()


def rq(rid: int, t: float, o: int, d: int, direct_s: float) -> RequestReceived:
    return RequestReceived(t, rid, o, d, direct_s, direct_s * 10.0, t + 360.0, direct_s * 1.4)


# Vehicle 0 (at node 0) pools requests 1 and 2; request 3 is rejected; vehicle 1 (at node 5)
# repositions to node 3. Links are 100 s and 1000 m.
LOG = [
    VehicleState(0.0, 0, "idle", 0, 0),
    VehicleState(0.0, 1, "idle", 0, 5),
    rq(1, 0.0, 1, 3, 200.0),
    rq(2, 10.0, 1, 4, 300.0),
    Assigned(0.0, 1, 0),
    VehicleState(0.0, 0, "to_pickup", 0, 0),
    rq(3, 30.0, 5, 0, 500.0),
    Assigned(60.0, 2, 0),
    Rejected(60.0, 3),
    RepositioningStarted(60.0, 1, 5, 3, 60.0, 260.0),
    VehicleState(60.0, 1, "repositioning", 0, 5),
    Moved(100.0, 0, 0, 1, 0.0, 100.0, 1000.0, "empty", 0),
    PickedUp(100.0, 0, 1, 1, 100.0, 130.0),
    VehicleState(100.0, 0, "occupied", 1, 1),
    PickedUp(100.0, 0, 2, 1, 100.0, 130.0),
    VehicleState(100.0, 0, "occupied", 2, 1),
    Moved(260.0, 1, 5, 3, 60.0, 260.0, 2000.0, "repositioning", 0),
    RepositioningEnded(260.0, 1, 3, completed=True),
    VehicleState(260.0, 1, "idle", 0, 3),
    Moved(330.0, 0, 1, 3, 130.0, 330.0, 2000.0, "occupied", 2),
    DroppedOff(330.0, 0, 1, 3, 330.0, 360.0),
    VehicleState(330.0, 0, "occupied", 1, 3),
    Moved(460.0, 0, 3, 4, 360.0, 460.0, 1000.0, "occupied", 1),
    DroppedOff(460.0, 0, 2, 4, 460.0, 490.0),
    VehicleState(460.0, 0, "idle", 0, 4),
]


def test_kpis_by_hand():
    k = compute_kpis(LOG, fleet_size=2, final_s=600.0, assignment_step_s=[0.1, 0.3, 0.2])
    assert (k["requests"], k["served"], k["rejected"]) == (3, 2, 1)
    assert k["served_share"] == pytest.approx(2 / 3)
    assert (k["mean_wait_s"], k["median_wait_s"], k["p90_wait_s"]) == (95.0, 95.0, 99.0)
    assert k["mean_rel_detour"] == pytest.approx((0.0 + 330.0 / 300.0 - 1.0) / 2)
    assert k["vrh_per_vehicle_h"] == pytest.approx(360.0 / 3600.0 / 2)
    assert (k["vkm"], k["vkm_empty"], k["vkm_occupied"], k["vkm_repositioning"]) == (6, 1, 3, 2)
    assert k["empty_vkm_share"] == 0.5
    assert k["repositioning_vkm_share"] == pytest.approx(1 / 3)
    assert k["saved_distance"] == pytest.approx(1.0 - 6.0 / 5.0)
    assert k["mean_occupancy"] == pytest.approx(5.0 / 6.0)
    assert k["shared_rides_share"] == 1.0
    assert k["assignment_step_s"]["median"] == pytest.approx(0.2)
    assert k["assignment_step_s"]["max"] == pytest.approx(0.3)
    assert k["repositioning_step_s"] == {
        "count": 0,
        "mean": None,
        "median": None,
        "p95": None,
        "max": None,
    }
    assert violations(LOG, capacity_seats=4, kpis=k) == []


def test_rides_that_only_touch_are_not_shared():
    log = [
        rq(1, 0.0, 1, 2, 100.0),
        rq(2, 0.0, 2, 3, 100.0),
        PickedUp(100.0, 0, 1, 1, 100.0, 130.0),
        DroppedOff(230.0, 0, 1, 2, 230.0, 260.0),
        PickedUp(230.0, 0, 2, 2, 230.0, 260.0),
        DroppedOff(360.0, 0, 2, 3, 360.0, 390.0),
    ]
    assert compute_kpis(log, fleet_size=1, final_s=400.0)["shared_rides_share"] == 0.0


def test_fleet_state_table_counts_each_minute():
    table = fleet_state_table(LOG, capacity_seats=4, start_s=0.0, final_s=600.0)
    assert list(table.columns) == [
        "time_s",
        "clock",
        "idle",
        "repositioning",
        "to_pickup",
        "occupied_1",
        "occupied_2",
        "occupied_3",
        "occupied_4",
    ]
    assert len(table) == 11
    states = table.drop(columns=["time_s", "clock"]).to_numpy()
    assert (states.sum(axis=1) == 2).all()
    names = list(table.columns[2:])
    rows = {t: dict(zip(names, r, strict=True)) for t, r in zip(table.time_s, states, strict=True)}
    assert rows[0.0] == {**dict.fromkeys(names, 0), "idle": 1, "to_pickup": 1}
    assert rows[60.0]["repositioning"] == 1 and rows[60.0]["to_pickup"] == 1
    assert rows[300.0]["occupied_2"] == 1 and rows[300.0]["idle"] == 1
    assert rows[360.0]["occupied_1"] == 1
    assert rows[480.0]["idle"] == 2


def test_zone_table_unserved_and_idle_seconds():
    table = zone_table(LOG, zone_of_node=np.array([0, 0, 0, 0, 1, 1]), zone_count=2, final_s=600.0)
    assert table.to_dict("list") == {
        "zone": [0, 1],
        "requests": [2, 1],
        "served": [2, 0],
        "unserved": [0, 1],
        "idle_vehicle_s": [340.0, 200.0],  # v1 at node 3 260-600; v0 at 4 460-600, v1 at 5 0-60
    }


def test_zone_table_counts_nodes_outside_every_zone_in_a_last_row():
    table = zone_table(
        LOG,
        zone_of_node=np.array([0, 0, 0, 0, 1, -1]),
        zone_count=2,
        final_s=600.0,
        centroids=[0, 4],
    )
    assert table.to_dict("list") == {
        "zone": [0, 1, -1],
        "centroid_node": [0, 4, -1],
        "requests": [2, 0, 1],
        "served": [2, 0, 0],
        "unserved": [0, 0, 1],
        "idle_vehicle_s": [340.0, 140.0, 60.0],
    }


def test_event_table_round_trip(tmp_path):
    frame = events_frame(LOG)
    assert len(frame) == len(LOG) and frame["kind"].iloc[0] == "vehicle_state"
    assert frame["vehicle_id"].dtype.name == "Int64" and frame["vehicle_id"].isna().sum() == 3 + 1
    frame.to_parquet(tmp_path / "e.parquet", index=False)
    assert read_events(tmp_path / "e.parquet") == LOG
    assert list(events_frame([]).columns) == list(frame.columns)


def test_format_kpi_table():
    k = compute_kpis(LOG, fleet_size=2, final_s=600.0, meta={"scenario": "tiny"})
    text = format_kpi_table(k)
    assert "served share" in text and "66.7 %" in text and "tiny" in text


# -- the embedded runner ------------------------------------------------------------------------


def scenario(n: int, trips: list[tuple[float, int, int]], *, zones: int = 1) -> Scenario:
    net = line_network(n)
    requests = tuple(
        make_request(i, t, o, d, net, PARAMS) for i, (t, o, d) in enumerate(sorted(trips))
    )
    return Scenario("tiny", net, one_zone(net, zones), requests, PARAMS)


def run(sc: Scenario, *, fleet: int, seed: int, end_s: float, repositioner=None, **kw):
    return run_embedded(
        sc,
        fleet_size=fleet,
        repositioner=repositioner,
        forecast=None,
        assignment_config=AssignmentConfig(),
        start_s=0.0,
        end_s=end_s,
        seed=seed,
        progress=False,
        assign=greedy_assign,
        **kw,
    )


def test_embedded_single_request_exact(tmp_path):
    sc = scenario(6, [(30.0, 1, 4)])
    sc.network.access[:] = False
    sc.network.access[0] = True  # the one vehicle starts at node 0
    result = run(sc, fleet=1, seed=0, end_s=120.0)
    served = [(e.kind, e.time_s) for e in result.events if isinstance(e, (PickedUp, DroppedOff))]
    assert served == [("picked_up", 160.0), ("dropped_off", 490.0)]  # assigned in batch 60 s
    k = result.kpis
    assert (k["requests"], k["served"], k["mean_wait_s"], k["mean_rel_detour"]) == (1, 1, 130, 0)
    assert (k["vkm"], k["empty_vkm_share"]) == (4.0, 0.25)
    assert k["saved_distance"] == pytest.approx(1.0 - 4.0 / 3.0)
    assert k["vrh_per_vehicle_h"] == pytest.approx(330.0 / 3600.0)
    assert (k["final_s"], k["unfinished_vehicles"], k["repositioning"]) == (540.0, 0, "none")
    assert k["assignment_step_s"]["count"] == 3  # batches at 0, 60, 120
    assert list(result.fleet_states.time_s) == [60.0 * i for i in range(10)]

    paths = write_outputs(result, tmp_path)
    assert sorted(p.name for p in paths) == [
        "events.parquet",
        "fleet_states.csv",
        "kpis.json",
        "requests.parquet",
        "vehicles.parquet",
        "zones.csv",
        "zones.geojson",
    ]
    text = (tmp_path / "kpis.json").read_text()
    assert json.loads(text) == json.loads(json.dumps(k))
    keys = list(json.loads(text))
    assert keys == sorted(keys)
    assert read_events(tmp_path / "events.parquet", network=sc.network) == result.events


def trips(count: int, n: int, seed: int) -> list[tuple[float, int, int]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        o, d = rng.choice(n, size=2, replace=False)
        out.append((float(rng.integers(0, 1800)), int(o), int(d)))
    return out


def test_embedded_run_is_deterministic_and_keeps_the_invariants(tmp_path):
    sc = scenario(12, trips(30, 12, seed=11), zones=3)
    kw = {"repositioner": random_repositioner, "repositioning_interval_s": 300.0}
    a = run(sc, fleet=3, seed=7, end_s=1800.0, **kw)
    b = run(sc, fleet=3, seed=7, end_s=1800.0, **kw)
    assert a.events == b.events
    assert deterministic_kpis(a.kpis) == deterministic_kpis(b.kpis)
    assert a.fleet_states.equals(b.fleet_states) and a.zones.equals(b.zones)
    assert a.kpis["repositioning_step_s"]["count"] == 6  # ticks at 0, 300, ..., 1500
    assert any(isinstance(e, RepositioningStarted) for e in a.events)
    assert 0 < a.kpis["served"] <= a.kpis["requests"] == 30
    assert a.kpis["unfinished_vehicles"] == 0
    assert violations(a.events, capacity_seats=4, network=sc.network, kpis=a.kpis) == []
    assert a.zones["requests"].sum() == 30
    c = run(sc, fleet=3, seed=8, end_s=1800.0, **kw)
    assert c.events != a.events
    write_outputs(a, tmp_path / "a")
    write_outputs(b, tmp_path / "b")
    for name in ("events.parquet", "fleet_states.csv", "zones.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    ka, kb = (json.loads((tmp_path / d / "kpis.json").read_text()) for d in "ab")
    assert deterministic_kpis(ka) == deterministic_kpis(kb)


def test_embedded_rejects_a_repositioning_interval_off_the_batch_grid():
    sc = scenario(4, [(0.0, 1, 2)])
    with pytest.raises(ValueError, match="multiple of the batch"):
        run(sc, fleet=1, seed=0, end_s=60.0, repositioning_interval_s=90.0)
