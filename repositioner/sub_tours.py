"""Sub-tours of a hypothetical vehicle's schedule (paper §4.3, ALGORITHMS.md "Inputs").

Cut rule: the paper's zero-occupancy cut (not FleetPy's "remove the first pick-up's requests"). The
schedule is cut after every stop at which the vehicle would be empty; sub-tour k is the suffix that
starts after the k-th such point (k = 0 is the whole schedule; the last stop is not a cut).

Per sub-tour, driven from the centroid of its start zone o (the zone of its first pick-up):
  - latest start τ: the latest time a vehicle can leave that centroid and keep every time window.
    Every stop time is max(x + D_i, C_i) in the start time x (max-plus: waits for request times
    give the constants), so a pick-up's window holds up to x = L_i − D_i, where D_i is its begin
    time on a no-wait pass from x = 0; ride-time windows only loosen as x grows (a later start
    absorbs waiting). Hence τ = min_i (L_i − D_i), and the sub-tour is kept only if `check`
    accepts it from τ (otherwise no start time works). A vehicle that is there earlier waits.
  - value ρ = eq. 5 objective of the sub-tour started at τ: (end − τ) − π · requests (≤ 0).
  - end zone e / end bin b: zone of the last stop; bin of the end time started at τ (the latest
    possible end, so availability is never counted too early).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from services.domain import Request, Schedule, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedule_kernel import F_LATEST, F_MAX_RIDE, F_RQ_TIME, PICKUP
from services.schedules import TIME_EPS_S, ScheduleArrays, Timing, objective_s


@dataclass(frozen=True, slots=True)
class SubTour:
    vehicle: int
    """u: index of the hypothetical vehicle in its sample."""
    k: int
    """Cut index: 0 is the whole schedule, k the suffix after the k-th zero-occupancy point."""
    start_zone: int
    latest_start_s: float
    value_s: float
    end_zone: int
    end_bin: int
    """Bin (0 = the one starting now) during which the sub-tour leaves its vehicle idle."""
    served: int
    """Requests in the sub-tour."""


def cut_points(schedule: Schedule) -> list[int]:
    """Start index of every sub-tour: 0, then one past every stop that leaves the vehicle empty."""
    starts = [0]
    load = 0
    for i, stop in enumerate(schedule[:-1]):
        load += 1 if stop.kind is StopKind.PICKUP else -1
        if load == 0:
            starts.append(i + 1)
    return starts


def sub_tours(
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    *,
    vehicle: int,
    timing: Timing,
    zone_of_node: np.ndarray,
    centroids: np.ndarray,
    now_s: float,
    bin_s: float,
    capacity_seats: int,
    reward_s: float,
) -> list[SubTour]:
    """Every sub-tour of a hypothetical vehicle's (empty-started) schedule that can be driven."""
    out = []
    for k, start in enumerate(cut_points(schedule)):
        suffix = schedule[start:]
        zone = int(zone_of_node[suffix[0].node])
        timed = latest_start(suffix, requests, NodeId(int(centroids[zone])), timing, capacity_seats)
        if timed is None:
            continue
        tau, end_s = timed
        served = sum(1 for s in suffix if s.kind is StopKind.PICKUP)
        out.append(
            SubTour(
                vehicle=vehicle,
                k=k,
                start_zone=zone,
                latest_start_s=tau,
                value_s=objective_s(duration_s=end_s - tau, served=served, reward_s=reward_s),
                end_zone=int(zone_of_node[suffix[-1].node]),
                end_bin=math.floor((end_s - now_s) / bin_s),
                served=served,
            )
        )
    return out


def latest_start(
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    node: NodeId,
    timing: Timing,
    capacity_seats: int,
) -> tuple[float, float] | None:
    """(τ, end time when started at τ) for an empty vehicle leaving `node`; None if infeasible.

    On the schedule's arrays: the no-wait pass times the pick-ups with request times −∞; the
    feasibility test from τ is `services.schedules.check`'s rules (pick-up by its latest
    pick-up, capacity, drop-off by pick-up departure + max ride time) on the kernel's times."""
    probe = VehiclePlan(VehicleId(-1), node, 0.0, capacity_seats)
    arrays = ScheduleArrays.of(probe, schedule, requests)
    pick = arrays.pick_of == PICKUP
    if not pick.any():
        return None
    no_wait = arrays.floats.copy()
    no_wait[:, F_RQ_TIME] = -math.inf
    begin = ScheduleArrays(arrays.nodes, arrays.pick_of, no_wait).times(probe, timing)[1]
    latest = arrays.floats[pick, F_LATEST]
    tau = float(np.min(latest - begin[pick]))
    plan = VehiclePlan(VehicleId(-1), node, tau, capacity_seats)
    arrival, begin, departure = arrays.times(plan, timing)
    if (begin[pick] > latest + TIME_EPS_S).any():
        return None
    if np.cumsum(np.where(pick, 1, -1)).max() > capacity_seats:
        return None
    drop = ~pick
    deadline = departure[arrays.pick_of[drop]] + arrays.floats[drop, F_MAX_RIDE]
    if (arrival[drop] > deadline + TIME_EPS_S).any():
        return None
    return tau, float(departure[-1])
