"""What the world reports of a vehicle, and the `VehicleRecord` it leaves (a pure function).

The dispatcher keeps each vehicle's `VehiclePlan` as `World.plans()` gives it (docs/SERVICES.md):
the planning position from `position` reports; on-board requests with their ride deadline
(pick-up departure + max ride time, the float operation `SimVehicle` does); the schedule minus
the stops reported served; a repositioning end leaves the vehicle resting at the end's node and
time (unless the record already knows a later position). Every report is safe to repeat: a
pick-up or drop-off already applied, or a repositioning end of a vehicle no longer repositioning
that rests where that end left it or has been heard of since, changes nothing.

What the stored state contradicts is refused (`Conflict`, naming vehicle, request and times): a
pick-up of a request the vehicle was not given or before the request was made, a drop-off of a
request not on board or before its pick-up, a repositioning end of a vehicle that is not
repositioning, and events that go back in time (a pick-up, drop-off or repositioning end before
an earlier one of the same report). `check_times` keeps every time within the run's day.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

from dispatcher.service.errors import BadInput, Conflict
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

AFTER_END_S = 86400.0
"""Events may come this long after the slice's end (the world drains its last trips)."""


def check_times(event: VehicleEvent, field: str, start_s: float, end_s: float) -> None:
    """`BadInput` naming the field unless the event's times lie in the run's day, [start_s,
    end_s + AFTER_END_S], and a pick-up departs at or after it began."""
    times = [("time_s", float(event.time_s))]
    if isinstance(event, PickupReport):
        times.append(("departure_s", float(event.departure_s)))
    for name, t in times:
        if not start_s <= t <= end_s + AFTER_END_S:
            raise BadInput(
                f"{field}.{name}={t!r}: outside the run's day [{start_s!r}, "
                f"{end_s + AFTER_END_S!r}] (the slice start to a day after its end)"
            )
    if isinstance(event, PickupReport) and event.departure_s < event.time_s:
        raise BadInput(
            f"{field}.departure_s={event.departure_s!r}: before the pick-up's time_s "
            f"{event.time_s!r}"
        )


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
    picked_s: dict[RequestId, float] = {}
    last: tuple[str, float] | None = None
    """The last event of this report that happened (pick-up, drop-off, repositioning end)."""
    for j, e in enumerate(events):
        field = f"{where}events[{j}]"
        if isinstance(e, PositionReport):
            node, time_s = e.node, float(e.time_s)
            continue
        if isinstance(e, RepositioningEndReport):
            last = _in_order(last, f"{field}.time_s", float(e.time_s), vid)
            if repositioning is not None:
                repositioning = None
                node, time_s = _rest_after(e, node, time_s)
            else:
                _check_ended_before(e, node, time_s, field, vid)
        elif isinstance(e, PickupReport):
            stored = requests[e.request_id]
            # first: a pick-up before its request was made is wrong, repeated or not
            _not_before(e.time_s, stored.request.time_s, field, vid, e.request_id, "pick up")
            if e.request_id in confirmed or _served_by(stored, vid, RequestStatus.PICKED_UP):
                continue  # reported before
            last = _in_order(last, f"{field}.time_s", float(e.time_s), vid)
            picked_s[e.request_id] = float(e.time_s)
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
            picked_at = picked_s.get(e.request_id, stored.entered_s(RequestStatus.PICKED_UP))
            _not_before(e.time_s, picked_at, field, vid, e.request_id, "drop off")
            last = _in_order(last, f"{field}.time_s", float(e.time_s), vid)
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


def _rest_after(e: RepositioningEndReport, node: NodeId, time_s: float) -> tuple[NodeId, float]:
    """The planning position after the leg's end: where it ended, unless a later one is known."""
    return (e.node, float(e.time_s)) if float(e.time_s) >= time_s else (node, time_s)


def _check_ended_before(
    e: RepositioningEndReport, node: NodeId, time_s: float, field: str, vid: int
) -> None:
    """An end of a vehicle no longer repositioning: a repeat (it rests where that end left it, or
    was heard of later), else `Conflict`."""
    if e.node == node or float(e.time_s) <= time_s:
        return
    raise Conflict(
        f"{field}: vehicle {vid} is not repositioning (repositioning_ended at "
        f"time_s={e.time_s!r}, elsewhere than where it rests since {time_s!r})"
    )


def _not_before(
    t: float, first_s: float | None, field: str, vid: int, rid: int, action: str
) -> None:
    """`Conflict` if a pick-up (`action` "pick up") at `t` comes before its request was made,
    or a drop-off ("drop off") before its pick-up, at `first_s`."""
    if first_s is not None and t < first_s:
        before = (
            f"it was made ({first_s!r})" if action == "pick up" else f"its pick-up at {first_s!r}"
        )
        raise Conflict(
            f"{field}.time_s={t!r}: vehicle {vid} cannot {action} request {rid} before {before}"
        )


def _in_order(last: tuple[str, float] | None, field: str, t: float, vid: int) -> tuple[str, float]:
    """`(field, t)` if `t` is not before the report's `last` event, else `Conflict`."""
    if last is not None and t < last[1]:
        raise Conflict(
            f"{field}={t!r}: vehicle {vid}'s events go back in time ({last[0]}={last[1]!r} "
            "came first)"
        )
    return field, t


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
