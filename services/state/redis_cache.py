"""The Redis store's read-through caches: the fleet (`vehicles()`) and requests (`get_requests`).

Each `RedisFleetStore` holds one of each, keeps in it the last record of each vehicle or request
it read or wrote, and reads through it: first the stored revisions (one round trip), then only
the records whose revision differs from the cached one. This module, `redis_store`,
`redis_control` and `redis_tx` are the only modules that import redis.

Revisions: every write of a record also writes its revision to a hash of the revisions
(`{p}:vehicle_revisions`, `{p}:request_revisions`) in the same MULTI, and a record's revision
only goes up (stored + 1 on every write, checked under WATCH; see `services.state.redis_tx`), so
an (id, revision) pair names one stored state. A cached record at the revision the hash holds is
the stored record, and needs no fetch.

Race rule: a record fetched after the revisions were read, that carries another revision than
they said, was rewritten in between; taking it with the cached records would give a state that
never was. The read starts again (`FLEET_READ_ATTEMPTS`, `REQUEST_READ_ATTEMPTS`; the cache
keeps the fetched record, at its own revision), then falls back to one read of every record
inside a MULTI. Either way the answer is every record as of one moment.

The pairs are unique within a run's keys: a store must not outlive the deletion and re-creation
of its prefix's keys, or a record re-created at a cached revision is not seen. Requests written
by code older than `{p}:request_revisions` have no revision: they are read (fetched) each time,
never cached, until their next write gives them revision 1. (A writer that rewrites a request
without its revision, i.e. older code running beside this one, is not supported.)
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence

import redis
from redis.exceptions import WatchError

from services.ids import RequestId, VehicleId
from services.state.keys import Keys
from services.state.protocol import UnknownRequest, WriteConflict
from services.state.records import RequestRecord, VehicleRecord
from services.state.redis_codec import DecodeMemo, int_or_none, to_int

FLEET_READ_ATTEMPTS = 3
"""`vehicles()` reads by revision this many times before one full snapshot read: an attempt
fails only if a record it fetched was rewritten between its two round trips."""
REQUEST_READ_ATTEMPTS = 3
"""`get_requests` reads by revision this many times before one full snapshot read (as
`FLEET_READ_ATTEMPTS`)."""
DEFAULT_REQUEST_CACHE_ENTRIES = 65_536
"""Requests a request cache holds: far above the live requests a dispatcher reads each batch,
so it is emptied about once per 65,536 distinct requests read or written (~1 KB an entry)."""


class FleetCache:
    """The last record of each vehicle a store read or wrote; `read()` is `vehicles()`.

    Two round trips a read (one if nothing changed since this store last saw the fleet): ZRANGE
    of `{p}:vehicles` + HGETALL of `{p}:vehicle_revisions` in one MULTI (a few KB for a fleet of
    hundreds), then one MGET of the changed records. Iterating gives the cached vehicle ids.
    """

    def __init__(
        self, client: redis.Redis, keys: Keys, memo: DecodeMemo[VehicleRecord], max_attempts: int
    ) -> None:
        self._r = client
        self._keys = keys
        self._memo = memo
        self._max_attempts = max_attempts
        self._records: dict[VehicleId, VehicleRecord] = {}

    def __iter__(self) -> Iterator[VehicleId]:
        return iter(list(self._records))

    def remember(self, records: Iterable[VehicleRecord]) -> None:
        """File records as stored (read, or written by this store): each is the stored state
        of its (id, revision), whatever was written since."""
        for record in records:
            self._records[record.id] = record

    def read(self) -> list[VehicleRecord]:
        """Every stored vehicle in id order, as of one moment."""
        for _ in range(FLEET_READ_ATTEMPTS):
            fleet = self._by_revision()
            if fleet is not None:
                return fleet
        return self._snapshot()

    def _by_revision(self) -> list[VehicleRecord] | None:
        """Every vehicle as stored at one MULTI (the ids and their revisions), fetching only the
        records the cache lacks at those revisions; None if a record fetched after that MULTI
        had been rewritten meanwhile (the cache keeps it; the caller reads again)."""
        ids, revisions = self._revisions()
        known = {vid: self._records.get(vid) for vid in ids}
        changed = [vid for vid, r in known.items() if r is None or r.revision != revisions[vid]]
        known.update(self._fetch(changed))
        # one entry per vehicle in the zset: a vehicle no longer there leaves the cache
        self._records = {vid: r for vid, r in known.items() if r is not None}
        fleet = [r for vid in ids if (r := known[vid]) is not None and r.revision == revisions[vid]]
        return fleet if len(fleet) == len(ids) else None

    def _revisions(self) -> tuple[list[VehicleId], dict[VehicleId, int | None]]:
        """The vehicle ids in id order and each one's stored revision, of one moment (MULTI)."""
        keys = self._keys
        with self._r.pipeline(transaction=True) as p:
            p.zrange(keys.vehicles, 0, -1)
            p.hgetall(keys.vehicle_revisions)
            raw_ids, raw_revisions = p.execute()
        ids = [VehicleId(to_int(v)) for v in raw_ids]
        stored = {to_int(k): to_int(r) for k, r in raw_revisions.items()}
        return ids, {vid: stored.get(vid) for vid in ids}

    def _fetch(self, vehicle_ids: Sequence[VehicleId]) -> dict[VehicleId, VehicleRecord]:
        """The stored records of `vehicle_ids` (one MGET; none for []), by id; a missing one
        is left out."""
        if not vehicle_ids:
            return {}
        texts = self._r.mget([self._keys.vehicle(v) for v in vehicle_ids])
        found = zip(vehicle_ids, texts, strict=True)
        return {vid: self._memo(t) for vid, t in found if t is not None}

    def _snapshot(self) -> list[VehicleRecord]:
        """Every vehicle by one MGET of every record inside a MULTI (the read before the fleet
        cache, made a snapshot): WATCH the id zset, ZRANGE, then MULTI/MGET/EXEC, so a vehicle
        added in between aborts the EXEC and the read starts again."""
        keys = self._keys
        for _ in range(self._max_attempts):
            with self._r.pipeline(transaction=True) as pipe:
                try:
                    pipe.watch(keys.vehicles)
                    ids = pipe.zrange(keys.vehicles, 0, -1)
                    if not ids:
                        self._records = {}
                        return []
                    pipe.multi()
                    pipe.mget([keys.vehicle(to_int(v)) for v in ids])
                    (texts,) = pipe.execute()
                except WatchError:
                    continue
            fleet = [self._memo(t) for t in texts if t is not None]
            self._records = {r.id: r for r in fleet}
            return fleet
        raise WriteConflict(
            f"vehicles: gave up after {self._max_attempts} attempts; "
            f"other clients kept adding vehicles to {keys.vehicles}"
        )


class RequestCache:
    """Request id -> (revision, record) of the last state of each request a store read or
    wrote; `read(ids)` is `get_requests(ids)`.

    One round trip a read if none of the requests changed since this store last read or wrote
    them (an HMGET of `{p}:request_revisions`), else two: then one pipeline of an HMGET of json
    and revision per changed request. That pipeline needs no MULTI: json and revision come from
    one hash in one command, and a fetched revision equal to the one the first HMGET gave shows
    the record is the one of that moment, like every cached record served.

    Bounded like `DecodeMemo`: at `max_entries` it is emptied before a new id goes in. Each step
    is one dict operation, so threads may share it (at worst an entry is replaced by an older
    state of its request, which only costs a fetch).
    """

    def __init__(
        self, client: redis.Redis, keys: Keys, memo: DecodeMemo[RequestRecord], max_entries: int
    ) -> None:
        self._r = client
        self._keys = keys
        self._memo = memo
        self._max_entries = max_entries
        self._entries: dict[RequestId, tuple[int, RequestRecord]] = {}

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, request_id: RequestId, revision: int | None) -> RequestRecord | None:
        """The cached record of `request_id` if it is at `revision`, else None."""
        entry = self._entries.get(request_id)
        if entry is None or revision is None or entry[0] != revision:
            return None
        return entry[1]

    def put(self, request_id: RequestId, revision: int | None, record: RequestRecord) -> None:
        """File `record` as the stored state of `request_id` at `revision` (read, or written by
        this store; None: stored without a revision, not cached)."""
        if revision is None:
            return
        if len(self._entries) >= self._max_entries and request_id not in self._entries:
            self._entries.clear()
        self._entries[request_id] = (revision, record)

    def read(self, request_ids: Sequence[RequestId]) -> list[RequestRecord]:
        """The records of `request_ids` in the order given, as of one moment; `UnknownRequest`
        names the first unknown id."""
        ids = list(request_ids)
        if not ids:
            return []
        unique = list(dict.fromkeys(ids))
        for _ in range(REQUEST_READ_ATTEMPTS):
            found = self._by_revision(unique)
            if found is not None:
                return [found[rid] for rid in ids]
        found = self._snapshot(unique)
        return [found[rid] for rid in ids]

    def _by_revision(
        self, request_ids: Sequence[RequestId]
    ) -> dict[RequestId, RequestRecord] | None:
        """The records of `request_ids` (distinct) as stored at one HMGET of their revisions,
        fetching only those the cache lacks at those revisions; None if a record fetched after
        the HMGET had been rewritten meanwhile (the cache keeps it; the caller reads again)."""
        revisions = dict(zip(request_ids, self._revisions(request_ids), strict=True))
        found = {rid: self.get(rid, rev) for rid, rev in revisions.items()}
        changed = [rid for rid, record in found.items() if record is None]
        raced = False
        for rid, (record, revision) in zip(changed, self._fetch(changed), strict=True):
            if revision != revisions[rid]:
                raced = True  # written after the HMGET
            elif record is None:  # no revision at either read, and no record: no such request
                raise UnknownRequest(rid, "get_requests: ")
            found[rid] = record
        if raced:
            return None
        return {rid: record for rid, record in found.items() if record is not None}

    def _revisions(self, request_ids: Sequence[RequestId]) -> list[int | None]:
        """The stored revision of each of `request_ids` (None: unknown, or stored without one),
        by one HMGET of `{p}:request_revisions`."""
        raw = self._r.hmget(self._keys.request_revisions, [str(int(r)) for r in request_ids])
        return [int_or_none(r) for r in raw]

    def _fetch(
        self, request_ids: Sequence[RequestId], *, snapshot: bool = False
    ) -> list[tuple[RequestRecord | None, int | None]]:
        """The stored record and revision of each of `request_ids` (None: not stored), by one
        pipeline (none for []), inside a MULTI if `snapshot`; each record read is cached."""
        if not request_ids:
            return []
        keys = self._keys
        with self._r.pipeline(transaction=snapshot) as p:
            for rid in request_ids:
                p.hmget(keys.request(rid), ["json", "revision"])
            rows = p.execute()
        fetched = []
        for rid, (text, raw_revision) in zip(request_ids, rows, strict=True):
            record, revision = self._memo.or_none(text), int_or_none(raw_revision)
            if record is not None:
                self.put(rid, revision, record)
            fetched.append((record, revision))
        return fetched

    def _snapshot(self, request_ids: Sequence[RequestId]) -> dict[RequestId, RequestRecord]:
        """The records of `request_ids` (distinct) by one MULTI of all of them: the read before
        the request cache, made to fill it."""
        found = {}
        fetched = self._fetch(request_ids, snapshot=True)
        for rid, (record, _) in zip(request_ids, fetched, strict=True):
            if record is None:
                raise UnknownRequest(rid, "get_requests: ")
            found[rid] = record
        return found
