"""Schedules: timing, feasibility, the objective of eq. 5 and best insertion of a request.

A schedule is driven from a vehicle's planning position (`VehiclePlan.node` at
`VehiclePlan.time_s`). At each stop the vehicle arrives, starts service (a pick-up waits for its
request time), and leaves `boarding_s` later; consecutive stops at the same node are served
together (one boarding). Feasibility (paper §4.1):
  1. a request's drop-off comes after its pick-up;
  2. a pick-up starts by `latest_pickup_s`; a drop-off arrives by the pick-up's departure plus
     `max_ride_time_s` (on-board requests: by `VehiclePlan.ride_deadline_s`);
  3. never more than `capacity_seats` on board.
Objective (eq. 5, minimised): schedule duration (last departure − start time) − π · |requests|.

All timing goes through the same float operations in `stop_times` and `best_insertion`, so the
world (which drives `stop_times`) and the planner agree to the last bit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from services.domain import Request, Schedule, Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId

TIME_EPS_S = 1e-3
"""Tolerance on deadlines: float32 travel times do not add up exactly along a path."""


@dataclass(frozen=True, slots=True)
class Timing:
    """Travel-time table access and the stop-service parameters."""

    tt_flat: memoryview | list[float]
    node_count: int
    boarding_s: float

    def tt(self, a: int, b: int) -> float:
        return self.tt_flat[a * self.node_count + b]


@dataclass(frozen=True, slots=True)
class StopTime:
    arrival_s: float
    begin_s: float
    departure_s: float


@dataclass(frozen=True, slots=True)
class Insertion:
    schedule: Schedule
    end_s: float
    """Departure from the last stop: when the vehicle is free again."""


def pickup_stop(request: Request) -> Stop:
    return Stop(request.origin, request.id, StopKind.PICKUP)


def dropoff_stop(request: Request) -> Stop:
    return Stop(request.destination, request.id, StopKind.DROPOFF)


def objective_s(*, duration_s: float, served: int, reward_s: float) -> float:
    """Eq. 5: system time minus the assignment reward per served request."""
    return duration_s - reward_s * served


def _step(
    node: int,
    t: float,
    arrival: float,
    begin: float,
    at_stop: bool,
    stop_node: int,
    rq_time: float | None,
    timing: Timing,
) -> tuple[float, float, float]:
    """Serve one stop after leaving `node` at `t`: (arrival, begin, departure) at the stop.

    `rq_time` is the request time for a pick-up (service waits for it), None for a drop-off.
    With `at_stop` (the vehicle is at a stop, not at its start position) and the same node, the
    stop is served together with the previous one: same arrival, no extra boarding.
    """
    if at_stop and stop_node == node:
        if rq_time is not None and begin < rq_time:
            return arrival, rq_time, rq_time + timing.boarding_s
        return arrival, begin, t
    arrival = t + timing.tt_flat[node * timing.node_count + stop_node]
    begin = arrival if rq_time is None or arrival >= rq_time else rq_time
    return arrival, begin, begin + timing.boarding_s


def stop_times(
    vehicle: VehiclePlan,
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    timing: Timing,
) -> list[StopTime]:
    """Arrival, service begin and departure at every stop (no feasibility check)."""
    out: list[StopTime] = []
    node = int(vehicle.node)
    t = arrival = begin = vehicle.time_s
    at_stop = False
    for stop in schedule:
        rq_time = requests[stop.request_id].time_s if stop.kind is StopKind.PICKUP else None
        arrival, begin, t = _step(node, t, arrival, begin, at_stop, stop.node, rq_time, timing)
        node = stop.node
        at_stop = True
        out.append(StopTime(arrival, begin, t))
    return out


def check(
    vehicle: VehiclePlan,
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    timing: Timing,
) -> str | None:
    """None if the schedule is feasible, else a sentence saying which rule it breaks."""
    times = stop_times(vehicle, schedule, requests, timing)
    load = len(vehicle.onboard)
    picked: dict[RequestId, float] = {}
    dropped: set[RequestId] = set()
    onboard = set(vehicle.onboard)
    for stop, st in zip(schedule, times, strict=True):
        rid = stop.request_id
        if stop.kind is StopKind.PICKUP:
            if rid in picked or rid in onboard:
                return f"request {rid} is picked up twice"
            if st.begin_s > requests[rid].latest_pickup_s + TIME_EPS_S:
                return f"request {rid} picked up at {st.begin_s:.1f} s, after its latest pick-up"
            picked[rid] = st.departure_s
            load += 1
            if load > vehicle.capacity_seats:
                return f"capacity {vehicle.capacity_seats} exceeded at pick-up of request {rid}"
        else:
            if rid in dropped:
                return f"request {rid} is dropped off twice"
            if rid in picked:
                deadline = picked[rid] + requests[rid].max_ride_time_s
            elif rid in onboard:
                deadline = vehicle.ride_deadline_s[rid]
            else:
                return f"request {rid} is dropped off before it is picked up"
            if st.arrival_s > deadline + TIME_EPS_S:
                return f"request {rid} dropped off at {st.arrival_s:.1f} s, after its max ride time"
            dropped.add(rid)
            load -= 1
    missing = sorted((set(picked) | onboard) - dropped)
    if missing:
        return f"requests {missing} are never dropped off"
    return None


def end_time_s(
    vehicle: VehiclePlan,
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    timing: Timing,
) -> float:
    """When the vehicle is free after the schedule (its planning time if the schedule is empty)."""
    if not schedule:
        return vehicle.time_s
    return stop_times(vehicle, schedule, requests, timing)[-1].departure_s


class _Walk:
    """Mutable state of a vehicle walking a schedule, for the insertion search."""

    __slots__ = ("node", "t", "arrival", "begin", "at_stop", "load", "dep")

    def __init__(self, node: int, t: float, load: int) -> None:
        self.node = node
        self.t = t
        self.arrival = t
        self.begin = t
        self.at_stop = False
        self.load = load
        self.dep: dict[RequestId, float] = {}

    def copy(self) -> _Walk:
        w = _Walk.__new__(_Walk)
        w.node, w.t, w.arrival, w.begin = self.node, self.t, self.arrival, self.begin
        w.at_stop, w.load, w.dep = self.at_stop, self.load, dict(self.dep)
        return w

    def serve(
        self,
        stop: Stop,
        request: Request,
        vehicle: VehiclePlan,
        cap: int,
        timing: Timing,
    ) -> bool:
        """Serve `stop`; False if that breaks a time window or the capacity."""
        rid = stop.request_id
        is_pickup = stop.kind is StopKind.PICKUP
        self.arrival, self.begin, self.t = _step(
            self.node,
            self.t,
            self.arrival,
            self.begin,
            self.at_stop,
            stop.node,
            request.time_s if is_pickup else None,
            timing,
        )
        self.node = stop.node
        self.at_stop = True
        if is_pickup:
            if self.begin > request.latest_pickup_s + TIME_EPS_S:
                return False
            self.load += 1
            self.dep[rid] = self.t
            return self.load <= cap
        pick = self.dep.get(rid)
        deadline = vehicle.ride_deadline_s[rid] if pick is None else pick + request.max_ride_time_s
        self.load -= 1
        return self.arrival <= deadline + TIME_EPS_S


def best_insertion(
    vehicle: VehiclePlan,
    schedule: Schedule,
    request: Request,
    requests: Mapping[RequestId, Request],
    timing: Timing,
) -> Insertion | None:
    """The feasible insertion of `request` into the feasible `schedule` that ends earliest.

    Every (pick-up position i, drop-off position j >= i) pair is tried; ties go to the earliest
    positions. `requests` must hold every request of the schedule (the new one need not be in it).
    """
    cap = vehicle.capacity_seats
    m = len(schedule)
    orig = stop_times(vehicle, schedule, requests, timing)
    pickup, dropoff = pickup_stop(request), dropoff_stop(request)
    stop_requests = [requests[s.request_id] for s in schedule]
    best_end = float("inf")
    best: tuple[int, int] | None = None
    prefix = _Walk(int(vehicle.node), vehicle.time_s, len(vehicle.onboard))
    for i in range(m + 1):
        if i > 0:  # advance the prefix over original stop i-1 (feasible by assumption)
            prefix.serve(schedule[i - 1], stop_requests[i - 1], vehicle, cap, timing)
        if prefix.load >= cap:
            continue
        walk = prefix.copy()
        if not walk.serve(pickup, request, vehicle, cap, timing):
            if walk.begin > request.latest_pickup_s + TIME_EPS_S:
                break  # later positions reach the origin no earlier (triangle inequality)
            continue
        for j in range(i, m + 1):
            trial = walk.copy()
            if not trial.serve(dropoff, request, vehicle, cap, timing):
                break  # a later drop-off arrives no earlier
            if trial.t < best_end:
                end = _finish(trial, schedule, j, stop_requests, orig, vehicle, cap, timing)
                if end is not None and end < best_end:
                    best_end, best = end, (i, j)
            if j == m or not walk.serve(schedule[j], stop_requests[j], vehicle, cap, timing):
                break
    if best is None:
        return None
    i, j = best
    new = schedule[:i] + (pickup,) + schedule[i:j] + (dropoff,) + schedule[j:]
    return Insertion(new, best_end)


def _finish(
    walk: _Walk,
    schedule: Schedule,
    j: int,
    stop_requests: list[Request],
    orig: list[StopTime],
    vehicle: VehiclePlan,
    cap: int,
    timing: Timing,
) -> float | None:
    """Serve the original stops j.. after the new drop-off: end time, or None if infeasible.

    Stops early once the vehicle is back on its original timing: from there on the original,
    feasible schedule is unchanged (pick-ups served later only loosen ride-time deadlines).
    """
    for k in range(j, len(schedule)):
        if not walk.serve(schedule[k], stop_requests[k], vehicle, cap, timing):
            return None
        if walk.t == orig[k].departure_s and walk.begin == orig[k].begin_s:
            return orig[-1].departure_s
    return walk.t


__all__ = [
    "Insertion",
    "NodeId",
    "StopTime",
    "TIME_EPS_S",
    "Timing",
    "best_insertion",
    "check",
    "dropoff_stop",
    "end_time_s",
    "objective_s",
    "pickup_stop",
    "stop_times",
]
