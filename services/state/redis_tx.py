"""The Redis store's transactions: the retry loop, the reads they check, the writes they queue.

Atomicity: every read-check-write is optimistic, `WATCH` + `MULTI`/`EXEC` through
`pipeline(transaction=True)` (`Transactions.run`), not a Lua script. The checks (legal status
changes, vehicle revisions, clock monotonicity) are the Python functions of
`services.state.rules` that the memory store runs too, so there is one rule book, not a second
one in Lua. A write is queued only after every check passed, so a refused write sends nothing. A
`WatchError` means another client wrote a key this write read: an ordinary "someone else won"
result, after which the write reads again and re-checks (e.g. a batch re-committed by another
dispatcher then returns False), up to `max_attempts` times before `WriteConflict`.

Run identity: once the store joined a run (`claim_run`: `incarnation` is set), every transaction
also WATCHes `{p}:run` and reads the run's incarnation after the WATCH (in the read round trip
of `commit` and `add_requests`, its own one in the others): a run whose keys are gone (Redis
restarted without persistence) or that was started again raises `RunLost` before anything is
written, so nothing is re-created from zero in a store that lost the run.

Vehicle writes WATCH one key, `{p}:vehicle_revisions` (every vehicle write updates it), and
check revisions there without decoding the records (`Transactions.commit`). A batch with a
clock or an ack WATCHes the clock and ack keys too and writes them in the same MULTI/EXEC.

Request revisions: a request's hash holds its `revision`, and every write of the hash (through
`queue_requests`, the one writer) sets it to the revision the write read + 1 (`request_write`;
1 for a new request, or one stored without a revision) and copies it to `{p}:request_revisions`
in the same MULTI. Every request write WATCHes the request's hash, so two writes cannot both
build on one revision: one record state <-> one (id, revision), what the request cache of
`services.state.redis_cache` relies on. Reading the revision from the WATCHed hash (not from
`{p}:request_revisions`, which every request write changes) keeps writes of other requests from
aborting each other; the revision reaches a write with the record, in the same HMGET.

`Transactions.commit` (`commit_batch`) and `Transactions.add_requests` read their records in one
round trip (`add_requests`: two if some client ids are stored) through a second, plain pipeline
after `WATCH`: any change after the `WATCH` still aborts the `EXEC`, so reads and writes stay one
consistent step. (The client's connection pool must allow two connections; the default does.)

This module, `redis_store`, `redis_control` and `redis_cache` are the only modules that import
redis.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, TypeVar

import redis
from redis.client import Pipeline
from redis.exceptions import WatchError

from services.ids import RequestId, VehicleId
from services.state import rules
from services.state.keys import Keys
from services.state.protocol import StoreError, WriteConflict
from services.state.records import (
    RequestRecord,
    RequestStatus,
    StatusUpdate,
    VehicleRecord,
    decodes_to_itself,
)
from services.state.redis_codec import DecodeMemo, int_or_none, text, to_int

T = TypeVar("T")
Writer = Callable[[Pipeline], object]
"""Queues the writes of one transaction (after MULTI); what it returns is ignored."""
Body = Callable[[Pipeline], tuple[T, Writer | None]]
"""Reads after the WATCH (and raises if the write is refused); returns the answer and the writer,
None to write nothing."""


# -- request records -----------------------------------------------------------------------------


class RequestWrite(NamedTuple):
    """One request record a transaction writes."""

    record: RequestRecord
    """As a read will return it (decoded from `text` through the memo)."""
    text: str
    old: RequestStatus | None
    """The stored status (None: a new request), to move the id between the status zsets."""
    revision: int
    """The stored revision + 1 (1 for a new request, or one stored without a revision)."""


REQUEST_FIELDS = ["json", "revision"]
"""The fields of a request's hash a read or a write takes (HMGET): the record and its revision."""


def request_write(
    memo: DecodeMemo[RequestRecord],
    record: RequestRecord,
    old: RequestStatus | None,
    stored_revision: int | None,
) -> RequestWrite:
    """The write of `record` over the one stored in `old` at `stored_revision` (None, None:
    a new request)."""
    text = record.to_json()
    revision = 1 if stored_revision is None else stored_revision + 1
    return RequestWrite(memo.written(text), text, old, revision)


def queue_requests(p: Pipeline, keys: Keys, writes: Sequence[RequestWrite]) -> None:
    """Queue the writes of request records in the caller's MULTI: each hash, its status zsets,
    and its revision in `{p}:request_revisions` (one HSET for all)."""
    for w in writes:
        rid = int(w.record.id)
        fields: dict[Any, Any] = {
            "json": w.text,
            "status": w.record.status.value,
            "client_request_id": w.record.client_request_id,
            "revision": w.revision,
        }
        p.hset(keys.request(rid), mapping=fields)
        if w.old is not None and w.old is not w.record.status:
            p.zrem(keys.requests_in(w.old.value), rid)
        p.zadd(keys.requests_in(w.record.status.value), {str(rid): rid})
    if writes:
        revisions: dict[Any, Any] = {str(int(w.record.id)): w.revision for w in writes}
        p.hset(keys.request_revisions, mapping=revisions)


# -- one batch -----------------------------------------------------------------------------------


class Step(NamedTuple):
    """The clock, ack and orders cursor a commit moves with its batch (None: leave it)."""

    clock_s: float | None
    ack: tuple[str, int] | None
    """(process, tick), checked by `rules.check_ack`."""
    cursor: str | None = None
    """The orders stream position (`ack_orders`; only forward), for `commit_tick`."""
    span: str | None = None
    """The lockstep step's span to record (`rules.encode_step`), for `commit_batch`."""

    def keys(self, keys: Keys) -> list[str]:
        """The keys the step reads and writes: the clock's, the ack's, then the cursor's."""
        clock = [] if self.clock_s is None else [keys.clock]
        cursor = [] if self.cursor is None else [keys.orders_cursor]
        return clock + ([] if self.ack is None else [keys.ack(self.ack[0])]) + cursor


class CommitReads(NamedTuple):
    """What a batch commit read: each in the order of the ids it was read for."""

    committed: bool
    """The batch was committed before."""
    requests: list[RequestRecord | None]
    request_revisions: list[int | None]
    revisions: list[int | None]
    """The vehicles'."""
    clock_s: float | None
    tick: int | None
    """The stored ack of the step's process."""
    cursor: str | None = None
    """The stored orders cursor (when the step moves it)."""


def lockstep_writer(keys: Keys, lockstep: rules.LockstepPlan, step: Step) -> Writer:
    """Queues the clock and ack writes `rules.plan_lockstep` asked for (maybe none)."""

    def write(p: Pipeline) -> None:
        if lockstep.clock_s is not None:
            p.set(keys.clock, repr(lockstep.clock_s))
        if lockstep.tick is not None and step.ack is not None:
            p.set(keys.ack(step.ack[0]), lockstep.tick)
        if step.span is not None:
            p.set(keys.step, step.span)

    return write


def cursor_moves(step: Step, stored: str | None) -> bool:
    """Does the step move the orders cursor forward from `stored`?"""
    if step.cursor is None:
        return False
    current = rules.START_CURSOR if stored is None else stored
    return rules.parse_stream_id(step.cursor) > rules.parse_stream_id(current)


# -- the transactions ----------------------------------------------------------------------------

AddAnswer = tuple[list[tuple[RequestRecord, bool]], list[RequestWrite]]
"""`add_requests`' answer, and the records it wrote."""
CommitAnswer = tuple[bool, list[VehicleRecord], list[RequestWrite]]
"""Whether a batch commit wrote the batch, and the vehicle and request records it wrote."""


class Transactions:
    """Runs a store's transactions on `client`: any (`run`, the retry loop), and the two that
    read many records, `add_requests` and `commit`. Returns the records written, for the caller
    to file in its caches; `memos` decode what the reads return and what the writes store."""

    def __init__(
        self,
        client: redis.Redis,
        keys: Keys,
        memos: tuple[DecodeMemo[VehicleRecord], DecodeMemo[RequestRecord]],
        max_attempts: int,
    ) -> None:
        self._r = client
        self._keys = keys
        self._vehicle_memo, self._request_memo = memos
        self._max_attempts = max_attempts
        self.incarnation: str | None = None
        """The run's incarnation the store joined (`claim_run`); None: check nothing."""
        self.expire_at_ms: int | None = None
        """When the run's keys expire (Unix ms), once it finished (`expire_run`, or found so by
        `claim_run`): every key a later write touches gets that time too, so a write after the
        run finished (a replay's drain reports, a live client's late call) leaves no key behind
        (SET, MSET and a key made anew have no time to live of their own). None: nothing."""

    def check_run(self, found: Any) -> None:
        """`RunLost` unless `found` (the stored incarnation, as read) is the one joined."""
        value = None if found is None else text(found)
        rules.check_incarnation(rules.run_name(self._keys.prefix), value, self.incarnation)

    def execute_checked(self, reads: Pipeline) -> list[Any]:
        """Execute a read pipeline, with the run's incarnation read last and checked (once a
        run is joined); the other results."""
        if self.incarnation is None:
            return list(reads.execute())
        reads.hget(self._keys.run, rules.INCARNATION)
        *results, found = reads.execute()
        self.check_run(found)
        return results

    def run(self, what: str, watch: Sequence[str], body: Body[T], *, guard_read: bool = True) -> T:
        """WATCH `watch`, let `body` read (and raise), then EXEC its writer if it returned one;
        again on a `WatchError`, up to `max_attempts` times (then `WriteConflict` naming
        `what`). Once a run is joined, `{p}:run` is WATCHed too and (`guard_read`; else the
        body reads it) its incarnation checked before the body runs."""
        guarded = self.incarnation is not None
        watched = [*watch, self._keys.run] if guarded else list(watch)
        for _ in range(self._max_attempts):
            with self._r.pipeline(transaction=True) as pipe:
                try:
                    pipe.watch(*watched)
                    if guarded and guard_read:
                        self.check_run(pipe.hget(self._keys.run, rules.INCARNATION))
                    result, write = body(pipe)
                    if write is not None:
                        pipe.multi()
                        write(pipe)
                        if self.expire_at_ms is not None:
                            self._expire_written(pipe, self.expire_at_ms)
                        pipe.execute()
                    return result
                except WatchError:
                    continue  # someone else wrote a key we read: read again, check again
        raise WriteConflict(
            f"{what}: gave up after {self._max_attempts} attempts; "
            f"other clients kept writing the keys it reads ({', '.join(watch[:4])})"
        )

    def _expire_written(self, pipe: Pipeline, at_ms: int) -> None:
        """Queue PEXPIREAT `at_ms` for every key the queued writes touch, but the heartbeats
        (they keep their own shorter time)."""
        health = self._keys.health_prefix
        touched: dict[str, None] = {}
        for args, _options in pipe.command_stack:
            command = str(args[0]).upper()
            names = args[1::2] if command == "MSET" else args[1:2]
            for name in names:
                key = text(name)
                if not key.startswith(health):
                    touched[key] = None
        for key in touched:
            pipe.pexpireat(key, at_ms)

    def add_requests(self, new: Sequence[RequestWrite], what: str) -> AddAnswer:
        """One transaction: WATCH the records' client and request keys, plan, write the new.
        `new` are the records checked and as they will be stored (`request_write`); not []."""
        keys = self._keys
        client_ids = list(dict.fromkeys(w.record.client_request_id for w in new))
        request_ids = list(dict.fromkeys(w.record.id for w in new))
        watch = [*map(keys.client, client_ids), *map(keys.request, request_ids)]

        def body(pipe: Pipeline) -> tuple[AddAnswer, Writer | None]:
            stored = self._stored_for_new(client_ids, request_ids)
            results = rules.plan_new_requests([w.record for w in new], *stored)
            writes = [w for w, (_, created) in zip(new, results, strict=True) if created]
            if not writes:
                return (results, []), None

            def write(p: Pipeline) -> None:
                queue_requests(p, keys, writes)
                for w in writes:
                    p.set(keys.client(w.record.client_request_id), int(w.record.id))

            return (results, writes), write

        return self.run(what, watch, body, guard_read=False)

    def _stored_for_new(
        self, client_ids: Sequence[str], request_ids: Sequence[RequestId]
    ) -> tuple[dict[str, RequestRecord], set[RequestId]]:
        """The stored record of each of `client_ids` stored, and which of `request_ids` are.

        Reads after the caller's WATCH, on another connection: one round trip, two if some
        client ids are stored.
        """
        keys = self._keys
        with self._r.pipeline(transaction=False) as reads:
            for cid in client_ids:
                reads.get(keys.client(cid))
            for rid in request_ids:
                reads.exists(keys.request(rid))
            results = self.execute_checked(reads)
        n = len(client_ids)
        stored_ids = {rid for rid, found in zip(request_ids, results[n:], strict=True) if found}
        known = [(c, r) for c, r in zip(client_ids, results[:n], strict=True) if r is not None]
        if not known:
            return {}, stored_ids
        with self._r.pipeline(transaction=False) as reads:
            for _, rid in known:
                reads.hget(keys.request(to_int(rid)), "json")
            texts = reads.execute()
        stored = {}
        for (cid, rid), found in zip(known, texts, strict=True):
            if found is None:
                raise StoreError(f"client_request_id={cid!r}: request {text(rid)} lost")
            stored[cid] = self._request_memo(found)
        return stored, stored_ids

    def commit(
        self,
        batch_key: str | None,
        vehicles: Sequence[VehicleRecord],
        requests: Sequence[StatusUpdate],
        what: str,
        step: Step,
        batch_value: str = "1",
    ) -> CommitAnswer:
        """One atomic write of vehicles and status changes; with `batch_key`, once only; with
        `step`, the clock and ack too (also when the batch was committed before).

        The vehicles' revisions are checked against `{p}:vehicle_revisions`, the one key every
        vehicle write changes: WATCHing it (not one key per vehicle) makes any vehicle written
        after our read abort our EXEC, and the records themselves need not be read or decoded.
        """
        keys = self._keys
        vehicle_ids, request_ids = rules.batch_keys(vehicles, requests)
        batch_watch = [] if batch_key is None else [batch_key]
        watch = [*batch_watch, *map(keys.request, request_ids), *step.keys(keys)]
        if vehicle_ids:
            watch.append(keys.vehicle_revisions)

        def body(pipe: Pipeline) -> tuple[CommitAnswer, Writer | None]:
            stored = self._read_for_commit(batch_key, request_ids, vehicle_ids, step)
            lockstep = rules.plan_lockstep(
                stored.clock_s, step.clock_s, stored.tick, step.ack, context=f"{what}: "
            )
            write_step = lockstep_writer(keys, lockstep, step)
            if stored.committed:
                writes = lockstep.writes or step.span is not None
                return (False, [], []), (write_step if writes else None)
            move_cursor = cursor_moves(step, stored.cursor)
            plan = rules.plan_batch(
                dict(zip(vehicle_ids, stored.revisions, strict=True)),
                dict(zip(request_ids, stored.requests, strict=True)),
                vehicles,
                requests,
                context=f"{what}: ",
            )
            texts = [v.to_json() for v in plan.vehicles]
            vehicle_writes = {
                keys.vehicle(v.id): t for v, t in zip(plan.vehicles, texts, strict=True)
            }
            new_revisions: dict[Any, Any] = {str(int(v.id)): v.revision for v in plan.vehicles}
            memo = self._vehicle_memo  # files each as a read decodes it (no decode if it is that)
            written = [
                memo.keep(t, v) if decodes_to_itself(v) else memo.written(t)
                for v, t in zip(plan.vehicles, texts, strict=True)
            ]
            request_revisions = dict(zip(request_ids, stored.request_revisions, strict=True))
            request_writes = [
                request_write(self._request_memo, r, old, request_revisions[r.id])
                for old, r in plan.requests
            ]

            def write(p: Pipeline) -> None:
                if vehicle_writes:
                    p.mset(vehicle_writes)
                    p.hset(keys.vehicle_revisions, mapping=new_revisions)
                queue_requests(p, keys, request_writes)
                for key in batch_watch:
                    p.set(key, batch_value)
                write_step(p)
                if move_cursor and step.cursor is not None:
                    p.set(keys.orders_cursor, step.cursor)

            return (True, written, request_writes), write

        return self.run(what, watch, body, guard_read=False)

    def _read_for_commit(
        self,
        batch_key: str | None,
        request_ids: Sequence[RequestId],
        vehicle_ids: Sequence[VehicleId],
        step: Step,
    ) -> CommitReads:
        """What `commit` checks, read after its WATCH in one round trip on another connection
        (a change after the WATCH still aborts the EXEC)."""
        keys = self._keys
        with self._r.pipeline(transaction=False) as reads:
            if batch_key is not None:
                reads.exists(batch_key)
            for rid in request_ids:
                reads.hmget(keys.request(rid), REQUEST_FIELDS)
            if vehicle_ids:
                reads.hmget(keys.vehicle_revisions, [str(int(v)) for v in vehicle_ids])
            for key in step.keys(keys):
                reads.get(key)
            results = iter(self.execute_checked(reads))
        committed = bool(next(results)) if batch_key is not None else False
        requests = [next(results) for _ in request_ids]
        revisions = next(results) if vehicle_ids else []
        clock = next(results) if step.clock_s is not None else None
        tick = next(results) if step.ack is not None else None
        cursor = next(results) if step.cursor is not None else None
        return CommitReads(
            committed,
            [self._request_memo.or_none(found) for found, _ in requests],
            [int_or_none(revision) for _, revision in requests],
            [int_or_none(r) for r in revisions],
            None if clock is None else float(clock),
            int_or_none(tick),
            None if cursor is None else text(cursor),
        )
