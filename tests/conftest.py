"""Shared fixtures: a real redis-server for the session, and the fleet store of each kind.

Redis: if `REDIS_URL` is set, the tests use that server (and delete only the keys of their own
prefixes); otherwise they start `redis-server` on a free port in a temporary directory (no
persistence) and kill it at the end. Without either, every Redis test fails with a message
saying what to install; none is skipped. `-m "not redis"` runs the rest without a server.

The Redis store tests (test_redis_store.py, test_redis_cache.py) share the clients and stores
at the end: `hooked`, `mine`, `other`, `counted` (the clients themselves are in redis_helpers.py).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import redis
from redis_helpers import Counted, CountingRedis, HookedRedis

from services.state.keys import Keys
from services.state.memory import MemoryFleetStore
from services.state.protocol import FleetStore
from services.state.redis_store import RedisFleetStore

REDIS_START_TIMEOUT_S = 10.0


@pytest.fixture
def operator_token() -> Callable[[Any], str]:
    """`operator_token(app)`: a new operator token in the store of an in-process app (or of a
    store, or at a Redis URL); see auth_helpers.py. `sync_client(app)` sends one by itself."""
    from auth_helpers import operator_token as make

    return make


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_redis(
    exe: str, workdir: Path, *, config: Path | None = None, password: str | None = None
) -> tuple[subprocess.Popen[bytes], str]:
    """A redis-server on a free port (`config`: a config file first, e.g. with `requirepass`;
    then `password` is what the PING waiting for it sends); its URL, without the password."""
    port = _free_port()
    log = workdir / "redis.log"
    args = [exe, *([] if config is None else [str(config)])]
    args += ["--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"]
    args += ["--dir", str(workdir), "--logfile", str(log)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url = f"redis://127.0.0.1:{port}/0"
    client = redis.Redis.from_url(url, socket_connect_timeout=0.5, password=password)
    deadline = time.monotonic() + REDIS_START_TIMEOUT_S  # a bound on start-up, not a test
    try:
        while True:
            if proc.poll() is not None:
                text = log.read_text() if log.exists() else ""
                pytest.fail(f"redis-server exited with code {proc.returncode}:\n{text[-2000:]}")
            try:
                if client.ping():
                    return proc, url
            except redis.ConnectionError:
                pass
            if time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"redis-server on port {port} did not answer PING")
            time.sleep(0.02)
    finally:
        client.close()


@pytest.fixture(scope="session")
def redis_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """URL of a Redis server for this session: `REDIS_URL`, or a redis-server we start."""
    env_url = os.environ.get("REDIS_URL")
    if env_url:
        yield env_url
        return
    exe = shutil.which("redis-server")
    if exe is None:
        pytest.fail(
            "Redis tests need a server: redis-server is not on PATH and REDIS_URL is unset. "
            "Install it (apt-get install redis-server) or set REDIS_URL=redis://host:6379/0; "
            'or deselect these tests with -m "not redis".'
        )
    proc, url = _start_redis(exe, tmp_path_factory.mktemp("redis"))
    try:
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def delete_prefix(client: redis.Redis, prefix: str) -> None:
    """Delete every key under `prefix` and nothing else (the server may be shared)."""
    keys = list(client.scan_iter(match=Keys(prefix).pattern, count=500))
    if keys:
        client.delete(*keys)


@pytest.fixture
def redis_client(redis_url: str) -> Iterator[redis.Redis]:
    client = redis.Redis.from_url(redis_url)
    try:
        yield client
    finally:
        client.close()


@pytest.fixture
def prefix(redis_client: redis.Redis) -> Iterator[str]:
    """A fresh key prefix of this test alone; its keys are deleted afterwards."""
    name = f"ridepool:test-{uuid.uuid4().hex[:12]}"
    yield name
    delete_prefix(redis_client, name)


class FakeMonotonic:
    """A wall clock the test moves by hand (for the memory store's heartbeats)."""

    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


@dataclass
class StoreCase:
    """A store under test, plus what the contract tests need to poke at its backend."""

    kind: str
    store: FleetStore
    reopen: Callable[[], FleetStore]
    """A new store object on the same state (a restarted process)."""
    heartbeat_ttl_ms: Callable[[str], int | None]
    """Time left of a heartbeat as the backend sees it (Redis: PTTL), None if none."""
    expire_heartbeat: Callable[[str], None]
    """Let a heartbeat's time run out, without sleeping."""
    lose_run: Callable[[], None]
    """Lose every key of the run, as a Redis restarted without persistence does."""


def _memory_case() -> StoreCase:
    clock = FakeMonotonic()
    store = MemoryFleetStore(monotonic=clock)

    def ttl_ms(process: str) -> int | None:
        expires = store._health.get(process)
        if expires is None or expires <= clock.now_s:
            return None
        return round((expires - clock.now_s) * 1000.0)

    def expire(process: str) -> None:
        expires = store._health.get(process)
        if expires is not None:
            clock.now_s = max(clock.now_s, expires)

    # one process's memory does not survive a restart; the same object is the closest stand-in
    return StoreCase("memory", store, lambda: store, ttl_ms, expire, store.lose_run)


def _redis_case(client: redis.Redis, prefix: str) -> StoreCase:
    store = RedisFleetStore(client, prefix=prefix)

    def ttl_ms(process: str) -> int | None:
        left = int(client.pttl(store.keys.health(process)))
        return None if left < 0 else left  # -2: no key, -1: no expiry (a bug)

    def expire(process: str) -> None:
        # an expiry time in the past: Redis deletes the key now, as it would when the TTL ran out
        client.pexpireat(store.keys.health(process), 1)

    return StoreCase(
        "redis",
        store,
        lambda: RedisFleetStore(client, prefix=prefix),
        ttl_ms,
        expire,
        lambda: delete_prefix(client, prefix),
    )


@pytest.fixture(params=["memory", pytest.param("redis", marks=pytest.mark.redis)])
def case(request: pytest.FixtureRequest) -> StoreCase:
    """The contract suite runs once per store kind; the Redis run on a fresh prefix."""
    if request.param == "memory":
        return _memory_case()  # asks for no Redis fixture: runs without a server
    client = request.getfixturevalue("redis_client")
    return _redis_case(client, request.getfixturevalue("prefix"))


@pytest.fixture
def store(case: StoreCase) -> FleetStore:
    return case.store


# -- clients and stores of the Redis store tests (test_redis_store.py, test_redis_cache.py) --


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


@pytest.fixture
def counted(redis_url: str, prefix: str) -> Iterator[Counted]:
    """A store on a client that counts its round trips (the client closed after the test)."""
    client = CountingRedis.from_url(redis_url)
    assert isinstance(client, CountingRedis)
    try:
        yield client, RedisFleetStore(client, prefix=prefix)
    finally:
        client.close()
