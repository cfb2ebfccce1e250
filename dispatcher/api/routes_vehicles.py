"""`/vehicles`: register a vehicle, read the fleet, report what the world did."""

from __future__ import annotations

from fastapi import APIRouter, status

from dispatcher.api.auth import PrincipalDep, forbidden
from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.models import (
    FleetEvents,
    FleetEventsApplied,
    VehicleCreate,
    VehicleEvents,
    VehicleIdPath,
    VehicleItemAnswer,
    VehiclePublic,
    VehiclesBulk,
    VehiclesBulkAnswer,
)
from dispatcher.service import BadInput, Conflict
from services.ids import VehicleId

router = APIRouter(prefix="/vehicles", tags=["vehicles"])


@router.post("", status_code=status.HTTP_201_CREATED)
def create_vehicle(body: VehicleCreate, core: CoreDep, wire: WireDep) -> VehiclePublic:
    """A new idle vehicle; an id already registered: 409."""
    record = core.register_vehicle(
        VehicleId(body.vehicle_id),
        wire.node_in("node", body.node),
        time_s=body.time_s,
        capacity_seats=body.capacity_seats,
    )
    return wire.vehicle(record)


@router.post("/bulk")
def create_vehicles(body: VehiclesBulk, core: CoreDep, wire: WireDep) -> VehiclesBulkAnswer:
    """Many vehicles in one call, in order; each one answered as `POST /vehicles` would (a
    refused item does not stop the others)."""
    results = []
    for item in body.vehicles:
        try:
            record = core.register_vehicle(
                VehicleId(item.vehicle_id),
                wire.node_in("node", item.node),
                time_s=item.time_s,
                capacity_seats=item.capacity_seats,
            )
        except (BadInput, Conflict) as exc:
            code = 422 if isinstance(exc, BadInput) else 409
            results.append(VehicleItemAnswer(status_code=code, vehicle=None, detail=str(exc)))
            continue
        results.append(
            VehicleItemAnswer(status_code=201, vehicle=wire.vehicle(record), detail=None)
        )
    return VehiclesBulkAnswer(results=results)


@router.get("")
def list_vehicles(core: CoreDep, wire: WireDep) -> list[VehiclePublic]:
    """Every vehicle; 503 `run_lost` if the store lost the run (its empty fleet is no answer)."""
    core.store.check_run()
    return [wire.vehicle(v) for v in core.vehicles()]


@router.post("/events")
def report_fleet_events(
    body: FleetEvents, core: CoreDep, wire: WireDep, who: PrincipalDep
) -> FleetEventsApplied:
    """Every vehicle's events since the last report, in one call and one atomic write (a
    vehicle token: only its own)."""
    if any(not who.may_use_vehicle(v.vehicle_id) for v in body.vehicles):
        raise forbidden("a vehicle token may use only its own vehicle")
    reports = [
        (VehicleId(v.vehicle_id), wire.events(v.events, f"vehicles[{i}]."))
        for i, v in enumerate(body.vehicles)
    ]
    core.apply_events(reports)
    return FleetEventsApplied(
        vehicles=len(reports), events=sum(len(events) for _, events in reports)
    )


@router.get("/{vehicle_id}")
def read_vehicle(vehicle_id: VehicleIdPath, core: CoreDep, wire: WireDep) -> VehiclePublic:
    return wire.vehicle(core.get_vehicle(VehicleId(vehicle_id)))


@router.post("/{vehicle_id}/events")
def report_vehicle_events(
    vehicle_id: VehicleIdPath, body: VehicleEvents, core: CoreDep, wire: WireDep
) -> VehiclePublic:
    """One vehicle's events, in order; the answer is its state after them."""
    vid = VehicleId(vehicle_id)
    core.get_vehicle(vid)  # an unknown vehicle in the path is a 404
    (record,) = core.apply_events([(vid, wire.events(body.events, ""))], labels=[""])
    return wire.vehicle(record)
