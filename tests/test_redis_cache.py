"""The Redis store's read caches: what a store keeps between reads, and when it reads again.

The decode memo (a record's text decoded once, never served once another client rewrote it),
the `vehicles()` fleet cache and the `get_requests` request cache: each fetches only the records
whose revisions changed, never mixes in a write that raced its two round trips (falling back to
one snapshot if writes keep racing), and stays bounded; requests stored without revisions are
read but not cached. Transactions and key layout are tested in test_redis_store.py.

The clients and shared helpers are in redis_helpers.py, their fixtures (`hooked`, `mine`,
`other`, `counted`) in conftest.py.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
import redis
from conftest import delete_prefix
from fleet_records import assign, new_record, to, vehicle
from redis_helpers import (
    Counted,
    HookedRedis,
    _added,
    _count_decodes,
    _fetched,
    _mget_keys,
    _moved,
    _race_mgets,
    _race_revision_reads,
    _setup,
    _text,
)

from services.ids import NodeId, RequestId, VehicleId
from services.state.protocol import IllegalTransition, StaleWrite
from services.state.records import RequestStatus
from services.state.redis_cache import FLEET_READ_ATTEMPTS, REQUEST_READ_ATTEMPTS
from services.state.redis_store import RedisFleetStore

pytestmark = pytest.mark.redis
S = RequestStatus


# -- decode memo ---------------------------------------------------------------------------------


def test_the_memo_never_serves_a_record_another_client_rewrote(
    mine: RedisFleetStore, other: RedisFleetStore
) -> None:
    v0 = _setup(mine)
    mine.upsert_vehicle(vehicle(1))
    decodes = _count_decodes(mine)
    fleet, pending = mine.vehicles(), mine.requests(S.PENDING)
    assert mine.vehicles() == fleet and mine.get_vehicle(VehicleId(0)) is fleet[0]
    assert mine.get_requests([RequestId(0)]) == pending and mine.find_request("c0") is pending[0]
    assert decodes == {"vehicle": 0, "request": 0}  # all decoded when written, kept since
    # another process (its own client and store) rewrites vehicle 0 and request 0
    moved = other.upsert_vehicle(replace(v0, plan=replace(v0.plan, node=NodeId(5))))
    cancelled = other.set_request_status(to(0, S.CANCELLED, 110.0))
    assert mine.get_vehicle(VehicleId(0)) == moved
    assert mine.vehicles() == [moved, fleet[1]]
    assert mine.get_request(RequestId(0)) == cancelled
    assert mine.get_requests([RequestId(0)]) == [cancelled] == mine.requests(S.CANCELLED)
    assert mine.find_request("c0") == cancelled and mine.requests(S.PENDING) == []
    assert decodes == {"vehicle": 1, "request": 1}  # each new text once
    # a write from the memo's own store after that starts from the new records
    with pytest.raises(IllegalTransition, match="illegal transition cancelled -> assigned"):
        mine.set_request_status(assign(0, 0))
    with pytest.raises(StaleWrite, match="revision=1 is stale, the store holds revision 2"):
        mine.upsert_vehicle(v0)


def test_a_write_files_its_record_under_the_text_reads_return(redis_url: str, prefix: str) -> None:
    for decode_responses in (False, True):
        client = redis.Redis.from_url(redis_url, decode_responses=decode_responses)
        try:
            run = f"{prefix}-{int(decode_responses)}"
            store = RedisFleetStore(client, prefix=run)
            v0 = store.upsert_vehicle(vehicle(0))
            (r0, _), (r1, _) = store.add_requests([new_record(0), new_record(1)])
            decodes = _count_decodes(store)
            assert store.vehicles()[0] is v0 and store.get_requests([RequestId(1)])[0] is r1
            assert store.requests(S.PENDING)[0] is r0
            assert decodes == {"vehicle": 0, "request": 0}
            assigned = store.set_request_status(assign(0, 0))  # decodes the text it wrote, once
            assert store.get_request(RequestId(0)) is assigned
            assert store.requests(S.ASSIGNED) == [assigned]
            assert decodes == {"vehicle": 0, "request": 1}
        finally:
            delete_prefix(client, run)
            client.close()


def test_a_committed_vehicle_is_kept_undecoded_only_if_it_decodes_to_itself(
    other: RedisFleetStore, redis_url: str, prefix: str
) -> None:
    store = other
    v0, v1 = store.upsert_vehicle(vehicle(0)), store.upsert_vehicle(vehicle(1))
    decodes = _count_decodes(store)
    moved = replace(v0, plan=replace(v0.plan, node=NodeId(2), time_s=60.5))
    numpy_time = replace(v1, plan=replace(v1.plan, time_s=np.float32(1) / np.float32(3)))
    store.commit_updates(vehicles=[moved, numpy_time])
    assert decodes == {"vehicle": 1, "request": 0}  # the numpy one only
    mine = store.vehicles()
    assert mine[0] == replace(moved, revision=moved.revision + 1)
    assert type(mine[1].plan.time_s) is float
    fresh = redis.Redis.from_url(redis_url)
    try:
        assert RedisFleetStore(fresh, prefix=prefix).vehicles() == mine  # what a reader decodes
    finally:
        fresh.close()


def test_the_memo_stays_bounded(redis_client: redis.Redis, prefix: str) -> None:
    store = RedisFleetStore(redis_client, prefix=prefix, memo_entries=4)
    fleet = [store.upsert_vehicle(vehicle(vid)) for vid in range(10)]
    (_, created), *_ = store.add_requests([new_record(rid) for rid in store.next_request_ids(10)])
    assert created
    for _ in range(3):
        assert store.vehicles() == fleet
        assert [r.id for r in store.requests(S.PENDING)] == list(range(10))
        assert [store.get_vehicle(VehicleId(v)) for v in range(10)] == fleet
        assert len(store._vehicle_memo) <= 4 and len(store._request_memo) <= 4
    with pytest.raises(ValueError, match="memo_entries=0: must be >= 1"):
        RedisFleetStore(redis_client, prefix=prefix, memo_entries=0)


# -- fleet cache ---------------------------------------------------------------------------------


def test_vehicles_sees_what_another_store_wrote(
    mine: RedisFleetStore, other: RedisFleetStore
) -> None:
    fleet = [mine.upsert_vehicle(vehicle(vid)) for vid in range(3)]
    assert mine.vehicles() == fleet
    moved = other.upsert_vehicle(_moved(fleet[1], 5))
    assert mine.vehicles() == [fleet[0], moved, fleet[2]]
    other.commit_batch(0, vehicles=[_moved(fleet[0], 6), _moved(moved, 7)])
    added = other.upsert_vehicle(vehicle(9))
    now = mine.vehicles()
    assert [(v.id, v.plan.node, v.revision) for v in now] == [
        (0, 6, 2),
        (1, 7, 3),
        (2, 0, 1),
        (9, 0, 1),
    ]
    assert now == other.vehicles() == RedisFleetStore(other._r, prefix=other.keys.prefix).vehicles()
    assert now[-1] == added
    assert mine.get_vehicle(VehicleId(1)) == now[1]


def test_vehicles_fetches_only_the_records_that_changed(
    counted: Counted, other: RedisFleetStore, prefix: str
) -> None:
    client, store = counted
    fleet = [store.upsert_vehicle(vehicle(vid)) for vid in range(5)]
    client.round_trips, client.sent = 0, []
    assert store.vehicles() == fleet  # its own writes are cached
    assert (client.round_trips, _mget_keys(client)) == (1, [])  # ZRANGE + HGETALL, one MULTI
    moved = other.upsert_vehicle(_moved(fleet[3], 8))
    client.round_trips, client.sent = 0, []
    assert store.vehicles() == [*fleet[:3], moved, fleet[4]]
    assert (client.round_trips, _mget_keys(client)) == (2, [[store.keys.vehicle(3)]])
    # a record read by get_vehicle or written by a commit is cached too
    other.upsert_vehicle(_moved(fleet[0], 9))
    got = store.get_vehicle(VehicleId(0))
    store.commit_updates(vehicles=[_moved(fleet[1], 9)])
    client.round_trips, client.sent = 0, []
    now = store.vehicles()
    assert now[0] is got and now[1].revision == 2
    assert (client.round_trips, _mget_keys(client)) == (1, [])
    # a fresh store fetches every record once, then only what changes
    fresh = RedisFleetStore(client, prefix=prefix)
    client.round_trips, client.sent = 0, []
    assert fresh.vehicles() == now and fresh.vehicles() == now
    assert client.round_trips == 3
    assert _mget_keys(client) == [[store.keys.vehicle(v) for v in range(5)]]


def test_the_fleet_cache_holds_only_vehicles_in_the_zset(
    mine: RedisFleetStore, redis_client: redis.Redis
) -> None:
    for vid in range(4):
        mine.upsert_vehicle(vehicle(vid))
    keys = mine.keys
    redis_client.zrem(keys.vehicles, "2")  # no store method removes a vehicle; a tool might
    redis_client.hdel(keys.vehicle_revisions, "2")
    redis_client.delete(keys.vehicle(2))
    assert [v.id for v in mine.vehicles()] == [0, 1, 3]
    assert sorted(mine._fleet) == [0, 1, 3]


def test_a_write_between_the_two_round_trips_is_not_mixed_in(
    mine: RedisFleetStore,
    other: RedisFleetStore,
    hooked: HookedRedis,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Vehicle 1 changed (so vehicles() fetches it); then, after the revisions were read and
    before the MGET, a commit elsewhere moves vehicles 0 and 1 together. Taking the fetched
    vehicle 1 with the cached vehicle 0 would give a fleet that never was; the read starts
    again and gives the fleet after the commit."""
    fleet = [mine.upsert_vehicle(vehicle(vid)) for vid in range(3)]
    v1 = other.upsert_vehicle(_moved(fleet[1], 5))

    def commit_both() -> None:
        other.commit_updates(vehicles=[_moved(fleet[0], 6), _moved(v1, 7)])

    asked = _race_mgets(monkeypatch, hooked, [commit_both])
    got = mine.vehicles()
    assert got == other.vehicles()
    assert [(v.plan.node, v.revision) for v in got] == [(6, 2), (7, 3), (0, 1)]
    k = mine.keys.vehicle
    assert asked == [[k(1)], [k(0)]]  # the retry fetched only vehicle 0: 1 at rev 3 was kept


def test_endless_racing_writes_fall_back_to_one_snapshot(
    mine: RedisFleetStore,
    other: RedisFleetStore,
    hooked: HookedRedis,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A writer moving vehicles 1 and 2 together before each MGET: every attempt fetches one
    of them newer than its revisions said (and keeps it, so the next attempt fetches the other),
    until `vehicles()` reads every record inside one MULTI."""
    fleet = [mine.upsert_vehicle(vehicle(vid)) for vid in range(3)]
    other.upsert_vehicle(_moved(fleet[1], 1))

    def move_vehicles_1_and_2() -> None:
        seen = [other.get_vehicle(VehicleId(v)) for v in (1, 2)]
        other.commit_updates(vehicles=[_moved(v, v.plan.node + 1) for v in seen])

    races = [move_vehicles_1_and_2] * FLEET_READ_ATTEMPTS
    asked = _race_mgets(monkeypatch, hooked, races)
    # the snapshot WATCHes the id zset: a vehicle added before its MULTI makes it read again
    hooked.hooks = [lambda: other.upsert_vehicle(vehicle(7))]
    got = mine.vehicles()
    k = mine.keys.vehicle
    assert asked == [[k(1 + i % 2)] for i in range(FLEET_READ_ATTEMPTS)]
    assert races == [] and hooked.hooks == []
    assert got == other.vehicles()
    n = FLEET_READ_ATTEMPTS
    assert [(v.id, v.plan.node, v.revision) for v in got] == [
        (0, 0, 1),
        (1, 1 + n, 2 + n),
        (2, n, 1 + n),
        (7, 0, 1),
    ]
    assert mine.vehicles() == got and len(asked) == n  # all cached by the snapshot: no MGET


# -- request cache -------------------------------------------------------------------------------


def test_get_requests_sees_what_another_store_wrote(
    mine: RedisFleetStore, other: RedisFleetStore
) -> None:
    mine.upsert_vehicle(vehicle(0))
    r0, r1, r2 = _added(mine, 3)
    ids = [RequestId(i) for i in range(3)]
    assert mine.get_requests(ids) == [r0, r1, r2]
    assigned = other.set_request_status(assign(1, 0))
    assert mine.get_requests(ids) == [r0, assigned, r2]
    other.commit_batch(0, requests=[assign(0, 0), to(1, S.PICKED_UP, 150.0)])
    (r3,) = _added(other, 1)
    now = mine.get_requests([*ids, RequestId(3)])
    assert [(r.id, r.status) for r in now] == [
        (0, S.ASSIGNED),
        (1, S.PICKED_UP),
        (2, S.PENDING),
        (3, S.PENDING),
    ]
    assert now == other.get_requests([*ids, RequestId(3)]) and now[3] == r3
    assert mine.get_request(RequestId(1)) == now[1]


def test_get_requests_fetches_only_the_requests_that_changed(
    counted: Counted, other: RedisFleetStore, prefix: str
) -> None:
    client, store = counted
    store.upsert_vehicle(vehicle(0))
    records = _added(store, 5)
    ids = [r.id for r in records]
    client.forget()
    assert store.get_requests(ids) == records  # its own writes are cached
    assert (client.round_trips, client.piped) == (1, [])  # one HMGET of the revisions
    assert [_text(a) for a in client.sent[0][:3]] == [
        "HMGET",
        store.keys.request_revisions,
        "0",
    ]
    assigned = other.set_request_status(assign(3, 0))
    client.forget()
    assert store.get_requests(ids[::-1]) == [*records[4:], assigned, *records[2::-1]]
    assert (client.round_trips, _fetched(client)) == (2, [[store.keys.request(3)]])
    assert client.piped[0][0] is False  # no MULTI: see RequestCache._fetch
    # a record this store wrote or set is cached too
    store.commit_updates(requests=[assign(0, 0)])
    done = store.set_request_status(to(3, S.CANCELLED, 130.0))
    client.forget()
    now = store.get_requests(ids)
    assert now[3] is done and now[0].status is S.ASSIGNED
    assert (client.round_trips, client.piped) == (1, [])
    # a fresh store fetches every record once, then only what changes
    fresh = RedisFleetStore(client, prefix=prefix)
    client.forget()
    assert fresh.get_requests(ids) == now and fresh.get_requests(ids) == now
    assert client.round_trips == 3
    assert _fetched(client) == [[store.keys.request(r) for r in ids]]


def test_a_request_write_between_the_two_round_trips_is_not_mixed_in(
    counted: Counted, other: RedisFleetStore, prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Request 1 changed (so get_requests fetches it); then, after the revisions were read and
    before the fetch, a commit elsewhere changes requests 0 and 1 together. Taking the fetched
    request 1 with the cached request 0 would give a state that never was; the read starts
    again and gives the requests after the commit."""
    client, store = counted
    other.upsert_vehicle(vehicle(0))
    ids = [r.id for r in _added(store, 3)]
    other.set_request_status(assign(1, 0))

    def commit_both() -> None:
        other.commit_updates(requests=[assign(0, 0), to(1, S.PICKED_UP, 150.0)])

    _race_revision_reads(monkeypatch, client, [commit_both])
    client.forget()
    got = store.get_requests(ids)
    assert got == other.get_requests(ids)
    assert [r.status for r in got] == [S.ASSIGNED, S.PICKED_UP, S.PENDING]
    k = store.keys.request
    assert _fetched(client) == [[k(1)], [k(0)]]  # the retry kept request 1 at its new state


def test_endless_racing_request_writes_fall_back_to_one_snapshot(
    counted: Counted, other: RedisFleetStore, prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A writer changing requests 1 and 2 together after each revisions read: every attempt
    fetches one of them newer than the revisions said (and keeps it, so the next attempt
    fetches the other), until `get_requests` reads every record inside one MULTI."""
    client, store = counted
    other.upsert_vehicle(vehicle(0))
    ids = [r.id for r in _added(store, 3)]
    other.set_request_status(assign(1, 0))
    n = REQUEST_READ_ATTEMPTS

    def move_requests_1_and_2(i: int) -> Callable[[], object]:
        updates = [assign(1, 0, eta_s=300.0 + i), assign(2, 0, eta_s=400.0 + i)]
        return lambda: other.commit_updates(requests=updates)

    races = [move_requests_1_and_2(i) for i in range(n)]
    _race_revision_reads(monkeypatch, client, races)
    client.forget()
    got = store.get_requests(ids)
    k = store.keys.request
    assert races == []
    assert _fetched(client) == [*([k(1 + i % 2)] for i in range(n)), [k(0), k(1), k(2)]]
    assert [multi for multi, _ in client.piped] == [False] * n + [True]
    assert got == other.get_requests(ids)
    assert [(r.status, r.pickup_eta_s) for r in got] == [
        (S.PENDING, None),
        (S.ASSIGNED, 300.0 + n - 1),
        (S.ASSIGNED, 400.0 + n - 1),
    ]
    client.forget()
    assert store.get_requests(ids) == got  # all cached by the snapshot: one HMGET
    assert (client.round_trips, client.piped) == (1, [])


def test_requests_stored_without_revisions_are_read_but_not_cached(
    counted: Counted, other: RedisFleetStore, redis_client: redis.Redis, prefix: str
) -> None:
    """Records written by older code (no revision field, no `{p}:request_revisions`) read as
    before, fetched each time; the first write gives a record revision 1."""
    other.upsert_vehicle(vehicle(0))
    records = _added(other, 3)
    keys = other.keys
    for r in records:
        redis_client.hdel(keys.request(r.id), "revision")
    redis_client.delete(keys.request_revisions)
    client, store = counted
    ids = [r.id for r in records]
    client.forget()
    assert store.get_requests(ids) == records and store.get_requests(ids) == records
    assert _fetched(client) == [[keys.request(r) for r in ids]] * 2
    assigned = other.set_request_status(assign(1, 0))
    assert redis_client.hget(keys.request(1), "revision") == b"1"
    assert redis_client.hgetall(keys.request_revisions) == {b"1": b"1"}
    client.forget()
    assert store.get_requests(ids) == [records[0], assigned, records[2]]
    assert store.get_requests(ids) == [records[0], assigned, records[2]]
    assert _fetched(client) == [
        [keys.request(r) for r in ids],
        [keys.request(0), keys.request(2)],
    ]


def test_the_request_cache_stays_bounded(redis_client: redis.Redis, prefix: str) -> None:
    store = RedisFleetStore(redis_client, prefix=prefix, request_cache_entries=4)
    records = _added(store, 10)
    ids = [r.id for r in records]
    assert len(store._request_cache) <= 4
    for _ in range(3):
        assert store.get_requests(ids) == records
        assert store.get_requests(ids[:3]) == records[:3]
        assert len(store._request_cache) <= 4
    with pytest.raises(ValueError, match="request_cache_entries=0: must be >= 1"):
        RedisFleetStore(redis_client, prefix=prefix, request_cache_entries=0)
