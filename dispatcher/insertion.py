"""The plain insertion heuristic: each new request into the vehicle whose objective rises least
(eq. 5, or the distance-and-user-times objective of `Timing.objective`).

Cheaper than V2RB + ILP and never reassigns. Requests are taken in id order; vehicles are tried
in id order, and a tie in the objective rise goes to the lowest vehicle id.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

from dispatcher.bundles import reach_s
from services.domain import Request, Schedule, ServiceParams, VehiclePlan
from services.ids import RequestId, VehicleId
from services.schedules import (
    TIME_EPS_S,
    Insertion,
    Timing,
    best_insertion,
    end_time_s,
    schedule_value,
)


def insert_request(
    vehicles: Sequence[VehiclePlan],
    request: Request,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    params: ServiceParams,
) -> tuple[VehicleId, Insertion] | None:
    """The vehicle and insertion of `request` that raise the objective of eq. 5 least, or None.

    Only vehicles that can reach the pick-up in time are tried. The rise is
    (new end − current end) − π for every vehicle, so vehicles compare by the end-time increase
    alone (exact in floats, unlike the π-offset objective). `requests` must hold the requests of
    every vehicle's schedule; `params` is accepted for the objective's π (which cancels).
    """
    del params  # π is the same for every vehicle: it does not change the choice
    best: tuple[float, VehicleId, Insertion] | None = None
    for v in sorted(vehicles, key=lambda x: x.id):
        if reach_s(v, request, timing) > request.latest_pickup_s + TIME_EPS_S:
            continue
        ins = best_insertion(v, v.schedule, request, requests, timing)
        if ins is None:
            continue
        if timing.objective.is_system_time:
            rise = ins.end_s - end_time_s(v, v.schedule, requests, timing)
        else:
            rise = ins.cost - schedule_value(v, v.schedule, requests, timing)
        if best is None or rise < best[0]:
            best = (rise, v.id, ins)
    return None if best is None else (best[1], best[2])


def assign_by_insertion(
    vehicles: Sequence[VehiclePlan],
    new_requests: Sequence[Request],
    requests: Mapping[RequestId, Request],
    timing: Timing,
    params: ServiceParams,
) -> tuple[dict[VehicleId, Schedule], dict[RequestId, VehicleId]]:
    """Insert the new requests one by one (id order): (changed schedules, request -> vehicle)."""
    if any(r.id not in requests for r in new_requests):
        requests = {**requests, **{r.id: r for r in new_requests}}
    plans = {v.id: v for v in vehicles}
    schedules: dict[VehicleId, Schedule] = {}
    assigned: dict[RequestId, VehicleId] = {}
    for r in sorted(new_requests, key=lambda x: x.id):
        got = insert_request(list(plans.values()), r, requests, timing, params)
        if got is None:
            continue
        vid, ins = got
        plans[vid] = replace(plans[vid], schedule=ins.schedule)
        schedules[vid] = ins.schedule
        assigned[r.id] = vid
    return schedules, assigned


__all__ = ["assign_by_insertion", "insert_request"]
