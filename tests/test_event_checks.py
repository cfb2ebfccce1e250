"""Every vehicle event checked: times in the run's day and in order, legal transitions, ids that
fit 64 bits; each refusal a 4xx naming the vehicle, request and times, and nothing stored."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from asgi_sync import sync_client
from dispatch_calls import END_S, app_for, assigned_trip, ok, position, refused
from dispatch_harness import tiny_scenario

from services.ids import VehicleId
from services.state.protocol import FleetStore


@pytest.fixture
def sc():
    return tiny_scenario(6, [])


@pytest.fixture
def api(store: FleetStore, sc) -> Iterator[httpx.Client]:
    with sync_client(app_for(store, sc)) as client:
        yield client


def events(api: httpx.Client, *items: dict, vehicle: int = 0) -> httpx.Response:
    return api.post(f"/vehicles/{vehicle}/events", json={"events": list(items)})


def picked_up(time_s: float, departure_s: float | None = None, rid: int = 0) -> dict:
    depart = time_s + 30.0 if departure_s is None else departure_s
    return {"kind": "picked_up", "request_id": rid, "time_s": time_s, "departure_s": depart}


def dropped_off(time_s: float, rid: int = 0) -> dict:
    return {"kind": "dropped_off", "request_id": rid, "time_s": time_s}


@pytest.mark.parametrize(
    ("time_s", "why"),
    [
        (-1.0, "Input should be greater than or equal to 0"),  # the wire model's bound
        (END_S + 86400.0 + 1.0, "outside the run's day"),  # the run's own day
    ],
)
def test_an_event_outside_the_runs_day_is_refused(api, store, time_s, why) -> None:
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    before = store.get_vehicle(VehicleId(0))
    detail = refused(events(api, position(101, time_s)), 422)
    assert detail.startswith(f"events[0].time_s={time_s!r}: {why}")
    assert store.get_vehicle(VehicleId(0)) == before


def test_a_drop_off_before_its_pick_up_is_refused_naming_both_times(api, store) -> None:
    assigned_trip(api)  # request 0 on vehicle 0, pick-up at node 101
    detail = refused(events(api, picked_up(160.0), dropped_off(150.0)), 409)
    assert detail == (
        "events[1].time_s=150.0: vehicle 0 cannot drop off request 0 before its pick-up at 160.0"
    )
    ok(events(api, picked_up(160.0)))
    detail = refused(events(api, dropped_off(100.0)), 409)  # against the stored pick-up
    assert detail.endswith("cannot drop off request 0 before its pick-up at 160.0")
    ok(events(api, dropped_off(500.0)))


def test_a_pick_up_before_the_request_or_departing_before_it_began_is_refused(api) -> None:
    assigned_trip(api)  # request 0 made at 30 s
    detail = refused(events(api, picked_up(20.0)), 409)
    assert detail == (
        "events[0].time_s=20.0: vehicle 0 cannot pick up request 0 before it was made (30.0)"
    )
    detail = refused(events(api, picked_up(160.0, departure_s=150.0)), 422)
    assert detail == "events[0].departure_s=150.0: before the pick-up's time_s 160.0"


def test_events_going_back_in_time_are_refused(api) -> None:
    assigned_trip(api)
    ending = {"kind": "repositioning_ended", "node": 101, "time_s": 100.0}
    detail = refused(events(api, picked_up(160.0), ending), 409)
    assert "vehicle 0" in detail and "go back in time" in detail


def test_a_repositioning_end_without_a_leg_is_refused_and_a_repeat_is_not(api, store) -> None:
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    ending = {"kind": "repositioning_ended", "node": 103, "time_s": 50.0}
    detail = refused(events(api, ending), 409)
    assert detail == (
        "events[0]: vehicle 0 is not repositioning (repositioning_ended at time_s=50.0, "
        "elsewhere than where it rests since 0.0)"
    )
    # a repeat of an end already applied: the vehicle rests where it ended
    ok(events(api, {**ending, "node": 100}))


@pytest.mark.parametrize("big", [2**63, 2**70, -(2**70)])
def test_ids_that_do_not_fit_64_bits_are_a_4xx(api, big) -> None:
    response = api.post("/vehicles", json={"vehicle_id": big, "node": 100})
    assert response.status_code == 422, response.text
    bulk = api.post("/vehicles/events", json={"vehicles": [{"vehicle_id": big, "events": []}]})
    assert bulk.status_code == 422, bulk.text
    pick = events(api, picked_up(100.0, rid=big))
    assert pick.status_code == 422, pick.text
    node = api.post("/vehicles", json={"vehicle_id": 1, "node": big})
    assert node.status_code == 422, node.text
    for path in (f"/vehicles/{big}", f"/requests/{big}"):
        assert 400 <= api.get(path).status_code < 500, path


def test_a_repositioning_end_leaves_the_vehicle_where_it_ended_and_a_repeat_changes_nothing():
    """The end moves the planning position to the leg's end (a later position in the same report
    wins); the same report again, alone or after a later position, changes nothing."""
    from dispatcher.service.vehicle_events import (
        PositionReport,
        RepositioningEndReport,
        apply_events,
    )
    from services.domain import VehiclePlan
    from services.ids import NodeId
    from services.state.records import VehicleRecord

    moving = VehicleRecord(
        VehiclePlan(VehicleId(0), NodeId(2), 100.0, 4), repositioning=(NodeId(5), 400.0)
    )
    end = RepositioningEndReport(NodeId(5), 400.0)
    ended, updates = apply_events(moving, [end], {})
    assert (ended.plan.node, ended.plan.time_s, ended.repositioning) == (5, 400.0, None)
    assert updates == []
    assert apply_events(ended, [end], {})[0] == ended  # a repeat
    later, _ = apply_events(moving, [end, PositionReport(NodeId(5), 460.0)], {})
    assert (later.plan.node, later.plan.time_s) == (5, 460.0)
    moved_on, _ = apply_events(ended, [PositionReport(NodeId(4), 500.0)], {})
    assert apply_events(moved_on, [end], {})[0] == moved_on  # an old end after a later position
