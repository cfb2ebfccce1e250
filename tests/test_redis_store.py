"""What only the Redis store has: concurrent writers, key layout, responses, backend errors.

Transactions and their atomicity: a conflicting write makes a commit stale or retried, never
half-written; a batch with its clock and ack is one MULTI. Then the key layout, runs sharing a
server, str responses, and Redis errors. The read caches are tested in test_redis_cache.py.

Concurrency is simulated, not raced: `HookedRedis` runs a hook between a transaction's reads and
its MULTI, where a second client writes a key the transaction WATCHes. The clients and shared
helpers are in redis_helpers.py, their fixtures (`hooked`, `mine`, `other`, `counted`) in
conftest.py.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import redis
from conftest import delete_prefix
from fleet_records import assign, new_record, to, vehicle, with_schedule
from redis.backoff import NoBackoff
from redis.retry import Retry
from redis_helpers import Counted, HookedRedis, _setup, _text

from services.ids import NodeId, RequestId, VehicleId
from services.state.keys import Keys
from services.state.protocol import (
    BackendError,
    ClockError,
    IllegalTransition,
    StaleWrite,
    WriteConflict,
)
from services.state.records import RequestStatus
from services.state.redis_store import RedisFleetStore

pytestmark = pytest.mark.redis
S = RequestStatus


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


def test_a_store_joining_a_finished_run_gives_its_writes_the_runs_expiry(
    redis_client: redis.Redis, prefix: str
) -> None:
    first = RedisFleetStore(redis_client, prefix=prefix)
    first.claim_run({"start_s": "0.0"})
    first.upsert_vehicle(vehicle(0))
    assert first.expire_run(600.0) >= 2  # the settings, the vehicle, its revisions, the index
    again = RedisFleetStore(redis_client, prefix=prefix)  # a dispatcher restarted after the end
    again.claim_run({"start_s": "0.0"})
    again.upsert_vehicle(vehicle(1))
    again.heartbeat("dispatcher", ttl_s=5.0)
    left_ms = {_text(k): int(redis_client.pttl(k)) for k in redis_client.scan_iter(f"{prefix}:*")}
    health = Keys(prefix).health("dispatcher")
    assert Keys(prefix).vehicle(1) in left_ms and 0 < left_ms.pop(health) <= 5000  # its own
    assert all(0 < ms <= 600_000 for ms in left_ms.values()), left_ms
