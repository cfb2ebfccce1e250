"""Live mode: a vehicle's plan advanced to the batch time along its schedule (pure).

In replay mode the world reports every position, pick-up and drop-off before a batch, so a stored
plan is current. In live mode a client may report late or never, so before every batch the
dispatcher presumes that each vehicle follows its schedule (docs/SERVICES.md, "Live mode"):

  expired    every assigned request whose latest pick-up is before the batch time and whose
             pick-up nobody confirmed becomes `no_show`; its stops leave the schedule
  passed     the leading stops whose planned arrival is at or before the batch time are presumed
             served: a pick-up puts its request on board (ride deadline: the planned departure +
             max ride time; the status stays `assigned` until confirmed), a drop-off takes it off
             (the status stays `picked_up` until confirmed)
  position   after the last stop passed (or from the last report) the vehicle is presumed to be
             on the fastest path to its next stop: its planning position is the first node of
             that path it reaches at or after the batch time, as `World.plans()` says of a
             driving vehicle; a repositioning leg is followed the same way, and ends at its target
  late       if the rest of the schedule breaks a deadline from there (a late position report),
             its requests not on board leave it and go back to the batch as new ones (assigned
             again, or rejected); an on-board drop-off keeps its place, its deadline moved to the
             planned arrival (it cannot be made later than that by a new insertion)

The stored plan becomes the advanced one (the presumed position is the vehicle's planning
position); request statuses keep only what was confirmed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

from services.domain import Request, Schedule, StopKind, VehiclePlan
from services.ids import NodeId, RequestId
from services.schedules import TIME_EPS_S, Timing, check, stop_times
from services.state.records import RequestRecord, RequestStatus, VehicleRecord

PathFn = Callable[[NodeId, NodeId], Sequence[NodeId]]
"""`network.path(a, b)`: the nodes of the fastest path, both ends included."""


@dataclass(frozen=True, slots=True)
class Advanced:
    record: VehicleRecord
    """The vehicle as presumed at the batch time (same revision as read)."""
    returned: tuple[RequestId, ...] = ()
    """Requests taken off a late schedule: they go back to the batch as new ones."""


def expired(records: Sequence[RequestRecord], now_s: float) -> list[RequestId]:
    """The assigned requests (pick-up not confirmed) whose latest pick-up is before `now_s`."""
    return sorted(
        r.id
        for r in records
        if r.status is RequestStatus.ASSIGNED and r.request.latest_pickup_s < now_s
    )


def advance(
    record: VehicleRecord,
    requests: Mapping[RequestId, Request],
    *,
    expired_ids: frozenset[RequestId],
    timing: Timing,
    path: PathFn,
    now_s: float,
) -> Advanced:
    """`record` presumed at `now_s` (module docstring); `requests` holds every request it holds."""
    plan = _without_requests(record.plan, expired_ids)
    schedule = plan.schedule
    deadlines = dict(plan.ride_deadline_s)
    node, time_s = plan.node, plan.time_s
    passed = 0
    if schedule:
        times = stop_times(plan, schedule, requests, timing)
        for stop, st in zip(schedule, times, strict=True):
            if st.arrival_s > now_s:
                break
            passed += 1
            rid = stop.request_id
            if stop.kind is StopKind.PICKUP:
                deadlines[rid] = st.departure_s + requests[rid].max_ride_time_s
            else:
                deadlines.pop(rid, None)
            node, time_s = stop.node, st.departure_s
        schedule = schedule[passed:]
    repositioning = record.repositioning
    if schedule:
        node, time_s = _on_the_way(node, time_s, schedule[0].node, now_s, timing, path)
    elif repositioning is not None and not deadlines:
        target, arrival_s = repositioning
        leave_s = arrival_s - timing.tt(int(node), int(target))
        if arrival_s <= now_s:
            node, time_s, repositioning = target, arrival_s, None
        else:
            node, time_s = _on_the_way(node, max(leave_s, time_s), target, now_s, timing, path)
    onboard = tuple(sorted(deadlines))
    new_plan = replace(
        plan,
        node=node,
        time_s=time_s,
        onboard=onboard,
        ride_deadline_s={rid: deadlines[rid] for rid in onboard},
        schedule=schedule,
    )
    new_plan, returned = _replanned_if_late(new_plan, requests, timing)
    new = replace(record, plan=new_plan, repositioning=repositioning)
    return Advanced(new if new != record else record, returned)


def _without_requests(plan: VehiclePlan, ids: frozenset[RequestId]) -> VehiclePlan:
    if not ids or not (
        ids.intersection(plan.onboard) or any(s.request_id in ids for s in plan.schedule)
    ):
        return plan
    onboard = tuple(rid for rid in plan.onboard if rid not in ids)
    return replace(
        plan,
        onboard=onboard,
        ride_deadline_s={rid: plan.ride_deadline_s[rid] for rid in onboard},
        schedule=tuple(s for s in plan.schedule if s.request_id not in ids),
    )


def _on_the_way(
    node: NodeId, leave_s: float, to: NodeId, now_s: float, timing: Timing, path: PathFn
) -> tuple[NodeId, float]:
    """Where a vehicle that left `node` at `leave_s` for `to` is planned from at `now_s`: the
    first node of the fastest path it reaches at or after `now_s` (`node` if it has not left)."""
    if leave_s >= now_s or node == to:
        return node, leave_s
    for n in path(node, to)[1:]:
        at_s = leave_s + timing.tt(int(node), int(n))
        if at_s >= now_s:
            return n, at_s
    return to, leave_s + timing.tt(int(node), int(to))  # not reached: arrival after now_s


def _replanned_if_late(
    plan: VehiclePlan, requests: Mapping[RequestId, Request], timing: Timing
) -> tuple[VehiclePlan, tuple[RequestId, ...]]:
    """`plan` and no request returned if its schedule is feasible; else (module docstring) the
    on-board drop-offs alone, deadlines moved to their planned arrivals, and the rest returned."""
    if not plan.schedule or check(plan, plan.schedule, requests, timing) is None:
        return plan, ()
    onboard = set(plan.onboard)
    kept: Schedule = tuple(s for s in plan.schedule if s.request_id in onboard)
    returned = tuple(sorted({s.request_id for s in plan.schedule if s.request_id not in onboard}))
    deadlines = dict(plan.ride_deadline_s)
    for stop, st in zip(kept, stop_times(plan, kept, requests, timing), strict=True):
        if st.arrival_s > deadlines[stop.request_id] + TIME_EPS_S:
            deadlines[stop.request_id] = st.arrival_s
    return replace(plan, ride_deadline_s=deadlines, schedule=kept), returned


__all__ = ["Advanced", "PathFn", "advance", "expired"]
