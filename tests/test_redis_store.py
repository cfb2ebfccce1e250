"""What only the Redis store has: concurrent writers, key layout, responses, backend errors.

Concurrency is simulated, not raced: `HookedRedis` runs a hook between a transaction's reads and
its MULTI, where a second client writes a key the transaction WATCHes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace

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
    IllegalTransition,
    StaleWrite,
    WriteConflict,
)
from services.state.records import RequestStatus, VehicleRecord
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
