"""Helpers shared by the Redis store tests (test_redis_store.py, test_redis_cache.py).

Clients that observe a store's traffic: `HookedRedis` runs a hook between a transaction's reads
and its MULTI; `CountingRedis` counts round trips and records what it sent. Then small record
builders, and probes for the read caches (decode counts, MGET/HMGET keys, racing reads). The
fixtures built on these clients (`hooked`, `mine`, `other`, `counted`) are in conftest.py.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pytest
import redis
from fleet_records import new_record, vehicle

from services.ids import NodeId
from services.state.records import RequestRecord, VehicleRecord
from services.state.redis_store import RedisFleetStore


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


Counted = tuple[CountingRedis, RedisFleetStore]


def _text(value: object) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _setup(store: RedisFleetStore) -> VehicleRecord:
    v0 = store.upsert_vehicle(vehicle(0))
    store.add_request(new_record(store.next_request_id(), "c0"))
    return v0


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


# -- fleet cache ---------------------------------------------------------------------------------


def _moved(v: VehicleRecord, node: int) -> VehicleRecord:
    return replace(v, plan=replace(v.plan, node=NodeId(node)))


def _mget_keys(client: CountingRedis) -> list[list[str]]:
    """The keys of each MGET the client sent alone since `sent` was last emptied."""
    return [[_text(k) for k in args[1:]] for args in client.sent if args[0] == "MGET"]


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


# -- request cache -------------------------------------------------------------------------------


def _added(store: RedisFleetStore, count: int) -> list[RequestRecord]:
    written = store.add_requests([new_record(rid) for rid in store.next_request_ids(count)])
    assert all(created for _, created in written)
    return [record for record, _ in written]


def _fetched(client: CountingRedis) -> list[list[str]]:
    """The request keys each pipeline since `forget()` read (get_requests' second round trip)."""
    return [[_text(args[1]) for args in cmds if args[0] == "HMGET"] for _, cmds in client.piped]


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
