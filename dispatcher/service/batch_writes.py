"""What one batch's `BatchResult` writes to the store, and the decisions it reports (pure).

The decisions are the embedded loop's (`_Loop._decisions`), in its order: assigned for the new
requests in id order, rejected for the new requests the result did not assign (in id order), and
reassigned for a pick-up that moved to another vehicle, scanning the new schedules by vehicle id.
The writes are the changed vehicles (a non-empty schedule ends a repositioning leg, as
`World.apply_schedules` does) and the status changes, with each pick-up's planned time as its ETA.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

from dispatcher.types import BatchResult
from services.domain import Request, Schedule
from services.ids import RequestId, VehicleId
from services.schedules import Timing, stop_times
from services.state.records import RequestRecord, RequestStatus, StatusUpdate, VehicleRecord


@dataclass(frozen=True, slots=True)
class BatchDecisions:
    """One batch's decisions, as the answer of `POST /clock` lists them."""

    batch_no: int
    now_s: float
    assigned: dict[RequestId, VehicleId]
    """New requests assigned, in id order."""
    rejected: tuple[RequestId, ...]
    """New requests not assigned (rejected: customers are impatient), in id order."""
    reassigned: dict[RequestId, VehicleId]
    """Pick-ups moved to another vehicle, in the embedded loop's scan order."""
    duration_s: float | None = None
    """Wall time of the assignment call alone (timing KPIs only)."""
    repositioning_s: float | None = None
    """At a tick: wall time waiting for the repositioner's acknowledgement."""
    solver: Mapping[str, float] = field(default_factory=dict)
    """The batch's solver counts and, at a tick, the worker's (`services.solver_counts`)."""


@dataclass(frozen=True, slots=True)
class BatchWrites:
    vehicles: list[VehicleRecord]
    """Changed vehicles at the revision read (for `commit_batch`'s compare-and-set)."""
    updates: list[StatusUpdate]
    """Status changes, in request id order."""
    schedules: dict[VehicleId, Schedule]
    decisions: BatchDecisions


def batch_writes(
    batch_no: int,
    now_s: float,
    records: Sequence[VehicleRecord],
    new: Sequence[Request],
    held: Mapping[RequestId, RequestRecord],
    table: Mapping[RequestId, Request],
    result: BatchResult,
    timing: Timing,
) -> BatchWrites:
    """The writes and decisions of `result` for the batch `batch_no` at `now_s`.

    `records` are the vehicles the batch planned on, `new` its new requests (sorted by id),
    `held` the stored records of the requests the vehicles held, `table` every request by id.
    """
    by_id = {r.id: r for r in records}
    new_ids = {r.id for r in new}
    assigned = {rid: result.assigned[rid] for rid in sorted(result.assigned) if rid in new_ids}
    rejected = tuple(r.id for r in new if r.id not in result.assigned)
    vehicle_of: dict[RequestId, VehicleId] = {
        rid: rec.vehicle_id
        for rid, rec in held.items()
        if rec.status is RequestStatus.ASSIGNED and rec.vehicle_id is not None
    }
    vehicle_of.update(assigned)
    reassigned: dict[RequestId, VehicleId] = {}
    eta: dict[RequestId, tuple[VehicleId, float]] = {}
    vehicles: list[VehicleRecord] = []
    schedules: dict[VehicleId, Schedule] = {}
    for vid in sorted(result.schedules):
        schedule = tuple(result.schedules[vid])
        for stop in schedule:
            prev = vehicle_of.get(stop.request_id)
            if stop.is_pickup and prev is not None and prev != vid:
                reassigned[stop.request_id] = vid
                vehicle_of[stop.request_id] = vid
        rec = by_id[vid]
        plan = rec.plan.at(now_s)  # what the batch planned on
        for stop, st in zip(schedule, stop_times(plan, schedule, table, timing), strict=True):
            if stop.is_pickup:
                eta[stop.request_id] = (vid, st.begin_s)
        repositioning = None if schedule else rec.repositioning
        vehicles.append(
            replace(rec, plan=replace(plan, schedule=schedule), repositioning=repositioning)
        )
        schedules[vid] = schedule
    updates = _status_updates(now_s, assigned, rejected, reassigned, eta, held)
    decisions = BatchDecisions(
        batch_no, now_s, assigned, rejected, reassigned, solver=result.stats.solver_counts()
    )
    return BatchWrites(vehicles, updates, schedules, decisions)


def _status_updates(
    now_s: float,
    assigned: Mapping[RequestId, VehicleId],
    rejected: Sequence[RequestId],
    reassigned: Mapping[RequestId, VehicleId],
    eta: Mapping[RequestId, tuple[VehicleId, float]],
    held: Mapping[RequestId, RequestRecord],
) -> list[StatusUpdate]:
    updates: list[StatusUpdate] = []
    for rid in sorted({*assigned, *rejected, *eta}):
        if rid in rejected:
            updates.append(StatusUpdate(rid, RequestStatus.REJECTED, now_s))
            continue
        planned = eta.get(rid)
        if rid in assigned:
            vid = assigned[rid]
        elif rid in reassigned:
            vid = reassigned[rid]
        elif planned is not None:
            vid = planned[0]
        else:
            continue
        eta_s = planned[1] if planned is not None and planned[0] == vid else None
        stored = held.get(rid)
        if rid not in assigned and rid not in reassigned:
            # a held request whose pick-up time moved on its own vehicle: a new ETA only
            if stored is None or stored.status is not RequestStatus.ASSIGNED:
                continue
            if (stored.vehicle_id, stored.pickup_eta_s) == (vid, eta_s):
                continue
        updates.append(StatusUpdate(rid, RequestStatus.ASSIGNED, now_s, vid, eta_s))
    return updates
