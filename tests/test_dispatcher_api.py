"""The dispatcher's REST API on a tiny line network, on the memory store and a real Redis store.

Calls go through `httpx.ASGITransport` (a sync client over it: `asgi_sync`). Nodes on the wire
are 100 + the dense id. The app's lifespan, health, metrics and settings: test_dispatcher_app.py.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import pytest
from asgi_sync import sync_client
from dispatch_calls import (
    DIRECT_S,
    END_S,
    MAX_RIDE_S,
    app_for,
    assigned_trip,
    ok,
    position,
    refused,
    step,
    trip,
)
from dispatch_harness import PARAMS, tiny_scenario

from services.ids import RequestId, VehicleId
from services.state.protocol import RUN_GONE, FleetStore
from services.state.records import RequestStatus


@pytest.fixture
def sc():
    return tiny_scenario(6, [])


@pytest.fixture
def api(store: FleetStore, sc) -> Iterator[httpx.Client]:
    with sync_client(app_for(store, sc)) as client:
        yield client


# -- requests ------------------------------------------------------------------------------------


def test_post_and_read_a_request(api: httpx.Client) -> None:
    body = ok(api.post("/requests", json=trip()), 201)
    assert body == {
        "id": 0,
        "client_request_id": "trip-1",
        "status": "pending",
        "vehicle_id": None,
        "pickup_eta_s": None,
        "time_s": 30.0,
        "origin": 101,
        "origin_lat": 0.0,
        "origin_lon": 1.0,
        "destination": 104,
        "destination_lat": 0.0,
        "destination_lon": 4.0,
        "latest_pickup_s": 30.0 + PARAMS.max_wait_s,
        "direct_time_s": DIRECT_S,
        "direct_distance_m": 3000.0,
        "max_ride_time_s": MAX_RIDE_S,
        "history": [{"status": "pending", "time_s": 30.0}],
    }
    assert ok(api.get("/requests/0")) == body
    # no client id, no time: a key of the server's, and the clock (the slice start)
    second = ok(api.post("/requests", json={"origin": 102, "destination": 100}), 201)
    assert (second["id"], second["client_request_id"], second["time_s"]) == (1, "auto:1", 0.0)


def test_a_repeated_post_answers_the_first_request(api: httpx.Client, store: FleetStore) -> None:
    first = ok(api.post("/requests", json=trip()), 201)
    assert ok(api.post("/requests", json=trip()), 200) == first
    assert ok(api.post("/requests", json=trip(time_s=None)), 200) == first
    assert [r.id for r in store.requests(RequestStatus.PENDING)] == [0]
    message = refused(api.post("/requests", json=trip(origin=102)), 409)
    assert message == (
        "origin: client_request_id='trip-1' was posted before (request 0) with another origin; "
        "a repeat must repeat the request"
    )
    step(api, 60.0)  # the batch runs (no vehicle: rejected); the repeat still finds it
    again = ok(api.post("/requests", json=trip()), 200)
    assert (again["id"], again["status"]) == (0, "rejected")
    assert len(store.requests(RequestStatus.REJECTED)) == 1


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (trip(origin="101"), 'origin="101": Input should be a valid integer'),
        (trip(origin=101.5), "origin=101.5: Input should be a valid integer"),
        ({"origin": 101}, "destination: required, not given"),
        (trip(origin=999), "origin=999: unknown node (not in network 'tiny')"),
        (trip(destination=101), "destination=101: the same node as the origin"),
        (trip(time_s=-1.0), "time_s=-1.0: outside the scenario slice [0.0, 3600.0)"),
        (trip(time_s=END_S), "time_s=3600.0: outside the scenario slice [0.0, 3600.0)"),
        (trip(time_s="30"), 'time_s="30": Input should be a valid number'),
        (trip(orgin=101), "orgin=101: Extra inputs are not permitted"),
        (trip(client_request_id=""), 'client_request_id="": String should have at least 1'),
        ([1, 2], "body=[1, 2]: Input should be a valid dictionary"),
    ],
)
def test_bad_requests_name_the_field_and_value(
    api: httpx.Client, store: FleetStore, body: object, message: str
) -> None:
    response = api.post("/requests", json=body)
    assert message in refused(response, 422)
    assert store.requests(RequestStatus.PENDING) == []
    assert ok(api.post("/requests", json=trip()), 201)["id"] == 0  # no id was used up


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ('{"origin": 101, "destination": 104, "time_s": NaN}', "time_s=NaN: Input should be a fin"),
        ('{"origin": 101, "destination": 104, "time_s": Infinity}', "time_s=Infinity: Input"),
        ('{"origin": 101,', "body: not valid JSON"),
    ],
)
def test_non_json_numbers_and_broken_json(api: httpx.Client, raw: str, message: str) -> None:
    response = api.post("/requests", content=raw, headers={"content-type": "application/json"})
    assert message in refused(response, 422)
    errors = response.json()["errors"]
    assert errors and all("field" in e and "message" in e for e in errors)


def test_times_before_the_clock_are_refused(api: httpx.Client) -> None:
    step(api, 120.0)
    message = refused(api.post("/requests", json=trip(time_s=60.0)), 422)
    assert message == "time_s=60.0: before the clock 120.0 (its batch has run)"
    assert ok(api.post("/requests", json=trip(time_s=120.0)), 201)["time_s"] == 120.0
    assert refused(api.post("/clock", json={"now_s": 60.0}), 422) == (
        "now_s=60.0: before the clock 120.0 (it only goes on)"
    )
    assert 'now_s="soon"' in refused(api.post("/clock", json={"now_s": "soon"}), 422)


def test_unknown_ids(api: httpx.Client) -> None:
    assert refused(api.get("/requests/7"), 404) == "request_id=7: unknown request"
    assert refused(api.delete("/requests/7"), 404) == "request_id=7: unknown request"
    assert 'request_id="abc": Input should be a valid integer' in refused(
        api.get("/requests/abc"), 422
    )
    assert refused(api.get("/vehicles/3"), 404) == "vehicle_id=3: unknown vehicle"
    assert refused(api.post("/vehicles/3/events", json={"events": []}), 404) == (
        "vehicle_id=3: unknown vehicle"
    )


# -- vehicles ------------------------------------------------------------------------------------


def test_register_and_read_vehicles(api: httpx.Client) -> None:
    body = ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    assert body == {
        "vehicle_id": 0,
        "state": "idle",
        "node": 100,
        "lat": 0.0,
        "lon": 0.0,
        "time_s": 0.0,
        "capacity_seats": PARAMS.capacity_seats,
        "onboard": [],
        "ride_deadline_s": {},
        "schedule": [],
        "repositioning": None,
        "revision": 1,
    }
    vehicle = {"vehicle_id": 3, "node": 105, "time_s": 12.5, "capacity_seats": 2}
    ok(api.post("/vehicles", json=vehicle), 201)
    assert [v["vehicle_id"] for v in ok(api.get("/vehicles"))] == [0, 3]
    assert ok(api.get("/vehicles/3"))["capacity_seats"] == 2
    again = api.post("/vehicles", json={"vehicle_id": 0, "node": 101})
    assert refused(again, 409) == "vehicle_id=0: already registered"
    for bad, message in [
        ({"vehicle_id": -1, "node": 100}, "vehicle_id=-1: Input should be greater than or equal"),
        ({"vehicle_id": 1, "node": 7}, "node=7: unknown node (not in network 'tiny')"),
        ({"vehicle_id": 1, "node": 100, "capacity_seats": 0}, "capacity_seats=0: Input should"),
        ({"vehicle_id": 1}, "node: required, not given"),
    ]:
        assert message in refused(api.post("/vehicles", json=bad), 422)
    assert ok(api.get("/vehicles/0")) == body  # refusals changed nothing


def test_a_lockstep_step_assigns_and_returns_the_schedule(api: httpx.Client) -> None:
    answer = assigned_trip(api)
    assert [(b["batch_no"], b["assigned"], b["rejected"]) for b in answer["batches"]] == [
        (1, {"0": 0}, [])
    ]
    assert answer["schedules"] == {
        "0": [
            {"node": 101, "lat": 0.0, "lon": 1.0, "request_id": 0, "kind": "pickup"},
            {"node": 104, "lat": 0.0, "lon": 4.0, "request_id": 0, "kind": "dropoff"},
        ]
    }
    assert answer["orders"] == []
    request = ok(api.get("/requests/0"))
    assert (request["status"], request["vehicle_id"], request["pickup_eta_s"]) == (
        "assigned",
        0,
        160.0,
    )
    vehicle = ok(api.get("/vehicles/0"))
    assert (vehicle["state"], vehicle["schedule"]) == ("to_pickup", answer["schedules"]["0"])
    assert ok(api.get("/clock")) == {
        "now_s": 60.0,
        "mode": "replay",
        "batch_no": 1,
        "last_batch_s": 60.0,
        "start_s": 0.0,
        "end_s": END_S,
        "repositioning_interval_s": 900.0,
    }
    assert step(api, 60.0) == answer  # a retried step: the same answer, nothing run twice
    beyond = api.post("/clock", json={"now_s": END_S + 0.5})  # after the last batch (at end_s)
    assert refused(beyond, 422) == (
        f"now_s={END_S + 0.5!r}: after the run's last batch at {END_S!r} s (slice [0.0, {END_S!r}))"
    )
    at_end = step(api, END_S)  # runs the batches up to the last
    assert at_end["batches"][-1]["batch_no"] == END_S / 60.0
    assert step(api, END_S)["batches"] == at_end["batches"]  # a retried step


def test_events_pick_up_and_drop_off(api: httpx.Client, store: FleetStore) -> None:
    assigned_trip(api)
    events = [
        position(101, 160.0),
        {"kind": "picked_up", "request_id": 0, "time_s": 160.0, "departure_s": 190.0},
    ]
    vehicle = ok(api.post("/vehicles/0/events", json={"events": events}))
    assert (vehicle["state"], vehicle["onboard"], vehicle["node"]) == ("occupied", [0], 101)
    assert vehicle["ride_deadline_s"] == {"0": 190.0 + MAX_RIDE_S}
    assert vehicle["schedule"] == [
        {"node": 104, "lat": 0.0, "lon": 4.0, "request_id": 0, "kind": "dropoff"}
    ]
    assert ok(api.get("/requests/0"))["status"] == "picked_up"
    # a repeated report changes nothing
    assert ok(api.post("/vehicles/0/events", json={"events": events})) == vehicle
    # but a "repeat" timed before the request was made is wrong, applied pick-up or not
    early = {"kind": "picked_up", "request_id": 0, "time_s": 10.0, "departure_s": 10.0}
    assert refused(api.post("/vehicles/0/events", json={"events": [early]}), 409) == (
        "events[0].time_s=10.0: vehicle 0 cannot pick up request 0 before it was made (30.0)"
    )
    message = refused(api.delete("/requests/0"), 409)
    assert message == (
        "request_id=0: status='picked_up'; the rider is on board; a request can be cancelled "
        "while pending or assigned"
    )
    fleet = {"vehicles": [{"vehicle_id": 0, "events": [
        {"kind": "dropped_off", "request_id": 0, "time_s": 490.0}, position(104, 520.0),
    ]}]}  # fmt: skip
    assert ok(api.post("/vehicles/events", json=fleet)) == {"vehicles": 1, "events": 2}
    assert ok(api.post("/vehicles/events", json=fleet)) == {"vehicles": 1, "events": 2}
    done = store.get_request(RequestId(0))
    assert done.status is RequestStatus.DELIVERED
    assert [s.value for s, _ in done.history] == ["pending", "assigned", "picked_up", "delivered"]
    vehicle = ok(api.get("/vehicles/0"))
    assert (vehicle["state"], vehicle["node"], vehicle["time_s"]) == ("idle", 104, 520.0)
    assert (vehicle["onboard"], vehicle["schedule"]) == ([], [])


def test_bad_events_are_refused_and_write_nothing(api: httpx.Client, store: FleetStore) -> None:
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    ok(api.post("/vehicles", json={"vehicle_id": 1, "node": 105}), 201)
    ok(api.post("/requests", json=trip()), 201)  # pending: nobody may pick it up yet
    before = store.vehicles()
    pickup = {"kind": "picked_up", "request_id": 0, "time_s": 40.0, "departure_s": 70.0}
    one = [
        ([pickup], 409, "events[0].request_id=0: vehicle 0 cannot pick up request 0, which is "
                        "pending"),
        ([{"kind": "dropped_off", "request_id": 0, "time_s": 1.0}], 409,
         "events[0].request_id=0: request 0 is not on board vehicle 0 (it is pending)"),
        ([position(100, 1.0), {**pickup, "request_id": 9}], 422,
         "events[1].request_id=9: unknown request"),
        ([position(999, 1.0)], 422, "events[0].node=999: unknown node"),
        ([{"kind": "teleported", "node": 100}], 422, "events[0]="),
        ([{"kind": "picked_up", "request_id": 0, "time_s": 1.0}], 422,
         "events[0].departure_s: required, not given"),
        ([position(100, -float("inf"))], 422, "events[0].time_s=-Infinity: Input should be a fin"),
    ]  # fmt: skip
    for events, status, message in one:
        body = json.dumps({"events": events})
        response = api.post("/vehicles/0/events", content=body,
                            headers={"content-type": "application/json"})  # fmt: skip
        assert message in refused(response, status), events
    moved = (0, [position(101, 5.0)])  # valid, but its call fails as a whole
    fleet = [
        ([moved, (5, [])], 422, "vehicles[1].vehicle_id=5: unknown vehicle"),
        ([moved, (0, [])], 422, "vehicles[1].vehicle_id=0: named twice in one call"),
        ([moved, (1, [pickup])], 409, "vehicles[1].events[0].request_id=0: vehicle 1 cannot"),
        ([moved, (1, [position(7, 5.0)])], 422, "vehicles[1].events[0].node=7: unknown node"),
    ]
    for reports, status, message in fleet:
        body = {"vehicles": [{"vehicle_id": v, "events": e} for v, e in reports]}
        assert message in refused(api.post("/vehicles/events", json=body), status)
    assert store.vehicles() == before  # not even vehicle 0's valid position was written
    assert store.get_request(RequestId(0)).status is RequestStatus.PENDING


# -- cancellations -------------------------------------------------------------------------------


def test_cancel_before_pick_up(api: httpx.Client, store: FleetStore) -> None:
    answer = assigned_trip(api)
    assert answer["batches"][0]["assigned"] == {"0": 0}
    ok(api.post("/requests", json=trip(client_request_id="trip-2", time_s=90.0)), 201)
    pending = ok(api.delete("/requests/1"))
    assert (pending["status"], pending["schedule"], pending["vehicle_id"]) == (
        "cancelled",
        None,
        None,
    )
    assigned = ok(api.delete("/requests/0"))
    assert (assigned["status"], assigned["vehicle_id"], assigned["schedule"]) == (
        "cancelled",
        0,
        [],
    )
    assert store.get_vehicle(VehicleId(0)).plan.schedule == ()  # its stops left atomically
    assert ok(api.get("/vehicles/0"))["state"] == "idle"
    repeat = ok(api.delete("/requests/0"))  # a retried cancel: the same request, still cancelled
    assert (repeat["id"], repeat["status"]) == (0, "cancelled")
    assert step(api, 120.0)["batches"][0]["assigned"] == {}  # cancelled: not in the next batch
    ok(api.post("/requests", json=trip(client_request_id="trip-3", time_s=130.0)), 201)
    ok(api.post("/vehicles/0/events", json={"events": [position(105, 180.0)]}))
    step(api, 180.0)  # from node 105, node 101 is 400 s away: more than the wait allows
    assert ok(api.get("/requests/2"))["status"] == "rejected"
    assert refused(api.delete("/requests/2"), 409) == (
        "request_id=2: status='rejected'; no vehicle took it, there is nothing to cancel; a "
        "request can be cancelled while pending or assigned"
    )


def test_a_store_that_lost_the_run_answers_503_run_lost_not_unknown(sc) -> None:
    from services.state.memory import MemoryFleetStore

    store = MemoryFleetStore()
    with sync_client(app_for(store, sc)) as api:
        ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        store.lose_run()
        lost = f"the store lost run 'memory': {RUN_GONE}"
        for response in (
            api.post("/vehicles/0/events", json={"events": [position(101, 10.0)]}),
            api.get("/vehicles/0"),
            api.get("/healthz"),
            api.get("/clock"),
            api.post("/clock", json={"now_s": 60.0}),
            api.post("/requests", json=trip()),
            api.get("/vehicles"),
            api.get("/run"),  # read only: it does not start the run again
            api.post("/requests", json=trip()),
            api.get("/healthz"),
        ):
            assert response.status_code == 503, response.text
            assert response.json() == {"detail": lost, "error": "run_lost"}
        assert store.vehicles() == [] and store.get_clock() is None  # nothing written again


@pytest.mark.redis
def test_a_run_deleted_under_the_dispatcher_is_not_made_again_by_a_read(
    sc, redis_client, prefix
) -> None:
    """`ridepool runs delete` (or a Redis restart) while the dispatcher serves: the tokens
    outlive the run's keys, so the calls reach their routes. `GET /run` and `GET /vehicles` answer
    503 `run_lost` too, and none of them writes the run again (no new incarnation, no key)."""
    from conftest import delete_prefix

    from services.state.redis_store import RedisFleetStore

    store = RedisFleetStore(redis_client, prefix=prefix)
    with sync_client(app_for(store, sc)) as api:
        ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        delete_prefix(redis_client, prefix)
        for response in (api.get("/run"), api.get("/vehicles"), api.post("/requests", json=trip())):
            assert response.status_code == 503, response.text
            assert response.json()["error"] == "run_lost"
        assert list(redis_client.scan_iter(match=f"{prefix}*")) == []
