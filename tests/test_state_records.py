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
    }
    assert S.CANCELLED not in LEGAL_TRANSITIONS[S.PICKED_UP]
