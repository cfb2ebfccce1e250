"""Hand-built fleet-store records for the store tests (requests, vehicles, status updates)."""

from __future__ import annotations

from dataclasses import replace

from services.domain import Request, Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.state.protocol import FleetStore
from services.state.records import RequestRecord, RequestStatus, StatusUpdate, VehicleRecord

S = RequestStatus
AWKWARD_S = 0.1 + 0.2  # 0.30000000000000004: survives only an exact codec


def request(rid: int, time_s: float = 100.0, origin: int = 1, destination: int = 4) -> Request:
    return Request(
        id=RequestId(rid),
        time_s=time_s,
        origin=NodeId(origin),
        destination=NodeId(destination),
        direct_time_s=300.0 + 1 / 3,
        direct_distance_m=2345.678901234567,
        latest_pickup_s=time_s + 360.0,
        max_ride_time_s=(300.0 + 1 / 3) * 1.4,
    )


def new_record(rid: int, client_id: str | None = None, time_s: float = 100.0) -> RequestRecord:
    return RequestRecord.new(
        request(rid, time_s), client_request_id=f"c{rid}" if client_id is None else client_id
    )


def vehicle(vid: int, node: int = 0, time_s: float = 0.0) -> VehicleRecord:
    return VehicleRecord(VehiclePlan(VehicleId(vid), NodeId(node), time_s, capacity_seats=4))


def add(store: FleetStore, client_id: str, time_s: float = 100.0) -> RequestRecord:
    record, created = store.add_request(
        new_record(store.next_request_id(), client_id, time_s=time_s)
    )
    assert created
    return record


def assign(rid: int, vid: int, at_s: float = 120.0, eta_s: float | None = 200.0) -> StatusUpdate:
    return StatusUpdate(RequestId(rid), S.ASSIGNED, at_s, VehicleId(vid), eta_s)


def to(rid: int, status: RequestStatus, at_s: float) -> StatusUpdate:
    return StatusUpdate(RequestId(rid), status, at_s)


def with_schedule(v: VehicleRecord, rid: int) -> VehicleRecord:
    stops = (
        Stop(NodeId(1), RequestId(rid), StopKind.PICKUP),
        Stop(NodeId(4), RequestId(rid), StopKind.DROPOFF),
    )
    return replace(v, plan=replace(v.plan, schedule=stops))


def two_vehicles_three_requests(store: FleetStore) -> tuple[VehicleRecord, VehicleRecord]:
    """Vehicles 0 (node 0) and 1 (node 3), and pending requests c0, c1, c2."""
    v0, v1 = store.upsert_vehicle(vehicle(0)), store.upsert_vehicle(vehicle(1, node=3))
    for cid in ("c0", "c1", "c2"):
        add(store, cid)
    return v0, v1


def store_state(store: FleetStore) -> tuple[object, ...]:
    """Everything a store holds of the fleet and the requests, to compare before and after."""
    return (store.vehicles(), *(store.requests(s) for s in S))
