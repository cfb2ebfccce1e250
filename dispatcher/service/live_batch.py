"""One live-mode batch: the fleet presumed at the batch time, then assigned and committed.

As the replay's batch (`Lockstep._run_batch`), with the live rules of `live_plans` first: every
vehicle advanced along its schedule, unconfirmed pick-ups past their deadline `no_show`, late
schedules re-planned; vehicles offline (no report for `offline_after_s`) keep their schedule but
get no new requests. Everything the batch changes is one `commit_batch`.
"""

from __future__ import annotations

import logging
from collections.abc import Collection
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from dispatcher.service.answers import BatchAnswer
from dispatcher.service.batch_writes import BatchDecisions, batch_writes
from dispatcher.service.errors import Conflict
from dispatcher.service.live_plans import advance, expired
from dispatcher.types import BatchInput
from services.domain import Request
from services.ids import RequestId, VehicleId
from services.state.protocol import StaleWrite
from services.state.records import RequestRecord, RequestStatus, StatusUpdate, VehicleRecord
from services.step_clock import step_seconds, step_started

if TYPE_CHECKING:
    from dispatcher.service.lockstep import Lockstep

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class LiveBatch:
    decisions: BatchDecisions
    no_show: tuple[RequestId, ...]
    returned: tuple[RequestId, ...]
    """Requests taken off late schedules and planned again as new ones."""
    answer: BatchAnswer
    """What the live step's answer says of the batch."""


def run_live_batch(
    ls: Lockstep, k: int, *, offline: Collection[VehicleId] = ()
) -> LiveBatch | None:
    """Batch `k` of a live run; None if it was committed before (a restart)."""
    from dispatcher.service.lockstep import PROCESS, STALE_RETRIES

    t = ls.batch_time(k)
    for _ in range(STALE_RETRIES):
        stored = ls.store.vehicles()
        fleet = _presumed(ls, stored, t)
        gone, new, table = fleet.gone, fleet.new, fleet.table
        online = [r for r in fleet.records if r.id not in offline]
        plans = [r.plan.at(t) for r in online]
        inp = BatchInput(now_s=t, vehicles=plans, new_requests=new, requests=table)
        started = step_started()
        result = ls.assign(inp, timing=ls.timing, params=ls.params, config=ls.config)
        duration_s = step_seconds(started)
        gone_set = frozenset(gone)
        still_held = {rid: rec for rid, rec in fleet.held.items() if rid not in gone_set}
        writes = batch_writes(k, t, online, new, still_held, table, result, ls.timing)
        vehicles = _all_changes(stored, fleet.records, writes.vehicles)
        updates = [StatusUpdate(rid, RequestStatus.NO_SHOW, t) for rid in gone]
        updates += writes.updates
        clock_s = t if ls.clock_s is None or t > ls.clock_s else None
        ack = (PROCESS, k) if ls._acked is None or ls._acked < k else None
        try:
            committed = ls.store.commit_batch(
                k, vehicles=vehicles, requests=updates, clock_s=clock_s, ack=ack
            )
        except StaleWrite as exc:
            log.info("live batch %d: %s; planning it again", k, exc)
            continue
        break
    else:
        raise Conflict(f"batch {k} at {t} s: vehicles kept changing while it was planned")
    if clock_s is not None:
        ls.clock_s = clock_s
    if ack is not None:
        ls._acked = k
    ls.last_batch = k
    if not committed:
        log.warning("batch %d was committed before (a restart?)", k)
        return None
    d = replace(writes.decisions, duration_s=duration_s)
    ls.counters.batch_done(duration_s, assigned=len(d.assigned), rejected=len(d.rejected))
    if gone:
        ls.counters.request_entered(RequestStatus.NO_SHOW, len(gone))
    return LiveBatch(
        d, tuple(gone), tuple(sorted(fleet.returned)), BatchAnswer(d, writes.schedules)
    )


@dataclass(frozen=True, slots=True)
class _Presumed:
    records: list[VehicleRecord]
    """Every vehicle advanced to the batch time, in the order read."""
    held: dict[RequestId, RequestRecord]
    gone: list[RequestId]
    """Expired: they become no_show."""
    returned: list[RequestId]
    new: list[Request]
    """The batch's new requests: pending ones due, and the returned ones; by id."""
    table: dict[RequestId, Request]


def _presumed(ls: Lockstep, stored: list[VehicleRecord], t: float) -> _Presumed:
    """The fleet as the live rules presume it at `t` (`live_plans`), and the batch's requests."""
    assigned = ls.store.requests(RequestStatus.ASSIGNED)
    pending = ls.store.requests(RequestStatus.PENDING)
    held = _held(ls, stored, assigned)
    gone = expired(assigned, t)
    gone_set = frozenset(gone)
    table: dict[RequestId, Request] = {rid: r.request for rid, r in held.items()}
    records: list[VehicleRecord] = []
    returned: list[RequestId] = []
    for rec in stored:
        adv = advance(
            rec, table, expired_ids=gone_set, timing=ls.timing, path=ls.network.path, now_s=t
        )
        records.append(adv.record)
        returned += adv.returned
    new = sorted(
        [r.request for r in pending if r.request.time_s <= t]
        + [held[rid].request for rid in returned],
        key=lambda r: r.id,
    )
    table.update((r.id, r) for r in new)
    return _Presumed(records, held, gone, returned, new, table)


def skip_batch(ls: Lockstep, k: int) -> None:
    """Commit batch `k` empty (it failed): the clock moves on, its requests wait for the next."""
    from dispatcher.service.lockstep import PROCESS

    t = ls.batch_time(k)
    clock_s = t if ls.clock_s is None or t > ls.clock_s else None
    ack = (PROCESS, k) if ls._acked is None or ls._acked < k else None
    ls.store.commit_batch(k, clock_s=clock_s, ack=ack)
    if clock_s is not None:
        ls.clock_s = clock_s
    if ack is not None:
        ls._acked = k
    ls.last_batch = k


def _held(
    ls: Lockstep, stored: list[VehicleRecord], assigned: list[RequestRecord]
) -> dict[RequestId, RequestRecord]:
    """Every request a vehicle holds or that is assigned, by id (one more read at most)."""
    held = {r.id: r for r in assigned}
    ids: set[RequestId] = set()
    for r in stored:
        ids.update(r.plan.onboard)
        ids.update(s.request_id for s in r.plan.schedule)
    missing = sorted(ids - held.keys())
    if missing:
        held.update(zip(missing, ls.store.get_requests(missing), strict=True))
    return held


def _all_changes(
    stored: list[VehicleRecord], advanced: list[VehicleRecord], planned: list[VehicleRecord]
) -> list[VehicleRecord]:
    """The batch's vehicle writes: its new schedules, and every other vehicle it advanced."""
    out = {r.id: r for r in planned}
    for before, after in zip(stored, advanced, strict=True):
        if after.id not in out and after != before:
            out[after.id] = after
    return [out[vid] for vid in sorted(out)]


__all__ = ["LiveBatch", "run_live_batch", "skip_batch"]
