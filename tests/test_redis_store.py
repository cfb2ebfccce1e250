"""What only the Redis store has: concurrent writers, key layout, responses, backend errors.

Concurrency is simulated, not raced: `HookedRedis` runs a hook between a transaction's reads and
its MULTI, where a second client writes a key the transaction WATCHes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import redis
from conftest import delete_prefix
from fleet_records import assign, new_record, to, vehicle, with_schedule
from redis.backoff import NoBackoff
from redis.retry import Retry

from services.ids import NodeId, RequestId, VehicleId
from services.state.keys import Keys
from services.state.protocol import (
    BackendError,
    ClockError,
    IllegalTransition,
    StaleWrite,
    WriteConflict,
)
from services.state.records import RequestRecord, RequestStatus, VehicleRecord
from services.state.redis_cache import FLEET_READ_ATTEMPTS, REQUEST_READ_ATTEMPTS
from services.state.redis_store import RedisFleetStore

pytestmark = pytest.mark.redis
S = RequestStatus


class HookedRedis(redis.Redis):
    """A client whose next transactions each run one hook between their reads and MULTI."""

    hooks: list[Callable[[], object]]

    def pipeline(self, transaction: bool = True, shard_hint: str | None = None):  # type: ignore[no-untyped-def]
        pipe = super().pipeline(transaction, shard_hint)
        multi = pipe.multi

        def multi_after_hook() -> None:
            if self.hooks:
                self.hooks.pop(0)()
            multi()

        pipe.multi = multi_after_hook  # type: ignore[method-assign]
        return pipe


class CountingRedis(redis.Redis):
    """A client that counts its round trips: commands sent alone, and pipelines executed.

    `sent` holds each command sent alone (name and arguments), e.g. `("MGET", key, ...)`;
    `piped` each pipeline executed: whether in a MULTI, and its commands."""

    round_trips = 0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.sent: list[tuple[Any, ...]] = []
        self.piped: list[tuple[bool, list[tuple[Any, ...]]]] = []

    def forget(self) -> None:
        """Start counting afresh."""
        self.round_trips, self.sent, self.piped = 0, [], []

    def execute_command(self, *args: Any, **options: Any) -> Any:
        self.round_trips += 1
        self.sent.append(args)
        return super().execute_command(*args, **options)

    def pipeline(self, transaction: bool = True, shard_hint: str | None = None):  # type: ignore[no-untyped-def]
        pipe = super().pipeline(transaction, shard_hint)
        execute, immediate = pipe.execute, pipe.immediate_execute_command

        def counted_execute(raise_on_error: bool = True) -> list[Any]:
            self.round_trips += 1
            self.piped.append((pipe.transaction, [args for args, _ in pipe.command_stack]))
            return execute(raise_on_error)

        def counted_immediate(*args: Any, **options: Any) -> Any:  # WATCH, and reads after it
            self.round_trips += 1
            return immediate(*args, **options)

        pipe.execute = counted_execute  # type: ignore[method-assign]
        pipe.immediate_execute_command = counted_immediate  # type: ignore[method-assign]
        return pipe


@pytest.fixture
def hooked(redis_url: str) -> Iterator[HookedRedis]:
    client = HookedRedis.from_url(redis_url)
    assert isinstance(client, HookedRedis)
    client.hooks = []
    yield client
    client.close()


@pytest.fixture
def mine(hooked: HookedRedis, prefix: str) -> RedisFleetStore:
    """The store under test: a dispatcher whose transactions the hooks interrupt."""
    return RedisFleetStore(hooked, prefix=prefix)


@pytest.fixture
def other(redis_client: redis.Redis, prefix: str) -> RedisFleetStore:
    """Another process on the same run, with a client of its own."""
    return RedisFleetStore(redis_client, prefix=prefix)


Counted = tuple[CountingRedis, RedisFleetStore]


@pytest.fixture
def counted(redis_url: str, prefix: str) -> Iterator[Counted]:
    """A store on a client that counts its round trips (the client closed after the test)."""
    client = CountingRedis.from_url(redis_url)
    assert isinstance(client, CountingRedis)
    try:
        yield client, RedisFleetStore(client, prefix=prefix)
    finally:
        client.close()


def _text(value: object) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _setup(store: RedisFleetStore) -> VehicleRecord:
    v0 = store.upsert_vehicle(vehicle(0))
    store.add_request(new_record(store.next_request_id(), "c0"))
    return v0


def test_a_pickup_reported_during_the_commit_makes_it_stale(
    mine: RedisFleetStore, other: RedisFleetStore, hooked: HookedRedis
) -> None:
    v0 = _setup(mine)

    def report_pickup_elsewhere() -> None:
        seen = other.get_vehicle(VehicleId(0))
        other.upsert_vehicle(replace(seen, plan=replace(seen.plan, node=NodeId(5))))

    hooked.hooks = [report_pickup_elsewhere]
    with pytest.raises(
        StaleWrite, match="vehicle 0: revision=1 is stale, the store holds revision 2"
    ):
        mine.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])
    assert hooked.hooks == []  # the conflict happened, inside the first attempt
    assert mine.get_vehicle(VehicleId(0)).plan.node == 5  # the other write stands, whole
    assert mine.get_request(RequestId(0)).status is S.PENDING
    assert mine.requests(S.ASSIGNED) == []
    fresh = mine.get_vehicle(VehicleId(0))
    assert mine.commit_batch(0, vehicles=[with_schedule(fresh, 0)], requests=[assign(0, 0)])


def test_a_fleet_write_during_a_commit_of_other_vehicles_is_seen_and_nothing_half_written(
    mine: RedisFleetStore, other: RedisFleetStore, hooked: HookedRedis
) -> None:
    """One WATCHed key for the fleet: a writer of vehicle 1 aborts a commit of vehicles 0 and 1
    that read before it; the retry finds vehicle 1 stale and writes nothing at all."""
    v0 = _setup(mine)
    v1 = mine.upsert_vehicle(vehicle(1))

    def move_vehicle_1_elsewhere() -> None:
        seen = other.get_vehicle(VehicleId(1))
        other.upsert_vehicle(replace(seen, plan=replace(seen.plan, node=NodeId(5))))

    hooked.hooks = [move_vehicle_1_elsewhere]
    moved = [replace(v, plan=replace(v.plan, node=NodeId(3))) for v in (v0, v1)]
    with pytest.raises(StaleWrite, match="vehicle 1: revision=1 is stale"):
        mine.commit_updates(vehicles=moved, requests=[assign(0, 0)])
    assert hooked.hooks == []
    assert mine.get_vehicle(VehicleId(0)) == v0  # not half-written
    assert mine.get_vehicle(VehicleId(1)).plan.node == 5  # the other write stands, whole
    assert mine.get_request(RequestId(0)).status is S.PENDING
    assert _text(mine._r.hget(mine.keys.vehicle_revisions, "0")) == "1"


def test_a_cancel_during_the_commit_refuses_the_batch(
    mine: RedisFleetStore, other: RedisFleetStore, hooked: HookedRedis
) -> None:
    v0 = _setup(mine)
    hooked.hooks = [lambda: other.set_request_status(to(0, S.CANCELLED, 110.0))]
    with pytest.raises(
        IllegalTransition, match="request 0: illegal transition cancelled -> assigned"
    ):
        mine.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])
    assert mine.get_vehicle(VehicleId(0)) == v0
    assert [r.id for r in mine.requests(S.CANCELLED)] == [0]
    assert mine.requests(S.ASSIGNED) == mine.requests(S.PENDING) == []


def test_the_same_batch_committed_elsewhere_first_returns_false(
    mine: RedisFleetStore, other: RedisFleetStore, hooked: HookedRedis
) -> None:
    v0 = _setup(mine)
    vehicles, requests = [with_schedule(v0, 0)], [assign(0, 0)]
    hooked.hooks = [lambda: other.commit_batch(0, vehicles=vehicles, requests=requests)]
    assert mine.commit_batch(0, vehicles=vehicles, requests=requests) is False
    assert mine.get_vehicle(VehicleId(0)).revision == 2  # written once
    assert mine.get_request(RequestId(0)).history[1:] == ((S.ASSIGNED, 120.0),)


def test_a_write_that_changes_nothing_is_retried_and_succeeds(
    mine: RedisFleetStore, redis_client: redis.Redis, hooked: HookedRedis
) -> None:
    v0 = _setup(mine)
    key = mine.keys.vehicle_revisions  # the one key a vehicle write WATCHes
    same = redis_client.hget(key, "0")
    assert same is not None
    hooked.hooks = [lambda: redis_client.hset(key, "0", same)]  # touches the WATCHed key
    assert mine.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])
    assert hooked.hooks == []
    assert mine.get_vehicle(VehicleId(0)).revision == 2


def test_endless_conflicts_give_up_having_written_nothing(
    hooked: HookedRedis, redis_client: redis.Redis, prefix: str
) -> None:
    mine = RedisFleetStore(hooked, prefix=prefix, max_attempts=3)
    v0 = _setup(mine)
    key = mine.keys.vehicle_revisions
    same = redis_client.hget(key, "0")
    assert same is not None
    hooked.hooks = [lambda: redis_client.hset(key, "0", same)] * 3
    with pytest.raises(WriteConflict, match="commit_batch: gave up after 3 attempts"):
        mine.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])
    assert mine.get_vehicle(VehicleId(0)) == v0
    assert mine.get_request(RequestId(0)).status is S.PENDING
    assert not redis_client.exists(mine.keys.batch(0))


def test_a_duplicate_post_racing_the_first_gets_the_first(
    mine: RedisFleetStore, other: RedisFleetStore, hooked: HookedRedis
) -> None:
    first_id, second_id = other.next_request_id(), mine.next_request_id()
    hooked.hooks = [lambda: other.add_request(new_record(first_id, "trip-9"))]
    record, created = mine.add_request(new_record(second_id, "trip-9"))
    assert (record.id, created) == (first_id, False)
    assert [r.id for r in mine.requests(S.PENDING)] == [first_id]


def test_add_requests_is_one_transaction_whatever_its_size(
    mine: RedisFleetStore, hooked: HookedRedis
) -> None:
    hooked.hooks = [lambda: None] * 3  # one is used up by each MULTI
    records = [new_record(rid) for rid in mine.next_request_ids(50)]
    assert all(created for _, created in mine.add_requests(records))
    assert len(hooked.hooks) == 2
    assert [r.id for r in mine.requests(S.PENDING)] == list(range(50))
    assert mine.add_requests(records) == [(r, False) for r in records]  # reads only, no MULTI
    assert len(hooked.hooks) == 2


def test_a_writer_racing_add_requests_aborts_it_and_the_retry_sees_its_write(
    mine: RedisFleetStore, other: RedisFleetStore, hooked: HookedRedis
) -> None:
    theirs = new_record(other.next_request_id(), "trip-2")
    ids = mine.next_request_ids(3)
    records = [new_record(rid, f"trip-{i}") for i, rid in enumerate(ids, start=1)]
    hooked.hooks = [lambda: other.add_request(theirs)]
    results = mine.add_requests(records)
    assert hooked.hooks == []
    assert results == [(records[0], True), (theirs, False), (records[2], True)]
    assert [r.client_request_id for r in mine.requests(S.PENDING)] == ["trip-2", "trip-1", "trip-3"]


def test_bulk_reads_and_id_reservations_take_one_round_trip(counted: Counted, prefix: str) -> None:
    client, store = counted
    ids = store.next_request_ids(40)
    records = [new_record(rid) for rid in ids]
    store.add_requests(records)
    client.round_trips = 0
    assert store.next_request_ids(1000) == list(range(40, 1040))
    assert client.round_trips == 1  # one INCRBY
    client.round_trips = 0
    assert store.get_requests(ids[::-1]) == records[::-1]
    assert client.round_trips == 1  # one pipeline, not a GET per id
    client.round_trips = 0
    store.add_requests([new_record(rid) for rid in store.next_request_ids(1)])
    one = client.round_trips
    client.round_trips = 0
    store.add_requests([new_record(rid) for rid in store.next_request_ids(200)])
    assert client.round_trips == one  # WATCH, the reads, MULTI/EXEC: not one per record


# -- decode memo ---------------------------------------------------------------------------------


def _count_decodes(store: RedisFleetStore) -> dict[str, int]:
    """Count the decodes behind the store's memos from now on."""
    counts = {"vehicle": 0, "request": 0}

    def counted(kind: str, from_json: Callable[[Any], Any]) -> Callable[[Any], Any]:
        def decode(text: Any) -> Any:
            counts[kind] += 1
            return from_json(text)

        return decode

    store._vehicle_memo._from_json = counted("vehicle", VehicleRecord.from_json)
    store._request_memo._from_json = counted("request", RequestRecord.from_json)
    return counts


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


# -- a batch with its clock and ack -------------------------------------------------------------


def test_a_batch_with_clock_and_ack_is_one_transaction(
    mine: RedisFleetStore, hooked: HookedRedis
) -> None:
    v0 = _setup(mine)
    hooked.hooks = [lambda: None] * 2  # one is used up by each MULTI
    assert mine.commit_batch(
        0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)], clock_s=60.0, ack=("d", 0)
    )
    assert len(hooked.hooks) == 1
    assert (mine.get_clock(), mine.acked_tick("d")) == (60.0, 0)
    assert mine.commit_batch(0, clock_s=60.0, ack=("d", 0)) is False  # nothing to write: no MULTI
    assert len(hooked.hooks) == 1
    assert mine.commit_batch(0, clock_s=120.0) is False  # the clock alone, in one MULTI
    assert hooked.hooks == [] and mine.get_clock() == 120.0


def test_a_clock_moved_during_the_commit_refuses_the_batch_whole(
    mine: RedisFleetStore, other: RedisFleetStore, hooked: HookedRedis
) -> None:
    """The clock key is WATCHed: a clock set elsewhere after our read aborts our EXEC, and the
    retry finds our clock behind it and writes nothing."""
    v0 = _setup(mine)
    hooked.hooks = [lambda: other.set_clock(180.0)]
    with pytest.raises(ClockError, match=r"commit_batch: clock_s=120\.0 is before the clock 180"):
        mine.commit_batch(
            0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)], clock_s=120.0
        )
    assert hooked.hooks == []
    assert mine.get_vehicle(VehicleId(0)) == v0
    assert mine.get_request(RequestId(0)).status is S.PENDING
    assert not mine._r.exists(mine.keys.batch(0))
    # an ack written elsewhere meanwhile is seen the same way
    hooked.hooks = [lambda: other.ack_tick("d", 5)]
    with pytest.raises(ClockError, match="commit_batch: ack process 'd' tick=4 is below its ack 5"):
        mine.commit_batch(0, clock_s=240.0, ack=("d", 4))
    assert (mine.get_clock(), mine.acked_tick("d")) == (180.0, 5)
    assert not mine._r.exists(mine.keys.batch(0))


# -- fleet cache ---------------------------------------------------------------------------------


def _moved(v: VehicleRecord, node: int) -> VehicleRecord:
    return replace(v, plan=replace(v.plan, node=NodeId(node)))


def _mget_keys(client: CountingRedis) -> list[list[str]]:
    """The keys of each MGET the client sent alone since `sent` was last emptied."""
    return [[_text(k) for k in args[1:]] for args in client.sent if args[0] == "MGET"]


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


def _race_mgets(
    monkeypatch: pytest.MonkeyPatch, client: redis.Redis, races: list[Callable[[], object]]
) -> list[list[str]]:
    """Run `races` one each just before the client's next MGETs (between `vehicles()`'s two
    round trips); returns the keys of every MGET sent."""
    asked: list[list[str]] = []
    mget = client.mget

    def racing_mget(keys: list[str], *args: Any) -> Any:
        asked.append([_text(k) for k in keys])
        if races:
            races.pop(0)()
        return mget(keys, *args)

    monkeypatch.setattr(client, "mget", racing_mget)
    return asked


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


def _added(store: RedisFleetStore, count: int) -> list[RequestRecord]:
    written = store.add_requests([new_record(rid) for rid in store.next_request_ids(count)])
    assert all(created for _, created in written)
    return [record for record, _ in written]


def _fetched(client: CountingRedis) -> list[list[str]]:
    """The request keys each pipeline since `forget()` read (get_requests' second round trip)."""
    return [[_text(args[1]) for args in cmds if args[0] == "HMGET"] for _, cmds in client.piped]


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


def _race_revision_reads(
    monkeypatch: pytest.MonkeyPatch, client: redis.Redis, races: list[Callable[[], object]]
) -> None:
    """Run `races` one each just after the client's next HMGETs sent alone (the revisions
    `get_requests` reads first), before it fetches what changed."""
    hmget = client.hmget

    def racing_hmget(name: str, keys: Any, *args: Any) -> Any:
        found = hmget(name, keys, *args)
        if races:
            races.pop(0)()
        return found

    monkeypatch.setattr(client, "hmget", racing_hmget)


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


def test_key_layout(other: RedisFleetStore, redis_client: redis.Redis, prefix: str) -> None:
    store = other
    _setup(store)
    store.commit_batch(0, requests=[assign(0, 0)])
    store.set_clock(60.0)
    store.ack_tick("repositioner", 0)
    store.push_orders(0, [])
    store.ack_orders("0-1")
    store.heartbeat("repositioner", ttl_s=1.0)
    with pytest.raises(ValueError, match=r"prefix='ridepool:\*'"):  # SCAN patterns stay exact
        Keys("ridepool:*")
    assert Keys.for_run("exp-7").clock == "ridepool:exp-7:clock"
    with pytest.raises(ValueError, match="run='a:b'"):
        Keys.for_run("a:b")
    found = {_text(k): _text(redis_client.type(k)) for k in redis_client.scan_iter(f"{prefix}:*")}
    p = prefix
    assert found == {  # no {p}:requests:pending: Redis deletes a zset once it is empty
        f"{p}:request:0": "hash",
        f"{p}:request_revisions": "hash",
        f"{p}:requests:assigned": "zset",
        f"{p}:request_counter": "string",
        f"{p}:client:c0": "string",
        f"{p}:vehicle:0": "string",
        f"{p}:vehicles": "zset",
        f"{p}:vehicle_revisions": "hash",
        f"{p}:batch:0": "string",
        f"{p}:clock": "string",
        f"{p}:ack:repositioner": "string",
        f"{p}:orders": "stream",
        f"{p}:orders:cursor": "string",
        f"{p}:health:repositioner": "string",
    }
    assert redis_client.hget(f"{p}:request:0", "status") == b"assigned"
    assert redis_client.hget(f"{p}:request:0", "revision") == b"2"  # added, then assigned
    assert redis_client.hgetall(f"{p}:request_revisions") == {b"0": b"2"}
    assert redis_client.get(f"{p}:clock") == b"60.0"
    assert redis_client.xrange(f"{p}:orders") == [(b"0-1", {b"tick": b"0", b"orders": b"[]"})]


def test_runs_on_one_server_do_not_see_each_other(redis_client: redis.Redis, prefix: str) -> None:
    mine = RedisFleetStore(redis_client, prefix=prefix)
    theirs = RedisFleetStore(redis_client, prefix=f"{prefix}-other")
    try:
        mine.upsert_vehicle(vehicle(0))
        mine.set_clock(5.0)
        assert theirs.vehicles() == [] and theirs.get_clock() is None
        assert theirs.upsert_vehicle(vehicle(0)).revision == 1
    finally:
        delete_prefix(redis_client, f"{prefix}-other")


def test_str_responses_work_too(redis_url: str, prefix: str) -> None:
    client = redis.Redis.from_url(redis_url, decode_responses=True)
    try:
        store = RedisFleetStore(client, prefix=prefix)
        v0 = _setup(store)
        store.push_orders(0, [])
        store.ack_orders("0-1")
        assert store.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])
        assert store.orders_cursor() == "0-1" and store.read_orders(after_id="0-0")[0].tick == 0
        assert store.get_request(RequestId(0)).status is S.ASSIGNED
        assert [v.revision for v in store.vehicles()] == [2]
    finally:
        client.close()


def test_redis_errors_come_back_as_backend_errors() -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    client = redis.Redis(port=port, socket_connect_timeout=0.5, retry=Retry(NoBackoff(), 0))
    store = RedisFleetStore(client, prefix="ridepool:nowhere")
    try:
        with pytest.raises(BackendError, match="get_clock: Redis failed") as err:
            store.get_clock()
        assert isinstance(err.value.__cause__, redis.ConnectionError)
    finally:
        client.close()
