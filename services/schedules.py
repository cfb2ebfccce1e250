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

All timing goes through the one compiled implementation in `services.schedule_kernel` (on a
schedule's `ScheduleArrays`), for `stop_times` and `best_insertion` alike, so the world (which
drives `stop_times`) and the planner agree to the last bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.domain import Request, Schedule, ServiceParams, Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId
from services.objective import SYSTEM_TIME_OBJECTIVE, Objective
from services.schedule_arrays import ScheduleArrays
from services.schedule_kernel import TIME_EPS_S


@dataclass(frozen=True, slots=True)
class Timing:
    """Travel-time table access, the stop-service parameters and the schedule objective."""

    tt_flat: memoryview | list[float]
    node_count: int
    boarding_s: float
    rows: Any = field(default=None, repr=False, compare=False)
    """On-demand routing: the network's `RowCache`; rows must be `need`ed before they are read."""
    dist_flat: memoryview | list[float] | None = None
    """Distances (metres, same layout): needed by the distance-and-user-times objective only."""
    objective: Objective = SYSTEM_TIME_OBJECTIVE
    """How schedules are rated (`services.objective`): eq. 5 unless told otherwise."""
    tt_array: np.ndarray = field(init=False, repr=False, compare=False)
    """`tt_flat` as a numpy array (shared, not copied, for the memoryview): the kernels' input."""
    dist_array: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tt_array", np.asarray(self.tt_flat))
        if self.dist_flat is None and not self.objective.is_system_time:
            raise ValueError(f"objective {self.objective.name}: Timing needs dist_flat")
        dist = np.zeros(0, dtype=np.float32) if self.dist_flat is None else self.dist_flat
        object.__setattr__(self, "dist_array", np.asarray(dist))

    def need(self, nodes: Any) -> None:
        """Make the rows of `nodes` readable (on-demand routing; no-op with dense tables)."""
        if self.rows is not None:
            self.rows.ensure(nodes)

    def tt(self, a: int, b: int) -> float:
        if self.rows is not None:
            self.rows.ensure_one(int(a))
        return self.tt_flat[a * self.node_count + b]


def timing_for(network: Any, params: ServiceParams) -> Timing:
    """The `Timing` of a RoadNetwork (its tables) under `params` (boarding, objective)."""
    return Timing(
        tt_flat=network.tt_flat,
        node_count=network.node_count,
        boarding_s=params.boarding_s,
        dist_flat=network.dist_flat,
        objective=objective_of(params),
        rows=network.rows,
    )


def objective_of(params: ServiceParams) -> Objective:
    return Objective.named(
        params.objective,
        value_of_time_ct_per_s=params.value_of_time_ct_per_s,
        distance_cost_ct_per_m=params.distance_cost_ct_per_m,
    )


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
    cost: float = math.nan
    """The objective's value of the schedule (`schedule_value`; eq. 5: its duration)."""


def pickup_stop(request: Request) -> Stop:
    return Stop(request.origin, request.id, StopKind.PICKUP)


def dropoff_stop(request: Request) -> Stop:
    return Stop(request.destination, request.id, StopKind.DROPOFF)


def objective_s(*, duration_s: float, served: int, reward_s: float) -> float:
    """Eq. 5: system time minus the assignment reward per served request."""
    return duration_s - reward_s * served


def stop_times(
    vehicle: VehiclePlan,
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    timing: Timing,
) -> list[StopTime]:
    """Arrival, service begin and departure at every stop (no feasibility check)."""
    if not schedule:
        return []
    arrays = ScheduleArrays.of_stops(schedule, requests)
    out = arrays.times(vehicle, timing)
    return [StopTime(*st) for st in zip(*out.tolist(), strict=True)]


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
    return float(ScheduleArrays.of_stops(schedule, requests).times(vehicle, timing)[2, -1])


def best_insertion(
    vehicle: VehiclePlan,
    schedule: Schedule,
    request: Request,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    *,
    arrays: ScheduleArrays | None = None,
) -> Insertion | None:
    """The feasible insertion of `request` into the feasible `schedule` that ends earliest.

    Every (pick-up position i, drop-off position j >= i) pair is tried; ties go to the earliest
    positions. `requests` must hold every request of the schedule (the new one need not be in it).
    `arrays`: the schedule's `ScheduleArrays` for this vehicle, if the caller keeps them.
    """
    if arrays is None:
        arrays = ScheduleArrays.of(vehicle, schedule, requests)
    found = arrays.best_insertion(vehicle, request, timing)
    if found is None:
        return None
    i, j, end_s, cost = found
    return Insertion(inserted(schedule, request, i, j), end_s, cost)


def schedule_value(
    vehicle: VehiclePlan,
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    *,
    arrays: ScheduleArrays | None = None,
) -> float:
    """The objective's value of `schedule` (eq. 5: its duration), without the reward."""
    if arrays is None:
        arrays = ScheduleArrays.of(vehicle, schedule, requests)
    return arrays.value(vehicle, timing)


def rank_key(
    vehicle: VehiclePlan,
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    end_s: float,
) -> float:
    """What ranks one vehicle's schedules, least first: the end time under eq. 5 (the same order
    as its duration), the objective's value otherwise."""
    if timing.objective.is_system_time:
        return end_s
    return schedule_value(vehicle, schedule, requests, timing)


def bundle_value(
    vehicle: VehiclePlan,
    schedule: Schedule,
    end_s: float,
    served: int,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    assignment_reward_s: float,
) -> float:
    """A bundle's objective: the schedule's value minus the assignment reward per request."""
    objective = timing.objective
    reward = objective.reward_per_request(assignment_reward_s)
    if objective.is_system_time:
        return objective_s(duration_s=end_s - vehicle.time_s, served=served, reward_s=reward)
    return schedule_value(vehicle, schedule, requests, timing) - reward * served


def inserted(schedule: Schedule, request: Request, i: int, j: int) -> Schedule:
    """`schedule` with the pick-up of `request` before stop i and its drop-off before stop j."""
    new = schedule[:i] + (pickup_stop(request),) + schedule[i:j] + (dropoff_stop(request),)
    return new + schedule[j:]


__all__ = [
    "Insertion",
    "ScheduleArrays",
    "NodeId",
    "StopTime",
    "TIME_EPS_S",
    "Timing",
    "best_insertion",
    "bundle_value",
    "check",
    "dropoff_stop",
    "end_time_s",
    "inserted",
    "objective_s",
    "pickup_stop",
    "rank_key",
    "schedule_value",
    "stop_times",
    "timing_for",
]
