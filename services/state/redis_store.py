"""`RedisFleetStore`: the fleet store shared by the dispatcher, repositioner and replay client.

It takes the client it is given and never creates one, so the caller owns the connection (and
closes it). Key names live in `services.state.keys`. The store is this module's class and its
public methods; it holds parts kept in modules of their own:

    redis_tx     the transactions: the WATCH/MULTI/EXEC retry loop, the reads a write checks,
                 the writes it queues (and the request revisions every write keeps), the two
                 transactions of many records (`add_requests`, the batch commit)
    redis_cache  the fleet cache behind `vehicles()`, the request cache behind `get_requests`
    redis_codec  the decode memos (a record read again unchanged is not decoded again), and
                 bytes-or-str responses to values
    redis_control  the base class: clock, lockstep acks, orders stream, run settings, health

This module, `redis_control`, `redis_tx` and `redis_cache` are the only modules that import
redis.

Every write is one optimistic transaction (`redis_tx`); the checks are the functions of
`services.state.rules` that the memory store runs too. Records a write stored or a read returned
go into the caches, so the next `vehicles()` or `get_requests` fetches only what another client
changed since. Responses may be bytes or str (either `decode_responses` setting works). Redis
errors are re-raised as `BackendError`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import redis
from redis.client import Pipeline

from services.ids import RequestId, VehicleId
from services.state import rules
from services.state.keys import DEFAULT_PREFIX, Keys
from services.state.protocol import StoreError, UnknownRequest, UnknownVehicle
from services.state.records import (
    RequestRecord,
    RequestStatus,
    StatusUpdate,
    VehicleRecord,
)
from services.state.redis_cache import DEFAULT_REQUEST_CACHE_ENTRIES, FleetCache, RequestCache
from services.state.redis_codec import DEFAULT_MEMO_ENTRIES, DecodeMemo, int_or_none, text, to_int
from services.state.redis_control import RedisControl, backend
from services.state.redis_tx import (
    REQUEST_FIELDS,
    RequestWrite,
    Step,
    Transactions,
    Writer,
    queue_requests,
    request_write,
)
from services.state.tokens import RedisTokenStore


class RedisFleetStore(RedisControl):
    """A `FleetStore` in Redis, under `prefix` (see `services.state.keys` for the layout).

    `max_attempts` bounds the retries of a transaction (`WriteConflict` after), `memo_entries`
    each of the two decode memos (vehicles, requests), `request_cache_entries` the request cache.
    """

    def __init__(
        self,
        client: redis.Redis,
        *,
        prefix: str = DEFAULT_PREFIX,
        max_attempts: int = 16,
        memo_entries: int = DEFAULT_MEMO_ENTRIES,
        request_cache_entries: int = DEFAULT_REQUEST_CACHE_ENTRIES,
    ) -> None:
        for name, value in [
            ("max_attempts", max_attempts),
            ("memo_entries", memo_entries),
            ("request_cache_entries", request_cache_entries),
        ]:
            if value < 1:
                raise ValueError(f"{name}={value!r}: must be >= 1")
        self._r = client
        self.keys = Keys(prefix)
        encoder = client.get_encoder()
        as_read: Callable[[str], Any] = str if encoder.decode_responses else encoder.encode
        self._vehicle_memo = DecodeMemo(VehicleRecord.from_json, memo_entries, as_read)
        self._request_memo = DecodeMemo(RequestRecord.from_json, memo_entries, as_read)
        self._fleet = FleetCache(client, self.keys, self._vehicle_memo, max_attempts)
        self._request_cache = RequestCache(
            client, self.keys, self._request_memo, request_cache_entries
        )
        self.tokens = RedisTokenStore(client)
        self._tx = Transactions(
            client, self.keys, (self._vehicle_memo, self._request_memo), max_attempts
        )

    # -- requests --------------------------------------------------------------------------------

    @backend
    def next_request_id(self) -> RequestId:
        if self._tx.incarnation is not None:
            return self._reserve_ids(1)[0]
        return RequestId(int(self._r.incr(self.keys.request_counter)) - 1)

    @backend
    def next_request_ids(self, count: int) -> list[RequestId]:
        rules.check_count("count", count)
        if count == 0:
            return []
        if self._tx.incarnation is not None:
            return self._reserve_ids(count)
        end = int(self._r.incrby(self.keys.request_counter, count))
        return [RequestId(i) for i in range(end - count, end)]

    def _reserve_ids(self, count: int) -> list[RequestId]:
        """`count` ids in a transaction that checks the run first: a store that lost the run
        does not hand out ids from 0 again."""
        key = self.keys.request_counter

        def body(pipe: Pipeline) -> tuple[list[RequestId], Writer | None]:
            # the counter and the run's incarnation in one round trip, after the WATCH
            with self._r.pipeline(transaction=False) as reads:
                reads.get(key)
                (value,) = self._tx.execute_checked(reads)
            first = int_or_none(value) or 0
            ids = [RequestId(i) for i in range(first, first + count)]
            return ids, lambda p: p.incrby(key, count)

        return self._tx.run("next_request_ids", [key], body, guard_read=False)

    @backend
    def add_request(self, record: RequestRecord) -> tuple[RequestRecord, bool]:
        return self._add_requests([record], "add_request")[0]

    @backend
    def add_requests(self, records: Sequence[RequestRecord]) -> list[tuple[RequestRecord, bool]]:
        return self._add_requests(records, "add_requests")

    def _add_requests(
        self, records: Sequence[RequestRecord], what: str
    ) -> list[tuple[RequestRecord, bool]]:
        """`Transactions.add_requests`, then the records written go into the request cache."""
        new = [self._new_request(r) for r in records]
        if not new:
            return []  # WATCH needs a key
        results, written = self._tx.add_requests(new, what)
        self._remember_requests(written)
        return results

    def _new_request(self, record: RequestRecord) -> RequestWrite:
        """`record` checked as `add_request` checks it, as it will be written and stored."""
        rules.check_new_request(record)
        return request_write(self._request_memo, record, None, None)

    @backend
    def get_request(self, request_id: RequestId) -> RequestRecord:
        found = self._r.hget(self.keys.request(request_id), "json")
        if found is None:
            raise UnknownRequest(request_id)
        return self._request_memo(found)

    @backend
    def get_requests(self, request_ids: Sequence[RequestId]) -> list[RequestRecord]:
        """Through the request cache: one HMGET of the revisions if no request changed."""
        return self._request_cache.read(request_ids)

    @backend
    def set_request_status(self, update: StatusUpdate) -> RequestRecord:
        keys = self.keys
        request_key = keys.request(update.request_id)
        watch = [request_key]
        if update.vehicle_id is not None:
            watch.append(keys.vehicle(update.vehicle_id))

        def body(pipe: Pipeline) -> tuple[tuple[RequestRecord, int | None], Writer | None]:
            found, raw_revision = pipe.hmget(request_key, REQUEST_FIELDS)
            if found is None:
                raise UnknownRequest(update.request_id)
            record, revision = self._request_memo(found), int_or_none(raw_revision)
            new = rules.apply_update(
                record, update, vehicle_known=lambda vid: bool(pipe.exists(keys.vehicle(vid)))
            )
            if new is None:
                return (record, revision), None
            w = request_write(self._request_memo, new, record.status, revision)
            return (w.record, w.revision), lambda p: queue_requests(p, keys, [w])

        record, revision = self._atomic("set_request_status", watch, body)
        self._request_cache.put(record.id, revision, record)
        return record

    @backend
    def requests(self, status: RequestStatus) -> list[RequestRecord]:
        status = RequestStatus(status)
        ids = self._r.zrange(self.keys.requests_in(status.value), 0, -1)
        if not ids:
            return []
        # through the request cache: one HMGET of the revisions when none of them changed
        records = self._request_cache.read([RequestId(to_int(rid)) for rid in ids])
        # a record that changed status between ZRANGE and the read is no longer in `status`
        return [r for r in records if r.status is status]

    @backend
    def find_request(self, client_request_id: str) -> RequestRecord | None:
        rid = self._r.get(self.keys.client(client_request_id))
        if rid is None:
            return None
        found = self._r.hget(self.keys.request(to_int(rid)), "json")
        if found is None:
            raise StoreError(f"client_request_id={client_request_id!r}: request {text(rid)} lost")
        return self._request_memo(found)

    def _remember_requests(self, writes: Iterable[RequestWrite]) -> None:
        """File records this store wrote in the request cache, once their EXEC went through."""
        for w in writes:
            self._request_cache.put(w.record.id, w.revision, w.record)

    # -- vehicles --------------------------------------------------------------------------------

    @backend
    def upsert_vehicle(self, record: VehicleRecord) -> VehicleRecord:
        keys = self.keys
        vehicle_key = keys.vehicle(record.id)

        def body(pipe: Pipeline) -> tuple[VehicleRecord, Writer | None]:
            stored = self._vehicle_memo.or_none(pipe.get(vehicle_key))
            new = rules.next_revision(stored, record, create=True)
            new_text = new.to_json()

            def write(p: Pipeline) -> None:
                p.set(vehicle_key, new_text)
                p.hset(keys.vehicle_revisions, str(int(new.id)), new.revision)
                p.zadd(keys.vehicles, {str(int(record.id)): int(record.id)})

            return self._vehicle_memo.written(new_text), write

        written = self._atomic("upsert_vehicle", [vehicle_key, keys.vehicle_revisions], body)
        self._fleet.remember([written])
        return written

    @backend
    def get_vehicle(self, vehicle_id: VehicleId) -> VehicleRecord:
        """One GET, as before the fleet cache (checking the cache would take a round trip of
        its own); the record read goes into the cache for the next `vehicles()`."""
        stored = self._vehicle_memo.or_none(self._r.get(self.keys.vehicle(vehicle_id)))
        if stored is None:
            raise UnknownVehicle(vehicle_id)
        self._fleet.remember([stored])
        return stored

    @backend
    def vehicles(self) -> list[VehicleRecord]:
        """Through the fleet cache: one MULTI (ZRANGE + HGETALL) if no vehicle changed."""
        return self._fleet.read()

    # -- one batch's results ---------------------------------------------------------------------

    @backend
    def commit_batch(
        self,
        batch_no: int,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        requests: Sequence[StatusUpdate] = (),
        clock_s: float | None = None,
        ack: tuple[str, int] | None = None,
        answer: str | None = None,
        span: tuple[float, float] | None = None,
    ) -> bool:
        rules.check_count("batch_no", batch_no)
        span_text = None if span is None else rules.encode_step(*span)
        step = Step(clock_s, rules.check_ack(ack), span=span_text)
        key = self.keys.batch(batch_no)
        return self._commit(key, vehicles, requests, "commit_batch", step, answer or "1")

    @backend
    def commit_tick(
        self,
        tick: int,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        answer: str,
        cursor: str | None = None,
    ) -> bool:
        rules.check_count("tick", tick)
        if cursor is not None:
            rules.parse_stream_id(cursor)
            # stream entries are never deleted: checked once, before the transaction
            if not self._r.xrange(self.keys.orders, cursor, cursor):
                raise ValueError(f"commit_tick: cursor={cursor!r} is not in the orders stream")
        step = Step(None, None, cursor)
        return self._commit(self.keys.tick(tick), vehicles, (), "commit_tick", step, answer)

    @backend
    def answers(
        self, batch_nos: Sequence[int], ticks: Sequence[int]
    ) -> tuple[list[str | None], list[str | None]]:
        keys = [*map(self.keys.batch, batch_nos), *map(self.keys.tick, ticks)]
        if not keys:
            return [], []
        values = [None if v is None else text(v) for v in self._r.mget(keys)]
        n = len(batch_nos)
        return values[:n], values[n:]

    @backend
    def finish_step(self, now_s: float, from_s: float) -> None:
        keys = self.keys
        step_text = rules.encode_step(from_s, now_s)

        def body(pipe: Pipeline) -> tuple[None, Writer | None]:
            value = pipe.get(keys.clock)
            new = rules.next_clock(None if value is None else float(value), now_s)

            def write(p: Pipeline) -> None:
                if new is not None:
                    p.set(keys.clock, repr(new))
                p.set(keys.step, step_text)

            return None, write

        self._atomic("finish_step", [keys.clock, keys.step], body)

    @backend
    def last_step(self) -> tuple[float, float] | None:
        value = self._r.get(self.keys.step)
        return None if value is None else rules.decode_step(text(value))

    @backend
    def commit_updates(
        self,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        requests: Sequence[StatusUpdate] = (),
    ) -> None:
        if vehicles or requests:  # WATCH needs a key
            self._commit(None, vehicles, requests, "commit_updates", Step(None, None))

    def _commit(
        self,
        batch_key: str | None,
        vehicles: Sequence[VehicleRecord],
        requests: Sequence[StatusUpdate],
        what: str,
        step: Step,
        batch_value: str = "1",
    ) -> bool:
        """`Transactions.commit`, then the records written go into the caches."""
        committed, written, written_requests = self._tx.commit(
            batch_key, vehicles, requests, what, step, batch_value
        )
        self._fleet.remember(written)
        self._remember_requests(written_requests)
        return committed
