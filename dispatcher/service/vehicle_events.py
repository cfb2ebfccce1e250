"""What the world reports of a vehicle, and the `VehicleRecord` it leaves (a pure function).

The dispatcher keeps each vehicle's `VehiclePlan` as `World.plans()` gives it (docs/SERVICES.md):
the planning position from `position` reports; on-board requests with their ride deadline
(pick-up departure + max ride time, the float operation `SimVehicle` does); the schedule minus
the stops reported served. Every report is safe to repeat: a pick-up or drop-off already applied,
or a repositioning end of a vehicle that is not repositioning, changes nothing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

from dispatcher.service.errors import Conflict
from services.domain import Schedule, StopKind
from services.ids import NodeId, RequestId
from services.state.records import RequestRecord, RequestStatus, StatusUpdate, VehicleRecord


@dataclass(frozen=True, slots=True)
class PositionReport:
    """The next node the vehicle passes (or the stop it boards at) and when: `World.plans()`."""

    node: NodeId
    time_s: float


@dataclass(frozen=True, slots=True)
class PickupReport:
    request_id: RequestId
    time_s: float
    """When boarding began (`PickedUp.time_s`)."""
    departure_s: float
    """When the vehicle leaves the pick-up (`PickedUp.depart_s`): the ride deadline's base."""


@dataclass(frozen=True, slots=True)
class DropoffReport:
    request_id: RequestId
    time_s: float


@dataclass(frozen=True, slots=True)
class RepositioningEndReport:
    node: NodeId
    time_s: float


VehicleEvent = PositionReport | PickupReport | DropoffReport | RepositioningEndReport


def apply_events(
    record: VehicleRecord,
    events: Sequence[VehicleEvent],
    requests: Mapping[RequestId, RequestRecord],
    *,
    where: str = "",
) -> tuple[VehicleRecord, list[StatusUpdate]]:
    """`record` after `events` (in order), and the status changes they make.

    `requests` holds the stored record of every request the events name; `where` prefixes the
    field names in messages (e.g. "vehicles[3]."). A report the vehicle's state contradicts (a
    pick-up of a request it was not given) raises `Conflict`.
    """
    plan = record.plan
    vid = plan.id
    node, time_s = plan.node, plan.time_s
    schedule: Schedule = plan.schedule
    deadlines = dict(plan.ride_deadline_s)
    repositioning = record.repositioning
    updates: list[StatusUpdate] = []
    confirmed: set[RequestId] = set()
    """Pick-ups reported in this call."""
    for j, e in enumerate(events):
        field = f"{where}events[{j}]"
        if isinstance(e, PositionReport):
            node, time_s = e.node, float(e.time_s)
        elif isinstance(e, RepositioningEndReport):
            repositioning = None
        elif isinstance(e, PickupReport):
            stored = requests[e.request_id]
            if e.request_id in confirmed or _served_by(stored, vid, RequestStatus.PICKED_UP):
                continue  # reported before
            given = stored.status is RequestStatus.ASSIGNED and stored.vehicle_id == vid
            if not given:
                raise Conflict(
                    f"{field}.request_id={e.request_id}: vehicle {vid} cannot pick up request "
                    f"{e.request_id}, which is {stored.status.value}"
                    + ("" if stored.vehicle_id is None else f" with vehicle {stored.vehicle_id}")
                )
            confirmed.add(e.request_id)
            if e.request_id not in deadlines:  # else live mode presumed it on board
                schedule = _without(schedule, e.request_id, StopKind.PICKUP, field, vid, live=True)
            if _has_stop(schedule, e.request_id, StopKind.DROPOFF):  # else presumed delivered
                deadlines[e.request_id] = float(e.departure_s) + stored.request.max_ride_time_s
            updates.append(
                StatusUpdate(e.request_id, RequestStatus.PICKED_UP, float(e.time_s), vid)
            )
        else:
            stored = requests[e.request_id]
            if stored.status is RequestStatus.ASSIGNED and e.request_id not in confirmed:
                raise Conflict(
                    f"{field}.request_id={e.request_id}: request {e.request_id}'s pick-up was "
                    "not reported; report it first"
                )
            if e.request_id not in deadlines:
                if _served_by(stored, vid, RequestStatus.DELIVERED):
                    continue  # reported before
                picked = e.request_id in confirmed or _served_by(
                    stored, vid, RequestStatus.PICKED_UP
                )
                if picked and not _has_stop(
                    schedule, e.request_id, StopKind.DROPOFF
                ):  # live mode: the dispatcher presumed the drop-off; confirmed now
                    updates.append(
                        StatusUpdate(e.request_id, RequestStatus.DELIVERED, float(e.time_s), vid)
                    )
                    continue
                raise Conflict(
                    f"{field}.request_id={e.request_id}: request {e.request_id} is not on board "
                    f"vehicle {vid} (it is {stored.status.value})"
                )
            schedule = _without(schedule, e.request_id, StopKind.DROPOFF, field, vid)
            del deadlines[e.request_id]
            updates.append(
                StatusUpdate(e.request_id, RequestStatus.DELIVERED, float(e.time_s), vid)
            )
    onboard = tuple(sorted(deadlines))
    new_plan = replace(
        plan,
        node=node,
        time_s=time_s,
        onboard=onboard,
        ride_deadline_s={rid: deadlines[rid] for rid in onboard},
        schedule=schedule,
    )
    return replace(record, plan=new_plan, repositioning=repositioning), updates


def _served_by(record: RequestRecord, vid: int, status: RequestStatus) -> bool:
    """Has `record` reached `status` (or beyond) with vehicle `vid`?"""
    if record.vehicle_id != vid:
        return False
    if status is RequestStatus.PICKED_UP:
        return record.status in (RequestStatus.PICKED_UP, RequestStatus.DELIVERED)
    return record.status is RequestStatus.DELIVERED


def _has_stop(schedule: Schedule, rid: RequestId, kind: StopKind) -> bool:
    return any(s.request_id == rid and s.kind is kind for s in schedule)


def _without(
    schedule: Schedule, rid: RequestId, kind: StopKind, field: str, vid: int, *, live: bool = False
) -> Schedule:
    """`schedule` without the stop; with `live`, also a schedule whose pick-up the dispatcher
    presumed done and whose drop-off it presumed too (nothing to remove then)."""
    for i, stop in enumerate(schedule):
        if stop.request_id == rid and stop.kind is kind:
            return schedule[:i] + schedule[i + 1 :]
    if live and not _has_stop(schedule, rid, StopKind.DROPOFF):
        return schedule
    raise Conflict(
        f"{field}.request_id={rid}: vehicle {vid}'s schedule has no {kind.value} stop of "
        f"request {rid}"
    )
