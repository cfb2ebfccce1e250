"""The repositioner's `FleetSnapshot` read from a fleet store, as `World.snapshot` would give it.

The embedded loop takes its snapshot from the world right after the tick's batch applied its new
schedules. The store holds the same state in a different form, and this module turns one into the
other:

- vehicles: the stored `VehiclePlan`s (the dispatcher keeps them as `World.plans()` gives them).
  One difference is made up for here: a vehicle at its planning node at exactly the tick time whose
  new schedule starts with stops at that node has already begun them in the world (`advance(now)`
  inside `apply_schedules`), before the client reports it. `settled_plan` begins those stops;
- idle: no stops, nobody on board, no repositioning leg (`SimVehicle.is_idle`);
- repositioning legs: the stored (target, arrival), for vehicles with no stops;
- requests: every request on board or in a schedule (`World.active_requests`);
- rejected since the last tick: requests that entered `rejected` in (previous tick, this tick];
- recent requests: request time in [now - max(interval, 1 h), now), whatever their status
  (`repositioner.base.recent_since_s`).

The reads are several calls, not one transaction: in lockstep nothing writes while the
dispatcher waits for the tick's acknowledgement, so they all see the same state.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from repositioner.base import FleetSnapshot, recent_since_s
from services.domain import Request, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import Timing, stop_times
from services.state.protocol import FleetStore
from services.state.records import RequestRecord, RequestStatus, VehicleRecord


def settled_plan(
    plan: VehiclePlan, now_s: float, requests: Mapping[RequestId, Request], timing: Timing
) -> VehiclePlan:
    """`plan` after the stops that begin at `now_s` have begun, as `SimVehicle.advance` does.

    Only a vehicle at its node at `now_s` (planning time not later) can begin a stop now, and only
    the leading stops at that node: any other stop needs a drive first, which takes time.
    """
    schedule = plan.schedule
    if not schedule or plan.time_s > now_s or schedule[0].node != plan.node:
        return plan
    times = stop_times(plan, schedule, requests, timing)
    begun = 0
    for stop, st in zip(schedule, times, strict=True):
        if stop.node != plan.node or st.begin_s > now_s:
            break
        begun += 1
    if begun == 0:
        return plan
    deadlines = dict(plan.ride_deadline_s)
    for stop, st in zip(schedule[:begun], times, strict=False):
        if stop.kind is StopKind.PICKUP:
            deadlines[stop.request_id] = st.departure_s + requests[stop.request_id].max_ride_time_s
        else:
            deadlines.pop(stop.request_id, None)
    onboard = tuple(sorted(deadlines))
    return replace(
        plan,
        time_s=times[begun - 1].departure_s,
        onboard=onboard,
        ride_deadline_s={rid: deadlines[rid] for rid in onboard},
        schedule=schedule[begun:],
    )


def snapshot_from_store(
    store: FleetStore,
    *,
    now_s: float,
    previous_tick_s: float,
    interval_s: float,
    timing: Timing,
) -> FleetSnapshot:
    """What the repositioning algorithm sees at tick time `now_s` (see the module docstring)."""
    records = store.vehicles()
    by_status = {status: store.requests(status) for status in RequestStatus}  # one read each
    table = {
        r.id: r.request
        for status in (RequestStatus.ASSIGNED, RequestStatus.PICKED_UP)
        for r in by_status[status]
    }
    plans: list[VehiclePlan] = []
    idle: list[VehicleId] = []
    legs: dict[VehicleId, tuple[NodeId, float]] = {}
    for record in records:
        at_now = record.plan.at(now_s)  # a vehicle at rest is free at the tick time
        plan = settled_plan(at_now, now_s, _with_missing(store, record, table), timing)
        plans.append(plan)
        if plan.schedule or plan.onboard:
            continue  # a new schedule ends a repositioning leg (World.apply_schedules)
        if record.repositioning is None:
            idle.append(plan.id)
        else:
            legs[plan.id] = record.repositioning
    active = sorted(
        {rid for p in plans for rid in (*p.onboard, *(s.request_id for s in p.schedule))}
    )
    rejected = [
        r.request
        for r in by_status[RequestStatus.REJECTED]
        if _rejected_between(r, previous_tick_s, now_s)
    ]
    since_s = recent_since_s(now_s, interval_s)  # the embedded loop's own arithmetic
    recent = [
        r.request
        for records_in in by_status.values()
        for r in records_in
        if since_s <= r.request.time_s < now_s
    ]
    return FleetSnapshot(
        now_s=now_s,
        vehicles=plans,
        idle=tuple(idle),
        repositioning_until=legs,
        requests={rid: table[rid] for rid in active},
        rejected_since_last=_by_id(rejected),
        recent_requests=_by_id(recent),
    )


def _with_missing(
    store: FleetStore, record: VehicleRecord, table: dict[RequestId, Request]
) -> dict[RequestId, Request]:
    """`table`, plus any request the vehicle holds that it lacks (read one by one; rare)."""
    for rid in (*record.plan.onboard, *(stop.request_id for stop in record.plan.schedule)):
        if rid not in table:
            table[rid] = store.get_request(rid).request
    return table


def _rejected_between(record: RequestRecord, after_s: float, until_s: float) -> bool:
    at_s = record.entered_s(RequestStatus.REJECTED)
    return at_s is not None and after_s < at_s <= until_s


def _by_id(requests: list[Request]) -> tuple[Request, ...]:
    return tuple(sorted(requests, key=lambda r: r.id))
