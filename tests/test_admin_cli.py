"""`ridepool tokens` and `ridepool runs` as a script runs them (subprocesses) on a real Redis,
a Redis with a password, and a finished run's keys expiring."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from collections.abc import Iterator

import httpx
import pytest
import redis
from auth_helpers import bearer
from conftest import _start_redis, delete_prefix

from services.state.keys import Keys
from services.state.redis_codec import text
from services.state.redis_store import RedisFleetStore
from services.state.tokens import RedisTokenStore, authenticate, new_token

pytestmark = pytest.mark.redis

RIDEPOOL = [sys.executable, "-m", "simulator_client.cli"]
PASSWORD = "s3cret-pass"


def ridepool(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RIDEPOOL, *argv], capture_output=True, text=True, timeout=120)


# -- tokens ---------------------------------------------------------------------------------------


def test_tokens_create_list_revoke(redis_url: str, redis_client: redis.Redis) -> None:
    made = ridepool("tokens", "create", "--role", "vehicle", "--vehicle-id", "12",
                    "--label", "cab 12", "--redis-url", redis_url)  # fmt: skip
    assert made.returncode == 0, made.stderr
    token = made.stdout.strip()
    assert made.stdout == token + "\n" and len(token) >= 43  # the token and nothing else
    record = authenticate(RedisTokenStore(redis_client), token)
    assert record is not None and record.role == "vehicle" and record.vehicle_id == 12
    assert (
        made.stderr == f"ridepool tokens: created vehicle token {record.token_id} for vehicle 12\n"
    )

    listed = ridepool("tokens", "list", "--json", "--redis-url", redis_url)
    assert listed.returncode == 0 and token not in listed.stdout
    (mine,) = [t for t in json.loads(listed.stdout) if t["token_id"] == record.token_id]
    assert mine == {"token_id": record.token_id, "role": "vehicle", "vehicle_id": 12,
                    "created_at": record.created_at, "label": "cab 12"}  # fmt: skip
    table = ridepool("tokens", "list", "--redis-url", redis_url).stdout
    assert table.startswith("ID ") and record.token_id in table and token not in table

    assert ridepool("tokens", "revoke", record.token_id, "--redis-url", redis_url).returncode == 0
    assert authenticate(RedisTokenStore(redis_client), token) is None
    again = ridepool("tokens", "revoke", record.token_id, "--redis-url", redis_url)
    assert again.returncode == 2
    assert again.stderr == (
        f"ridepool: error: no token with id {record.token_id!r} (see `tokens list`)\n"
    )
    # by its secret, which is never echoed
    token2, record2 = new_token("operator")
    RedisTokenStore(redis_client).add_token(record2)
    by_secret = ridepool("tokens", "revoke", token2, "--redis-url", redis_url)
    assert by_secret.returncode == 0 and record2.token_id in by_secret.stderr
    assert authenticate(RedisTokenStore(redis_client), token2) is None
    gone = ridepool("tokens", "revoke", token2, "--redis-url", redis_url)
    assert gone.returncode == 2 and token2 not in gone.stderr + gone.stdout, gone.stderr


def test_tokens_create_refuses_a_bad_combination_in_one_line(redis_url: str) -> None:
    r = ridepool("tokens", "create", "--role", "vehicle", "--redis-url", redis_url)
    assert (r.returncode, r.stdout) == (2, "")
    assert r.stderr == (
        "ridepool: error: role='vehicle' needs vehicle_id (the vehicle it speaks for)\n"
    )


# -- a Redis with a password ------------------------------------------------------------------


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A redis-server of our own with `requirepass`; its URL with the password."""
    import shutil

    exe = shutil.which("redis-server")
    assert exe is not None, "redis-server is not on PATH (apt-get install redis-server)"
    workdir = tmp_path_factory.mktemp("redis-pass")
    conf = workdir / "redis.conf"
    conf.write_text(f"requirepass {PASSWORD}\n")
    proc, url = _start_redis(exe, workdir, config=conf, password=PASSWORD)
    try:
        yield url.replace("redis://", f"redis://:{PASSWORD}@")
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_redis_url_with_a_password_works_and_is_never_shown(secured: str) -> None:
    made = ridepool("tokens", "create", "--role", "rider", "--redis-url", secured)
    assert made.returncode == 0, made.stderr
    client = redis.Redis.from_url(secured)
    try:
        assert authenticate(RedisTokenStore(client), made.stdout.strip()) is not None
    finally:
        client.close()
    assert ridepool("runs", "list", "--redis-url", secured).returncode == 0
    wrong = secured.replace(PASSWORD, "wrong-pass")
    refused = ridepool("tokens", "list", "--redis-url", wrong)
    assert refused.returncode == 1 and refused.stdout == ""
    assert len(refused.stderr.splitlines()) == 1 and "wrong-pass" not in refused.stderr
    assert refused.stderr.startswith("ridepool: error: --redis-url redis://:***@127.0.0.1:")
    wants = "Redis refused the password, or wants one: give redis://:PASSWORD@host:port/db\n"
    assert refused.stderr.endswith(wants)
    bare = ridepool("tokens", "list", "--redis-url", secured.replace(f":{PASSWORD}@", ""))
    assert bare.returncode == 1 and bare.stderr.endswith(wants)


# -- runs -----------------------------------------------------------------------------------------


@pytest.fixture
def run(redis_client: redis.Redis) -> Iterator[str]:
    name = f"cli-{uuid.uuid4().hex[:10]}"
    yield name
    delete_prefix(redis_client, Keys.for_run(name).prefix)


def test_runs_list_show_delete(redis_url: str, redis_client: redis.Redis, run: str) -> None:
    keys = Keys.for_run(run)
    store = RedisFleetStore(redis_client, prefix=keys.prefix)
    settings = {"start_s": "0.0", "end_s": "120.0", "batch_interval_s": "60.0", "seed": "0"}
    store.claim_run(settings)
    store.set_clock(60.0)
    redis_client.set(keys.batch(1), "1")

    def shown() -> dict:
        listed = ridepool("runs", "list", "--json", "--redis-url", redis_url)
        assert listed.returncode == 0, listed.stderr
        (mine,) = [r for r in json.loads(listed.stdout) if r["run"] == run]
        assert len(mine["settings"].pop("incarnation")) == 16  # the run's identity
        return mine

    assert shown() == {"run": run, "settings": settings, "clock_s": 60.0, "keys": 3,
                       "finished": False, "expires_in_s": None}  # fmt: skip
    redis_client.set(keys.batch(2), "1")  # the last batch: ceil((120 - 0) / 60)
    assert shown()["finished"] is True
    one = ridepool("runs", "show", run, "--redis-url", redis_url)
    assert json.loads(one.stdout)["keys"] == 4
    assert run in ridepool("runs", "list", "--redis-url", redis_url).stdout
    gone = ridepool("runs", "delete", run, "--redis-url", redis_url)
    assert gone.returncode == 0 and gone.stderr == f"ridepool runs: deleted run {run!r} (4 keys)\n"
    assert list(redis_client.scan_iter(match=keys.pattern)) == []
    again = ridepool("runs", "show", run, "--redis-url", redis_url)
    assert again.returncode == 2 and again.stderr.startswith(f"ridepool: error: no run {run!r}")


@pytest.mark.parametrize("name", ["", "live*", "a b", "x?"])
def test_a_bad_run_name_is_one_error_line_naming_it(name: str, redis_url: str) -> None:
    for words in (["runs", "show", name], ["runs", "delete", name]):
        r = ridepool(*words, "--redis-url", redis_url)
        assert r.returncode == 2, r.stderr
        assert r.stderr == f"ridepool: error: run={name!r}: a run name is one or more of " + (
            "A-Z a-z 0-9 _ . { } -\n"
        )


def test_a_run_named_tokens_is_refused() -> None:
    with pytest.raises(ValueError, match="run='tokens': the name is reserved"):
        Keys.for_run("tokens")


@pytest.mark.anyio
async def test_a_finished_runs_keys_expire_after_keep_s(
    redis_url: str, redis_client: redis.Redis, run: str
) -> None:
    from auth_helpers import operator_token
    from dispatch_calls import END_S
    from dispatch_harness import tiny_scenario

    from dispatcher.api.app import create_app
    from dispatcher.api.settings import DispatcherSettings

    settings = DispatcherSettings(
        redis_url=redis_url, run=run, end_s=END_S, repositioning=False, keep_s=3600.0
    )
    app = create_app(settings, scenario=tiny_scenario(6, []))
    keys = Keys.for_run(run)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        headers = bearer(operator_token(app))
        async with httpx.AsyncClient(
            transport=transport, base_url="http://test", headers=headers
        ) as api:
            vehicle = {"vehicle_id": 0, "node": 100}
            assert (await api.post("/vehicles", json=vehicle)).status_code == 201
            assert (await api.post("/clock", json={"now_s": END_S - 60.0})).status_code == 200
            assert redis_client.pttl(keys.run) == -1  # not finished: kept
            assert (await api.post("/clock", json={"now_s": END_S})).status_code == 200
            first_ms = [int(redis_client.pttl(k)) for k in redis_client.scan_iter(keys.pattern)]
            # writes after the last batch: a report rewrites a vehicle's key, a new vehicle
            # makes keys anew; they expire with the run
            report = {"events": [{"kind": "position", "node": 101, "time_s": END_S}]}
            assert (await api.post("/vehicles/0/events", json=report)).status_code == 200
            late = {"vehicle_id": 1, "node": 102, "time_s": END_S}
            assert (await api.post("/vehicles", json=late)).status_code == 201
    left_ms = {text(k): int(redis_client.pttl(k)) for k in redis_client.scan_iter(keys.pattern)}
    assert first_ms and all(0 < ms <= 3600_000 for ms in first_ms)
    assert len(left_ms) > len(first_ms) and keys.vehicle(1) in left_ms
    assert all(0 < ms <= 3600_000 for ms in left_ms.values()), left_ms


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"
