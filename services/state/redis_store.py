"""`RedisFleetStore`: the fleet store shared by the dispatcher, repositioner and replay client.

The only module that imports redis. It takes the client it is given and never creates one, so
the caller owns the connection (and closes it). Key names live in `services.state.keys`.

Atomicity: every read-check-write is optimistic, `WATCH` + `MULTI`/`EXEC` through
`pipeline(transaction=True)`, not a Lua script. The checks (legal status changes, vehicle
revisions, clock monotonicity) are the Python functions of `services.state.rules` that the memory
store runs too, so there is one rule book, not a second one in Lua. A write is queued only after
every check passed, so a refused write sends nothing. A `WatchError` means another client wrote
a key this write read: an ordinary "someone else won" result, after which the write reads again
and re-checks (e.g. a batch re-committed by another dispatcher then returns False), up to
`max_attempts` times before `WriteConflict`.

Vehicle writes WATCH one key, `{p}:vehicle_revisions` (every vehicle write updates it), and
check revisions there without decoding the records (see `_commit`). `commit_batch` with `clock_s`
or `ack` WATCHes the clock and ack keys too and writes them in the same MULTI/EXEC.

Fleet cache: every vehicle write stores the record and its revision in `{p}:vehicle_revisions`
in one MULTI, and revisions only go up, so a (vehicle id, revision) pair names one stored state.
Each store keeps the last record of each vehicle it read or wrote; `vehicles()` reads the ids and
the revisions hash in one MULTI (a few KB for a fleet of hundreds) and MGETs only the records
whose revision differs from the cached one. A record so fetched that carries another revision
than the hash said was rewritten in between: the read starts again (`FLEET_READ_ATTEMPTS`), then
falls back to one MGET of every record inside a MULTI. Either way the answer is every record as
of one moment. (The pairs are unique within a run's keys; a store must not outlive the deletion
and re-creation of its prefix's keys, or a vehicle re-created at a cached revision is not seen.)

`commit_batch` and `add_requests` read their records in one round trip (`add_requests`: two if
some client ids are stored) through a second, plain pipeline after `WATCH`: any change after the
`WATCH` still aborts the `EXEC`, so reads and writes stay one consistent step. (The client's
connection pool must allow two connections; the default does.)

Decode memo: the dispatcher reads the live requests every batch (and the records the fleet cache
lacks), most of them unchanged since the last read. Each store keeps the records it decoded,
keyed by their exact stored text, so an unchanged record is not decoded again; a record any
client rewrote has a new text and is decoded afresh, so the memo never serves stale data. Records
are frozen and nothing mutates one in place, so one decoded object serves every reader. A write
that decodes what it just encoded (to return the record as a read would) files it under the text
a read will return.

Responses may be bytes or str (either `decode_responses` setting works). Redis errors are
re-raised as `BackendError`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Concatenate, Generic, NamedTuple, ParamSpec, TypeVar

import redis
from redis.client import Pipeline
from redis.exceptions import RedisError, WatchError

from services.ids import RequestId, VehicleId
from services.state import rules
from services.state.keys import DEFAULT_PREFIX, Keys
from services.state.protocol import (
    BackendError,
    StoreError,
    UnknownRequest,
    UnknownVehicle,
    WriteConflict,
)
from services.state.records import (
    OrderBatch,
    OrderLike,
    RequestRecord,
    RequestStatus,
    StatusUpdate,
    VehicleRecord,
    orders_from_json,
    orders_to_json,
)

T = TypeVar("T")
P = ParamSpec("P")
R = TypeVar("R")
DEFAULT_MEMO_ENTRIES = 32_768
"""Records each decode memo holds (one for vehicles, one for requests; 65,536 together): far
above a day's fleet plus its live requests, so an unchanged record is decoded about once between
two emptyings. An entry (text and record) is ~1 KB, more with long schedules: ~32 MB a full memo.
"""
FLEET_READ_ATTEMPTS = 3
"""`vehicles()` reads by revision this many times before one full snapshot read: an attempt
fails only if a record it fetched was rewritten between its two round trips."""
Writer = Callable[[Pipeline], object]
"""Queues the writes of one transaction (after MULTI); what it returns is ignored."""


def _backend(
    method: Callable[Concatenate[RedisFleetStore, P], T],
) -> Callable[Concatenate[RedisFleetStore, P], T]:
    @functools.wraps(method)
    def wrapper(self: RedisFleetStore, *args: P.args, **kwargs: P.kwargs) -> T:
        try:
            return method(self, *args, **kwargs)
        except RedisError as exc:
            raise BackendError(f"{method.__name__}: Redis failed: {exc}") from exc

    return wrapper


class _DecodeMemo(Generic[R]):
    """Stored text -> its decoded record, so a record read again unchanged is not decoded again.

    Keyed by the exact text (bytes or str, as redis-py returns it): a rewritten record has a new
    text, so an entry never goes stale. Bounded: at `max_entries` it is emptied before the next
    entry goes in (O(1) a call amortized, no bookkeeping on a hit; the texts still in use are
    decoded once more). Each step is one dict operation, so threads may share it: at worst two
    threads decode the same text, or the bound is passed by an entry per thread.
    """

    def __init__(self, from_json: Callable[[Any], R], max_entries: int) -> None:
        self._from_json = from_json
        self._max_entries = max_entries
        self._records: dict[Any, R] = {}

    def __len__(self) -> int:
        return len(self._records)

    def __call__(self, text: Any) -> R:
        record = self._records.get(text)
        if record is None:
            record = self._from_json(text)
            if len(self._records) >= self._max_entries:
                self._records.clear()
            self._records[text] = record
        return record

    def or_none(self, text: Any) -> R | None:
        return None if text is None else self(text)


class _Step(NamedTuple):
    """The clock and ack a `commit_batch` moves with its batch (None: leave it)."""

    clock_s: float | None
    ack: tuple[str, int] | None
    """(process, tick), checked by `rules.check_ack`."""

    def keys(self, keys: Keys) -> list[str]:
        """The keys the step reads and writes: the clock's, then the ack's."""
        clock = [] if self.clock_s is None else [keys.clock]
        return clock + ([] if self.ack is None else [keys.ack(self.ack[0])])


class _CommitReads(NamedTuple):
    """What `_commit` read: each in the order of the ids it was read for."""

    committed: bool
    """The batch was committed before."""
    requests: list[RequestRecord | None]
    revisions: list[int | None]
    clock_s: float | None
    tick: int | None
    """The stored ack of the step's process."""


class RedisFleetStore:
    """A `FleetStore` in Redis, under `prefix` (see `services.state.keys` for the layout).

    `memo_entries` bounds each of the two decode memos (vehicles, requests; see the module).
    """

    def __init__(
        self,
        client: redis.Redis,
        *,
        prefix: str = DEFAULT_PREFIX,
        max_attempts: int = 16,
        memo_entries: int = DEFAULT_MEMO_ENTRIES,
    ) -> None:
        if max_attempts < 1:
            raise ValueError(f"max_attempts={max_attempts!r}: must be >= 1")
        if memo_entries < 1:
            raise ValueError(f"memo_entries={memo_entries!r}: must be >= 1")
        self._r = client
        self.keys = Keys(prefix)
        self._max_attempts = max_attempts
        self._encoder = client.get_encoder()
        self._vehicle_memo = _DecodeMemo(VehicleRecord.from_json, memo_entries)
        self._request_memo = _DecodeMemo(RequestRecord.from_json, memo_entries)
        self._fleet: dict[VehicleId, VehicleRecord] = {}
        """The fleet cache: the last record of each vehicle this store read or wrote."""

    def _as_read(self, text: str) -> Any:
        """`text` as a read returns it once stored (bytes unless the client decodes responses):
        the memo key under which a write files the record it decoded for the next read."""
        return text if self._encoder.decode_responses else self._encoder.encode(text)

    def _atomic(
        self, what: str, watch: Sequence[str], body: Callable[[Pipeline], tuple[T, Writer | None]]
    ) -> T:
        """WATCH `watch`, let `body` read (and raise), then EXEC its writer if it returned one."""
        for _ in range(self._max_attempts):
            with self._r.pipeline(transaction=True) as pipe:
                try:
                    pipe.watch(*watch)
                    result, write = body(pipe)
                    if write is not None:
                        pipe.multi()
                        write(pipe)
                        pipe.execute()
                    return result
                except WatchError:
                    continue  # someone else wrote a key we read: read again, check again
        raise WriteConflict(
            f"{what}: gave up after {self._max_attempts} attempts; "
            f"other clients kept writing the keys it reads ({', '.join(watch[:4])})"
        )

    # -- requests --------------------------------------------------------------------------------

    @_backend
    def next_request_id(self) -> RequestId:
        return RequestId(int(self._r.incr(self.keys.request_counter)) - 1)

    @_backend
    def next_request_ids(self, count: int) -> list[RequestId]:
        rules.check_count("count", count)
        if count == 0:
            return []
        end = int(self._r.incrby(self.keys.request_counter, count))
        return [RequestId(i) for i in range(end - count, end)]

    @_backend
    def add_request(self, record: RequestRecord) -> tuple[RequestRecord, bool]:
        return self._add_requests([record], "add_request")[0]

    @_backend
    def add_requests(self, records: Sequence[RequestRecord]) -> list[tuple[RequestRecord, bool]]:
        return self._add_requests(records, "add_requests")

    def _add_requests(
        self, records: Sequence[RequestRecord], what: str
    ) -> list[tuple[RequestRecord, bool]]:
        """One transaction: WATCH the records' client and request keys, plan, write the new."""
        new = [self._new_request(r) for r in records]
        if not new:
            return []  # WATCH needs a key
        keys = self.keys
        client_ids = list(dict.fromkeys(r.client_request_id for r, _ in new))
        request_ids = list(dict.fromkeys(r.id for r, _ in new))
        watch = [*map(keys.client, client_ids), *map(keys.request, request_ids)]

        def body(pipe: Pipeline) -> tuple[list[tuple[RequestRecord, bool]], Writer | None]:
            stored_by_client, stored_ids = self._stored_for_new(client_ids, request_ids)
            results = rules.plan_new_requests([r for r, _ in new], stored_by_client, stored_ids)
            writes = [rt for rt, (_, created) in zip(new, results, strict=True) if created]
            if not writes:
                return results, None

            def write(p: Pipeline) -> None:
                for record, text in writes:
                    self._queue_request(p, record, text, None)
                    p.set(keys.client(record.client_request_id), int(record.id))

            return results, write

        return self._atomic(what, watch, body)

    def _new_request(self, record: RequestRecord) -> tuple[RequestRecord, str]:
        """`record` checked as `add_request` checks it and as it will be stored; its text."""
        rules.check_new_request(record)
        text = record.to_json()
        return self._request_memo(self._as_read(text)), text

    def _stored_for_new(
        self, client_ids: Sequence[str], request_ids: Sequence[RequestId]
    ) -> tuple[dict[str, RequestRecord], set[RequestId]]:
        """The stored record of each of `client_ids` stored, and which of `request_ids` are.

        Reads after the caller's WATCH, on another connection: one round trip, two if some
        client ids are stored.
        """
        keys = self.keys
        with self._r.pipeline(transaction=False) as reads:
            for cid in client_ids:
                reads.get(keys.client(cid))
            for rid in request_ids:
                reads.exists(keys.request(rid))
            results = reads.execute()
        n = len(client_ids)
        stored_ids = {rid for rid, found in zip(request_ids, results[n:], strict=True) if found}
        known = [(c, r) for c, r in zip(client_ids, results[:n], strict=True) if r is not None]
        if not known:
            return {}, stored_ids
        with self._r.pipeline(transaction=False) as reads:
            for _, rid in known:
                reads.hget(keys.request(_int(rid)), "json")
            texts = reads.execute()
        stored = {}
        for (cid, rid), text in zip(known, texts, strict=True):
            if text is None:
                raise StoreError(f"client_request_id={cid!r}: request {_text(rid)} lost")
            stored[cid] = self._request_memo(text)
        return stored, stored_ids

    @_backend
    def get_request(self, request_id: RequestId) -> RequestRecord:
        text = self._r.hget(self.keys.request(request_id), "json")
        if text is None:
            raise UnknownRequest(request_id)
        return self._request_memo(text)

    @_backend
    def get_requests(self, request_ids: Sequence[RequestId]) -> list[RequestRecord]:
        ids = list(request_ids)
        if not ids:
            return []
        with self._r.pipeline(transaction=True) as p:  # MULTI: one round trip, one snapshot
            for rid in ids:
                p.hget(self.keys.request(rid), "json")
            texts = p.execute()
        for rid, text in zip(ids, texts, strict=True):
            if text is None:
                raise UnknownRequest(rid, "get_requests: ")
        return [self._request_memo(t) for t in texts]

    @_backend
    def set_request_status(self, update: StatusUpdate) -> RequestRecord:
        keys = self.keys
        request_key = keys.request(update.request_id)
        watch = [request_key]
        if update.vehicle_id is not None:
            watch.append(keys.vehicle(update.vehicle_id))

        def body(pipe: Pipeline) -> tuple[RequestRecord, Writer | None]:
            text = pipe.hget(request_key, "json")
            if text is None:
                raise UnknownRequest(update.request_id)
            record = self._request_memo(text)
            new = rules.apply_update(
                record, update, vehicle_known=lambda vid: bool(pipe.exists(keys.vehicle(vid)))
            )
            if new is None:
                return record, None
            new_text = new.to_json()

            def write(p: Pipeline) -> None:
                self._queue_request(p, new, new_text, record.status)

            return self._request_memo(self._as_read(new_text)), write

        return self._atomic("set_request_status", watch, body)

    @_backend
    def requests(self, status: RequestStatus) -> list[RequestRecord]:
        status = RequestStatus(status)
        ids = self._r.zrange(self.keys.requests_in(status.value), 0, -1)
        if not ids:
            return []
        with self._r.pipeline(transaction=True) as p:  # MULTI: one snapshot of the records
            for rid in ids:
                p.hget(self.keys.request(_int(rid)), "json")
            texts = p.execute()
        records = [self._request_memo(t) for t in texts if t is not None]
        # a record that changed status between ZRANGE and EXEC is no longer in `status`
        return [r for r in records if r.status is status]

    @_backend
    def find_request(self, client_request_id: str) -> RequestRecord | None:
        rid = self._r.get(self.keys.client(client_request_id))
        if rid is None:
            return None
        text = self._r.hget(self.keys.request(_int(rid)), "json")
        if text is None:
            raise StoreError(f"client_request_id={client_request_id!r}: request {_text(rid)} lost")
        return self._request_memo(text)

    def _queue_request(
        self, p: Pipeline, record: RequestRecord, text: str, old: RequestStatus | None
    ) -> None:
        keys, rid = self.keys, int(record.id)
        fields: dict[Any, Any] = {
            "json": text,
            "status": record.status.value,
            "client_request_id": record.client_request_id,
        }
        p.hset(keys.request(rid), mapping=fields)
        if old is not None and old is not record.status:
            p.zrem(keys.requests_in(old.value), rid)
        p.zadd(keys.requests_in(record.status.value), {str(rid): rid})

    # -- vehicles --------------------------------------------------------------------------------

    @_backend
    def upsert_vehicle(self, record: VehicleRecord) -> VehicleRecord:
        keys = self.keys
        vehicle_key = keys.vehicle(record.id)

        def body(pipe: Pipeline) -> tuple[VehicleRecord, Writer | None]:
            stored = self._vehicle_memo.or_none(pipe.get(vehicle_key))
            new = rules.next_revision(stored, record, create=True)
            text = new.to_json()

            def write(p: Pipeline) -> None:
                p.set(vehicle_key, text)
                p.hset(keys.vehicle_revisions, str(int(new.id)), new.revision)
                p.zadd(keys.vehicles, {str(int(record.id)): int(record.id)})

            return self._vehicle_memo(self._as_read(text)), write

        written = self._atomic("upsert_vehicle", [vehicle_key, keys.vehicle_revisions], body)
        self._remember([written])
        return written

    @_backend
    def get_vehicle(self, vehicle_id: VehicleId) -> VehicleRecord:
        """One GET, as before the fleet cache (checking the cache would take a round trip of
        its own); the record read goes into the cache for the next `vehicles()`."""
        stored = self._vehicle_memo.or_none(self._r.get(self.keys.vehicle(vehicle_id)))
        if stored is None:
            raise UnknownVehicle(vehicle_id)
        self._remember([stored])
        return stored

    @_backend
    def vehicles(self) -> list[VehicleRecord]:
        for _ in range(FLEET_READ_ATTEMPTS):
            fleet = self._fleet_by_revision()
            if fleet is not None:
                return fleet
        return self._fleet_snapshot()

    def _fleet_by_revision(self) -> list[VehicleRecord] | None:
        """Every vehicle as stored at one MULTI (the ids and their revisions), fetching only the
        records the fleet cache lacks at those revisions; None if a record fetched after that
        MULTI had been rewritten meanwhile (the cache keeps it; the caller reads again).

        Two round trips (one if nothing changed since this store last saw the fleet): ZRANGE +
        HGETALL of `{p}:vehicle_revisions` in one MULTI, then one MGET of the changed records.
        """
        ids, revisions = self._fleet_revisions()
        known = {vid: self._fleet.get(vid) for vid in ids}
        changed = [vid for vid, r in known.items() if r is None or r.revision != revisions[vid]]
        known.update(self._fetch_vehicles(changed))
        # one entry per vehicle in the zset: a vehicle no longer there leaves the cache
        self._fleet = {vid: r for vid, r in known.items() if r is not None}
        fleet = [r for vid in ids if (r := known[vid]) is not None and r.revision == revisions[vid]]
        return fleet if len(fleet) == len(ids) else None

    def _fleet_revisions(self) -> tuple[list[VehicleId], dict[VehicleId, int | None]]:
        """The vehicle ids in id order and each one's stored revision, of one moment (MULTI)."""
        keys = self.keys
        with self._r.pipeline(transaction=True) as p:
            p.zrange(keys.vehicles, 0, -1)
            p.hgetall(keys.vehicle_revisions)
            raw_ids, raw_revisions = p.execute()
        ids = [VehicleId(_int(v)) for v in raw_ids]
        stored = {_int(k): _int(r) for k, r in raw_revisions.items()}
        return ids, {vid: stored.get(vid) for vid in ids}

    def _fetch_vehicles(self, vehicle_ids: Sequence[VehicleId]) -> dict[VehicleId, VehicleRecord]:
        """The stored records of `vehicle_ids` (one MGET; none for []), by id; a missing one
        is left out."""
        if not vehicle_ids:
            return {}
        texts = self._r.mget([self.keys.vehicle(v) for v in vehicle_ids])
        found = zip(vehicle_ids, texts, strict=True)
        return {vid: self._vehicle_memo(t) for vid, t in found if t is not None}

    def _fleet_snapshot(self) -> list[VehicleRecord]:
        """Every vehicle by one MGET of every record inside a MULTI (the read before the fleet
        cache, made a snapshot): WATCH the id zset, ZRANGE, then MULTI/MGET/EXEC, so a vehicle
        added in between aborts the EXEC and the read starts again."""
        keys = self.keys
        for _ in range(self._max_attempts):
            with self._r.pipeline(transaction=True) as pipe:
                try:
                    pipe.watch(keys.vehicles)
                    ids = pipe.zrange(keys.vehicles, 0, -1)
                    if not ids:
                        self._fleet = {}
                        return []
                    pipe.multi()
                    pipe.mget([keys.vehicle(_int(v)) for v in ids])
                    (texts,) = pipe.execute()
                except WatchError:
                    continue
            fleet = [self._vehicle_memo(t) for t in texts if t is not None]
            self._fleet = {r.id: r for r in fleet}
            return fleet
        raise WriteConflict(
            f"vehicles: gave up after {self._max_attempts} attempts; "
            f"other clients kept adding vehicles to {keys.vehicles}"
        )

    def _remember(self, records: Iterable[VehicleRecord]) -> None:
        """File records as stored (read, or written by this store) in the fleet cache: each is
        the stored state of its (id, revision), whatever was written since."""
        for record in records:
            self._fleet[record.id] = record

    # -- one batch's results ---------------------------------------------------------------------

    @_backend
    def commit_batch(
        self,
        batch_no: int,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        requests: Sequence[StatusUpdate] = (),
        clock_s: float | None = None,
        ack: tuple[str, int] | None = None,
    ) -> bool:
        rules.check_count("batch_no", batch_no)
        step = _Step(clock_s, rules.check_ack(ack))
        return self._commit(self.keys.batch(batch_no), vehicles, requests, "commit_batch", step)

    @_backend
    def commit_updates(
        self,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        requests: Sequence[StatusUpdate] = (),
    ) -> None:
        if vehicles or requests:  # WATCH needs a key
            self._commit(None, vehicles, requests, "commit_updates", _Step(None, None))

    def _commit(
        self,
        batch_key: str | None,
        vehicles: Sequence[VehicleRecord],
        requests: Sequence[StatusUpdate],
        what: str,
        step: _Step,
    ) -> bool:
        """One atomic write of vehicles and status changes; with `batch_key`, once only; with
        `step`, the clock and ack too (also when the batch was committed before).

        The vehicles' revisions are checked against `{p}:vehicle_revisions`, the one key every
        vehicle write changes: WATCHing it (not one key per vehicle) makes any vehicle written
        after our read abort our EXEC, and the records themselves need not be read or decoded.
        The records written go into the fleet cache once the EXEC went through.
        """
        keys = self.keys
        vehicle_ids, request_ids = rules.batch_keys(vehicles, requests)
        request_keys = [keys.request(r) for r in request_ids]
        batch_watch = [] if batch_key is None else [batch_key]
        watch = [*batch_watch, *request_keys, *step.keys(keys)]
        if vehicle_ids:
            watch.append(keys.vehicle_revisions)

        def body(pipe: Pipeline) -> tuple[tuple[bool, list[VehicleRecord]], Writer | None]:
            stored = self._read_for_commit(batch_key, request_keys, vehicle_ids, step)
            lockstep = rules.plan_lockstep(
                stored.clock_s, step.clock_s, stored.tick, step.ack, context=f"{what}: "
            )
            if stored.committed:
                write_step = self._lockstep_writer(lockstep, step) if lockstep.writes else None
                return (False, []), write_step
            plan = rules.plan_batch(
                dict(zip(vehicle_ids, stored.revisions, strict=True)),
                dict(zip(request_ids, stored.requests, strict=True)),
                vehicles,
                requests,
                context=f"{what}: ",
            )
            vehicle_writes = {keys.vehicle(v.id): v.to_json() for v in plan.vehicles}
            new_revisions: dict[Any, Any] = {str(int(v.id)): v.revision for v in plan.vehicles}
            request_writes = [(r, r.to_json(), old) for old, r in plan.requests]
            written = [self._vehicle_memo(self._as_read(t)) for t in vehicle_writes.values()]
            write_step = self._lockstep_writer(lockstep, step)

            def write(p: Pipeline) -> None:
                if vehicle_writes:
                    p.mset(vehicle_writes)
                    p.hset(keys.vehicle_revisions, mapping=new_revisions)
                for record, text, old in request_writes:
                    self._queue_request(p, record, text, old)
                for key in batch_watch:
                    p.set(key, "1")
                write_step(p)

            return (True, written), write

        committed, written = self._atomic(what, watch, body)
        self._remember(written)
        return committed

    def _read_for_commit(
        self,
        batch_key: str | None,
        request_keys: Sequence[str],
        vehicle_ids: Sequence[VehicleId],
        step: _Step,
    ) -> _CommitReads:
        """What `_commit` checks, read after its WATCH in one round trip on another connection
        (a change after the WATCH still aborts the EXEC)."""
        keys = self.keys
        with self._r.pipeline(transaction=False) as reads:
            if batch_key is not None:
                reads.exists(batch_key)
            for key in request_keys:
                reads.hget(key, "json")
            if vehicle_ids:
                reads.hmget(keys.vehicle_revisions, [str(int(v)) for v in vehicle_ids])
            for key in step.keys(keys):
                reads.get(key)
            results = iter(reads.execute())
        committed = bool(next(results)) if batch_key is not None else False
        texts = [next(results) for _ in request_keys]
        revisions = next(results) if vehicle_ids else []
        clock = next(results) if step.clock_s is not None else None
        tick = next(results) if step.ack is not None else None
        return _CommitReads(
            committed,
            [self._request_memo.or_none(t) for t in texts],
            [_int_or_none(r) for r in revisions],
            None if clock is None else float(clock),
            _int_or_none(tick),
        )

    def _lockstep_writer(self, lockstep: rules.LockstepPlan, step: _Step) -> Writer:
        """Queues the clock and ack writes `rules.plan_lockstep` asked for (maybe none)."""
        keys = self.keys

        def write(p: Pipeline) -> None:
            if lockstep.clock_s is not None:
                p.set(keys.clock, repr(lockstep.clock_s))
            if lockstep.tick is not None and step.ack is not None:
                p.set(keys.ack(step.ack[0]), lockstep.tick)

        return write

    # -- clock and lockstep ----------------------------------------------------------------------

    @_backend
    def get_clock(self) -> float | None:
        value = self._r.get(self.keys.clock)
        return None if value is None else float(value)

    @_backend
    def set_clock(self, now_s: float) -> None:
        key = self.keys.clock

        def body(pipe: Pipeline) -> tuple[None, Writer | None]:
            value = pipe.get(key)
            new = rules.next_clock(None if value is None else float(value), now_s)
            if new is None:
                return None, None
            return None, lambda p: p.set(key, repr(new))

        self._atomic("set_clock", [key], body)

    @_backend
    def ack_tick(self, process: str, tick: int) -> None:
        key = self.keys.ack(rules.check_process(process))

        def body(pipe: Pipeline) -> tuple[None, Writer | None]:
            value = pipe.get(key)
            new = rules.next_ack(process, None if value is None else int(value), tick)
            if new is None:
                return None, None
            return None, lambda p: p.set(key, new)

        self._atomic("ack_tick", [key], body)

    @_backend
    def acked_tick(self, process: str) -> int | None:
        value = self._r.get(self.keys.ack(rules.check_process(process)))
        return None if value is None else int(value)

    # -- repositioning orders --------------------------------------------------------------------

    @_backend
    def push_orders(self, tick: int, orders: Iterable[OrderLike]) -> bool:
        stream_id = rules.orders_stream_id(tick)
        text = orders_to_json(orders)
        stream = self.keys.orders

        def body(pipe: Pipeline) -> tuple[bool, Writer | None]:
            if pipe.xrange(stream, stream_id, stream_id):
                return False, None
            last = pipe.xrevrange(stream, count=1)
            last_tick = rules.parse_stream_id(_text(last[0][0]))[0] if last else None
            rules.check_push_tick(tick, last_tick)
            return True, lambda p: p.xadd(stream, {"tick": tick, "orders": text}, id=stream_id)

        return self._atomic("push_orders", [stream], body)

    @_backend
    def read_orders(self, after_id: str | None = None) -> list[OrderBatch]:
        after = self.orders_cursor() if after_id is None else after_id
        rules.parse_stream_id(after)
        entries: Any = self._r.xrange(self.keys.orders, min=f"({after}", max="+")
        batches = []
        for entry_id, raw in entries:
            fields = {_text(k): v for k, v in raw.items()}
            batches.append(
                OrderBatch(_text(entry_id), int(fields["tick"]), orders_from_json(fields["orders"]))
            )
        return batches

    @_backend
    def ack_orders(self, stream_id: str) -> None:
        position = rules.parse_stream_id(stream_id)
        keys = self.keys

        def body(pipe: Pipeline) -> tuple[None, Writer | None]:
            if not pipe.xrange(keys.orders, stream_id, stream_id):
                raise ValueError(f"ack_orders: stream_id={stream_id!r} is not in the orders stream")
            current = pipe.get(keys.orders_cursor)
            if current is not None and position <= rules.parse_stream_id(_text(current)):
                return None, None
            return None, lambda p: p.set(keys.orders_cursor, stream_id)

        self._atomic("ack_orders", [keys.orders_cursor], body)

    @_backend
    def orders_cursor(self) -> str:
        value = self._r.get(self.keys.orders_cursor)
        return rules.START_CURSOR if value is None else _text(value)

    # -- health ----------------------------------------------------------------------------------

    @_backend
    def heartbeat(self, process: str, *, ttl_s: float) -> None:
        ttl_ms = max(1, round(rules.check_ttl(ttl_s) * 1000.0))
        self._r.set(self.keys.health(rules.check_process(process)), "1", px=ttl_ms)

    @_backend
    def alive(self, process: str) -> bool:
        return bool(self._r.exists(self.keys.health(rules.check_process(process))))


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _int(value: Any) -> int:
    return int(_text(value))


def _int_or_none(value: Any) -> int | None:
    return None if value is None else _int(value)
