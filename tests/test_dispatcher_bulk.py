"""`POST /requests/bulk`, `POST /vehicles/bulk` and `POST /clock` carrying the vehicles' reports
(the replay's two calls a batch), on the memory store and a real Redis store."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from asgi_sync import sync_client
from dispatch_calls import app_for, ok, position, refused, step, trip
from dispatch_harness import tiny_scenario

from services.ids import RequestId
from services.state.memory import MemoryFleetStore
from services.state.protocol import FleetStore
from services.state.records import RequestStatus


@pytest.fixture
def sc():
    return tiny_scenario(6, [])


@pytest.fixture
def api(store: FleetStore, sc) -> Iterator[httpx.Client]:
    with sync_client(app_for(store, sc)) as client:
        yield client


def test_bulk_requests_are_answered_per_item_in_order(api: httpx.Client, store) -> None:
    items = [
        trip(client_request_id="a"),
        trip(client_request_id="b", origin=999),  # unknown node: refused alone
        trip(client_request_id="c", time_s=40.0),
        trip(client_request_id="a"),  # a repeat: the first answer, nothing created
        trip(client_request_id="c", time_s=50.0),  # a repeat naming another time: 409
    ]
    results = ok(api.post("/requests/bulk", json={"requests": items}))["results"]
    assert [r["status_code"] for r in results] == [201, 422, 201, 200, 409]
    assert results[1]["request"] is None and results[1]["detail"].startswith("origin=999")
    assert "time_s" in results[4]["detail"]
    a, c = results[0]["request"], results[2]["request"]
    assert results[3]["request"] == a and a["id"] < c["id"]
    assert [r.client_request_id for r in store.requests(RequestStatus.PENDING)] == ["a", "c"]
    single = ok(api.post("/requests", json=trip(client_request_id="c", time_s=40.0)))
    assert single == c  # the single endpoint agrees with the item's answer


def test_bulk_vehicles_are_answered_per_item_in_order(api: httpx.Client, store) -> None:
    items = [
        {"vehicle_id": 0, "node": 100},
        {"vehicle_id": 1, "node": 999},  # unknown node: refused alone
        {"vehicle_id": 2, "node": 101, "capacity_seats": 2},
        {"vehicle_id": 0, "node": 102},  # registered already: 409
    ]
    results = ok(api.post("/vehicles/bulk", json={"vehicles": items}))["results"]
    assert [r["status_code"] for r in results] == [201, 422, 201, 409]
    assert results[1]["vehicle"] is None and results[1]["detail"].startswith("node=999")
    assert "vehicle_id=0" in results[3]["detail"]
    assert [v.id for v in store.vehicles()] == [0, 2]
    assert results[2]["vehicle"] == ok(api.get("/vehicles/2"))
    assert results[2]["vehicle"]["capacity_seats"] == 2 and store.get_vehicle(0).plan.node == 0


def test_a_malformed_bulk_body_creates_nothing(api: httpx.Client, store) -> None:
    items = [trip(client_request_id="a"), trip(client_request_id="b", origin="101")]
    assert api.post("/requests/bulk", json={"requests": items}).status_code == 422
    assert store.requests(RequestStatus.PENDING) == []


def test_clock_with_reports_and_requests_equals_the_separate_calls(sc) -> None:
    answers = []
    for combined in (True, False):
        with sync_client(app_for(MemoryFleetStore(), sc)) as client:
            ok(client.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
            step(client, 0.0)
            report = [{"vehicle_id": 0, "events": [position(102, 60.0)]}]
            items = [trip(time_s=45.0), trip(client_request_id="x", origin=999)]
            if combined:
                body = {"now_s": 60.0, "vehicles": report, "requests": items}
                answer = ok(client.post("/clock", json=body))
                posted = answer["requests"]
            else:
                ok(client.post("/vehicles/events", json={"vehicles": report}))
                posted = ok(client.post("/requests/bulk", json={"requests": items}))["results"]
                answer = ok(client.post("/clock", json={"now_s": 60.0}))
                assert answer["requests"] is None
            vehicle = ok(client.get("/vehicles/0"))
            request = ok(client.get("/requests/0"))
            answers.append((answer["batches"], answer["schedules"], vehicle, request, posted))
    for a in answers:
        a[0][0]["duration_s"] = None  # timing only
    assert answers[0] == answers[1]
    batches, _, vehicle, request, posted = answers[0]
    assert batches[0]["assigned"] == {"0": 0} and vehicle["node"] == 102
    assert request["status"] == "assigned" and request["vehicle_id"] == 0
    assert [p["status_code"] for p in posted] == [201, 422]
    assert posted[1]["detail"].startswith("origin=999")


def test_a_refused_report_on_the_clock_moves_nothing(api: httpx.Client, store) -> None:
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    body = {"now_s": 60.0, "vehicles": [{"vehicle_id": 7, "events": [position(101, 60.0)]}]}
    assert "vehicle_id=7" in refused(api.post("/clock", json=body), 422)
    assert ok(api.get("/clock"))["batch_no"] is None
    assert store.get_vehicle(0).plan.node == 0
    with pytest.raises(KeyError):
        store.get_request(RequestId(0))
