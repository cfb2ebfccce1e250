"""The fleet-store records' JSON codecs: exact, deterministic, strict."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from fleet_records import AWKWARD_S, S, new_record, request, vehicle, with_schedule

from services.domain import Stop, StopKind
from services.ids import NodeId, RequestId
from services.state.records import (
    LEGAL_TRANSITIONS,
    RequestRecord,
    VehicleRecord,
    decodes_to_itself,
    request_from_json,
    request_to_json,
    schedule_from_json,
    schedule_to_json,
    stop_from_json,
    stop_to_json,
)


def test_stop_and_schedule_codecs() -> None:
    stop = Stop(NodeId(3), RequestId(7), StopKind.DROPOFF)
    assert stop_to_json(stop) == '{"node":3,"request_id":7,"kind":"dropoff"}'
    assert stop_from_json(stop_to_json(stop)) == stop
    schedule = with_schedule(vehicle(0), 7).plan.schedule
    assert schedule_from_json(schedule_to_json(schedule)) == schedule
    assert schedule_from_json("[]") == ()


def test_request_codec_is_exact_and_takes_numpy_scalars() -> None:
    r = replace(request(4), time_s=AWKWARD_S)
    assert request_from_json(request_to_json(r)) == r
    # float32 travel times from the network tables come back as the same float64 value
    t32 = np.float32(1) / np.float32(3)
    back = request_from_json(request_to_json(replace(r, direct_time_s=t32, origin=np.int64(5))))
    assert back.direct_time_s == float(t32) and type(back.direct_time_s) is float
    assert back.origin == 5 and type(back.origin) is int


def test_records_round_trip_and_bytes_are_deterministic() -> None:
    rec = replace(
        new_record(2),
        status=S.ASSIGNED,
        vehicle_id=1,
        pickup_eta_s=1 / 3,
        history=((S.PENDING, 100.0), (S.ASSIGNED, AWKWARD_S)),
    )
    assert RequestRecord.from_json(rec.to_json()) == rec
    assert RequestRecord.from_json(rec.to_json().encode()) == rec  # Redis gives bytes
    assert rec.entered_s(S.ASSIGNED) == AWKWARD_S and rec.entered_s(S.REJECTED) is None
    plan = replace(vehicle(0).plan, ride_deadline_s={RequestId(10): 2.5, RequestId(9): 1.5})
    v = VehicleRecord(plan, repositioning=(NodeId(3), AWKWARD_S), revision=7)
    assert VehicleRecord.from_json(v.to_json()) == v
    assert json.loads(v.to_json())["ride_deadline_s"] == [[9, 1.5], [10, 2.5]]
    assert v.to_json() == VehicleRecord.from_json(v.to_json()).to_json()


def test_a_record_that_decodes_to_itself_is_told_from_one_that_does_not() -> None:
    plan = replace(
        with_schedule(vehicle(0, time_s=AWKWARD_S), 7).plan,
        onboard=(RequestId(3), RequestId(5)),
        ride_deadline_s={RequestId(3): 1.5, RequestId(5): 2.5},
    )
    v = VehicleRecord(plan, repositioning=(NodeId(3), AWKWARD_S), revision=4)
    back = VehicleRecord.from_json(v.to_json())
    assert decodes_to_itself(v) and decodes_to_itself(back) and back == v
    unlike = [
        replace(v, plan=replace(plan, time_s=np.float32(1) / np.float32(3))),  # numpy scalar
        replace(v, plan=replace(plan, node=np.int64(2))),
        replace(v, plan=replace(plan, ride_deadline_s={RequestId(5): 2.5, RequestId(3): 1.5})),
        replace(v, plan=replace(plan, onboard=[RequestId(3), RequestId(5)])),  # a list
        replace(v, repositioning=(NodeId(3), 7)),  # an int time
        replace(
            v, plan=replace(plan, schedule=(Stop(np.int64(1), RequestId(7), StopKind.PICKUP),))
        ),
    ]
    for other in unlike:
        assert not decodes_to_itself(other), other
        assert decodes_to_itself(VehicleRecord.from_json(other.to_json()))


def test_non_finite_numbers_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="pickup_eta_s=inf"):
        replace(new_record(0), pickup_eta_s=float("inf")).to_json()
    with pytest.raises(ValueError, match="repositioning.arrival_s=nan"):
        VehicleRecord(vehicle(0).plan, repositioning=(NodeId(1), float("nan"))).to_json()


def test_final_statuses_have_no_way_out() -> None:
    assert {s for s, nxt in LEGAL_TRANSITIONS.items() if not nxt} == {
        S.REJECTED,
        S.DELIVERED,
        S.CANCELLED,
        S.NO_SHOW,
    }
    assert S.CANCELLED not in LEGAL_TRANSITIONS[S.PICKED_UP]
    # live mode: an unconfirmed pick-up expires; a late vehicle's request nobody can take
    assert {S.NO_SHOW, S.REJECTED} <= LEGAL_TRANSITIONS[S.ASSIGNED]
    assert S.NO_SHOW not in LEGAL_TRANSITIONS[S.PENDING] | LEGAL_TRANSITIONS[S.PICKED_UP]
