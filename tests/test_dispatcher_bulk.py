"""`POST /requests/bulk`, `POST /vehicles/bulk` and `POST /clock` carrying the vehicles' reports
(the replay's two calls a batch), on the memory store and a real Redis store."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from asgi_sync import sync_client
from dispatch_calls import app_for, ok, position, refused, step, trip
from dispatch_harness import tiny_scenario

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


@pytest.mark.parametrize(
    ("vehicles", "status", "named"),
    [
        ([{"vehicle_id": 7, "events": [position(101, 60.0)]}], 422, "vehicle_id=7"),  # unknown
        ([{"vehicle_id": 0, "events": [position(999, 60.0)]}], 422, "node=999"),  # malformed
        (  # a pick-up of a request vehicle 0 was never given: the state contradicts it
            [{"vehicle_id": 0, "events": [
                {"kind": "picked_up", "request_id": 0, "time_s": 40.0, "departure_s": 70.0}
            ]}],
            409,
            "request_id=0",
        ),
    ],
)  # fmt: skip
def test_a_refused_report_on_the_clock_stores_nothing_of_the_step(
    api: httpx.Client, store, vehicles, status, named
) -> None:
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    ok(api.post("/requests", json=trip(client_request_id="early", time_s=10.0)), 201)  # id 0
    body = {"now_s": 60.0, "vehicles": vehicles, "requests": [trip(client_request_id="new")]}
    assert named in refused(api.post("/clock", json=body), status)
    assert ok(api.get("/clock"))["batch_no"] is None
    assert store.get_vehicle(0).plan.node == 0
    assert store.find_request("new") is None  # the step's request was not stored either
    assert [r.client_request_id for r in store.requests(RequestStatus.PENDING)] == ["early"]


def test_a_clock_going_back_or_in_live_mode_stores_nothing(sc, store) -> None:
    with sync_client(app_for(store, sc)) as api:
        step(api, 0.0)
        step(api, 60.0)
        body = {"now_s": 0.0, "requests": [trip(client_request_id="late", time_s=70.0)]}
        assert "before the clock" in refused(api.post("/clock", json=body), 422)
        assert store.find_request("late") is None
    with sync_client(app_for(MemoryFleetStore(), sc, clock="live")) as live:
        body = {"now_s": 60.0, "requests": [trip(client_request_id="live")]}
        assert "live mode" in refused(live.post("/clock", json=body), 409)
        assert live.get("/requests/0").status_code == 404


def test_a_bulk_item_is_answered_as_if_posted_after_the_items_before_it(
    api: httpx.Client, store
) -> None:
    step(api, 0.0)
    step(api, 60.0)
    items = [trip(client_request_id="a", time_s=70.0), trip(client_request_id="a", time_s=30.0)]
    bulk = ok(api.post("/requests/bulk", json={"requests": items}))["results"]
    # posted one by one: the second names a passed time, but its client id is the first's,
    # whose time differs: a conflict (409), not a refused time (422)
    assert [r["status_code"] for r in bulk] == [201, 409]
    assert "client_request_id='a' was posted before" in bulk[1]["detail"]
    single = api.post("/requests", json=items[1])
    assert single.status_code == 409
    # the other order: the refused item comes first, when its client id is still unknown
    later = [trip(client_request_id="b", time_s=30.0), trip(client_request_id="b", time_s=70.0)]
    bulk = ok(api.post("/requests/bulk", json={"requests": later}))["results"]
    assert [r["status_code"] for r in bulk] == [422, 201]


def test_a_client_id_may_not_take_the_automatic_prefix(api: httpx.Client, store) -> None:
    assert "auto:" in refused(api.post("/requests", json=trip(client_request_id="auto:0")), 422)
    assert store.requests(RequestStatus.PENDING) == []
