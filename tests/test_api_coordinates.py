"""Coordinates on the wire: {lat, lon} in every place a node is taken, snapped to the nearest
access node; lat/lon beside every node answered; a network without a CRS refuses points.

The tiny line network has its nodes at (lat 0, lon 0..5) (external ids 100..105): a degree of
longitude at the equator is 111 km, so 0.001 degree is 111 m, within the 500 m limit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import httpx
import pytest
from asgi_sync import sync_client
from dispatch_calls import app_for, ok, refused
from dispatch_harness import tiny_scenario

from dispatcher.api.convert import Wire
from dispatcher.service import ClockAnswer
from services.domain import VehiclePlan
from services.ids import NodeId, VehicleId
from services.network.snap import haversine_m
from services.state.memory import MemoryFleetStore
from services.state.records import OrderRecord, VehicleRecord


def near(node: int, *, d_lon: float = 0.001) -> dict:
    """A point 111 m east of the node of external id `node` (lon = node - 100)."""
    return {"lat": 0.0, "lon": node - 100 + d_lon}


FAR = {"lat": 0.0, "lon": 1.4}  # 44.5 km from 101, the nearest
FAR_M = float(haversine_m(0.0, 1.4, 0.0, 1.0))


def far_message(field: str) -> str:
    return (
        f'{field}={{"lat": 0.0, "lon": 1.4}}: {FAR_M:.0f} m from the nearest access node (101); '
        "the limit is 500 m (--max-snap-m)"
    )


@pytest.fixture
def api() -> Iterator[httpx.Client]:
    with sync_client(app_for(MemoryFleetStore(), tiny_scenario(6, []))) as client:
        yield client


def test_a_request_by_coordinates(api: httpx.Client) -> None:
    body = {"origin": near(101), "destination": near(104, d_lon=-0.002), "time_s": 30.0}
    answer = ok(api.post("/requests", json=body), 201)
    assert (answer["origin"], answer["origin_lat"], answer["origin_lon"]) == (101, 0.0, 1.0)
    assert (answer["destination"], answer["destination_lat"], answer["destination_lon"]) == (
        104,
        0.0,
        4.0,
    )
    mixed = ok(api.post("/requests", json={"origin": 102, "destination": near(100)}), 201)
    assert (mixed["origin"], mixed["destination"]) == (102, 100)
    assert refused(api.post("/requests", json={"origin": FAR, "destination": 101}), 422) == (
        far_message("origin")
    )
    assert refused(api.post("/requests", json={"origin": 101, "destination": FAR}), 422) == (
        far_message("destination")
    )


def test_points_are_checked_as_points(api: httpx.Client) -> None:
    for point, message in [
        ({"lat": 91.0, "lon": 1.0}, "origin.lat=91.0: Input should be less than or equal to 90"),
        ({"lat": 0.0, "lon": -180.5}, "origin.lon=-180.5: Input should be greater than or equal"),
        ({"lat": 0.0}, "origin.lon: required, not given"),
        ({"lat": 0.0, "lon": 1.0, "alt": 3}, "origin.alt=3: Extra inputs are not permitted"),
        ({"lat": "0", "lon": 1.0}, 'origin.lat="0": Input should be a valid number'),
        ("101", 'origin="101": Input should be a valid integer'),
        (True, "origin=true: Input should be a valid integer"),
    ]:
        detail = refused(api.post("/requests", json={"origin": point, "destination": 101}), 422)
        assert message in detail


def test_bulk_requests_by_coordinates(api: httpx.Client) -> None:
    items = [
        {"origin": near(101), "destination": near(103)},
        {"origin": FAR, "destination": 102},
        {"origin": 100, "destination": near(105, d_lon=-0.001)},
    ]
    results = ok(api.post("/requests/bulk", json={"requests": items}))["results"]
    assert [r["status_code"] for r in results] == [201, 422, 201]
    assert (results[0]["request"]["origin"], results[0]["request"]["destination"]) == (101, 103)
    assert results[1]["detail"] == far_message("origin")
    assert results[2]["request"]["destination_lon"] == 5.0


def test_vehicles_registered_by_coordinates(api: httpx.Client) -> None:
    one = ok(api.post("/vehicles", json={"vehicle_id": 0, "node": near(102)}), 201)
    assert (one["node"], one["lat"], one["lon"]) == (102, 0.0, 2.0)
    assert refused(api.post("/vehicles", json={"vehicle_id": 1, "node": FAR}), 422) == (
        far_message("node")
    )
    items = [{"vehicle_id": 1, "node": near(104)}, {"vehicle_id": 2, "node": FAR}]
    results = ok(api.post("/vehicles/bulk", json={"vehicles": items}))["results"]
    assert [r["status_code"] for r in results] == [201, 422]
    assert results[0]["vehicle"]["node"] == 104
    assert results[1]["detail"] == far_message("node")


def test_events_by_coordinates(api: httpx.Client) -> None:
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    ok(api.post("/vehicles", json={"vehicle_id": 1, "node": 105}), 201)
    moved = ok(
        api.post(
            "/vehicles/0/events",
            json={"events": [{"kind": "position", "node": near(101), "time_s": 100.0}]},
        )
    )
    assert (moved["node"], moved["lat"], moved["lon"], moved["time_s"]) == (101, 0.0, 1.0, 100.0)
    fleet = {
        "vehicles": [
            {"vehicle_id": 0, "events": [{"kind": "position", "node": near(102), "time_s": 200.0}]},
            {"vehicle_id": 1, "events": [{"kind": "position", "node": near(104), "time_s": 90.0}]},
        ]
    }
    assert ok(api.post("/vehicles/events", json=fleet)) == {"vehicles": 2, "events": 2}
    assert [v["node"] for v in ok(api.get("/vehicles"))] == [102, 104]
    far = [{"kind": "position", "node": FAR, "time_s": 300.0}]
    detail = refused(api.post("/vehicles/0/events", json={"events": far}), 422)
    assert detail == far_message("events[0].node")
    ended = [{"kind": "repositioning_ended", "node": FAR, "time_s": 300.0}]
    detail = refused(api.post("/vehicles/events", json={"vehicles": [
        {"vehicle_id": 1, "events": ended}]}), 422)  # fmt: skip
    assert detail == far_message("vehicles[0].events[0].node")


def test_a_clock_step_takes_coordinates_in_its_reports_and_requests(api: httpx.Client) -> None:
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": near(100)}), 201)
    step = {
        "now_s": 0.0,
        "vehicles": [
            {"vehicle_id": 0, "events": [{"kind": "position", "node": near(100), "time_s": 0.0}]}
        ],
        "requests": [
            {"client_request_id": "a", "origin": near(101), "destination": near(104)},
            {"client_request_id": "b", "origin": FAR, "destination": near(104)},
        ],
    }
    answer = ok(api.post("/clock", json=step))
    assert [r["status_code"] for r in answer["requests"]] == [201, 422]
    assert answer["requests"][1]["detail"] == far_message("origin")
    assert answer["batches"][0]["assigned"] == {"0": 0}  # stored before the batch at 0 s
    stops = answer["schedules"]["0"]
    assert [(s["node"], s["lat"], s["lon"], s["kind"]) for s in stops] == [
        (101, 0.0, 1.0, "pickup"),
        (104, 0.0, 4.0, "dropoff"),
    ]
    far = [{"kind": "position", "node": FAR, "time_s": 120.0}]
    bad = {"now_s": 120.0, "vehicles": [{"vehicle_id": 0, "events": far}]}
    assert refused(api.post("/clock", json=bad), 422) == far_message("vehicles[0].events[0].node")


def test_the_snap_limit_is_a_setting() -> None:
    app = app_for(MemoryFleetStore(), tiny_scenario(6, []), max_snap_m=50_000.0)
    with sync_client(app) as api:
        answer = ok(api.post("/requests", json={"origin": FAR, "destination": 104}), 201)
        assert answer["origin"] == 101
        assert ok(api.get("/network"))["max_snap_m"] == 50_000.0
        too_far = {"lat": 0.5, "lon": 1.4}  # 71 km from 101
        detail = refused(api.post("/requests", json={"origin": too_far, "destination": 104}), 422)
        assert "m from the nearest access node (101); the limit is 50000 m" in detail


def test_a_network_without_a_crs_refuses_points() -> None:
    sc = tiny_scenario(6, [])
    sc = dataclasses.replace(sc, network=dataclasses.replace(sc.network, geographic=False))
    with sync_client(app_for(MemoryFleetStore(), sc)) as api:
        detail = refused(api.post("/requests", json={"origin": near(101), "destination": 104}), 422)
        assert detail == (
            'origin={"lat": 0.0, "lon": 1.001}: network \'tiny\' has no CRS (its positions are '
            "projected x/y); give the node's external id instead"
        )
        answer = ok(api.post("/requests", json={"origin": 101, "destination": 104}), 201)
        assert (answer["origin_lat"], answer["origin_lon"]) == (None, None)
        network = ok(api.get("/network"))
        assert network["crs"] == "projected"
        for path in ("/network/nodes", "/network/edges", "/zones"):
            assert "has no CRS (projected x/y): GeoJSON needs WGS84" in refused(api.get(path), 409)


def test_orders_and_repositioning_legs_give_the_targets_coordinates() -> None:
    wire = Wire(tiny_scenario(6, []).network)
    answer = wire.clock_answer(ClockAnswer(60.0, (), {}, (OrderRecord(VehicleId(3), NodeId(5)),)))
    assert [o.model_dump() for o in answer.orders] == [
        {"vehicle_id": 3, "target_node": 105, "target_lat": 0.0, "target_lon": 5.0}
    ]
    plan = VehiclePlan(VehicleId(3), NodeId(1), 60.0, 4)
    leg = wire.vehicle(VehicleRecord(plan, repositioning=(NodeId(4), 400.0))).repositioning
    assert leg is not None and leg.model_dump() == {
        "target_node": 104, "target_lat": 0.0, "target_lon": 4.0, "arrival_s": 400.0
    }  # fmt: skip
    assert wire.lat_lon(2) == (0.0, 2.0)
