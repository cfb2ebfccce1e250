"""`ridepool up` returns once the services answer, `ridepool replay` finds the run's token by
itself, `ridepool down` stops everything; `--fresh` lets a run be replayed again. Real processes
on 127.0.0.1, on a redis-server with a password; every wait is bounded."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import redis
from conftest import _free_port, _start_redis

from services.state.keys import Keys
from simulator_client.up.children import redis_child
from simulator_client.up.tokenfile import services_dir, token_path

pytestmark = [pytest.mark.slow, pytest.mark.redis]

RIDEPOOL = [sys.executable, "-m", "simulator_client.cli"]
PASSWORD = "up-test-pass"
SLICE = ["--scenario", "fleetpy-example", "--seed", "0", "--start", "0h", "--end", "20m"]
UP_S = 400.0
"""Bound on `ridepool up` (it waits for the services' health) and on one replay."""


def ridepool(*argv: str, timeout_s: float = UP_S) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "RIDEPOOL_TOKEN"}
    return subprocess.run(
        [*RIDEPOOL, *argv], capture_output=True, text=True, timeout=timeout_s, env=env
    )


@pytest.fixture
def secured(tmp_path: Path) -> Iterator[str]:
    import shutil

    exe = shutil.which("redis-server")
    assert exe is not None, "redis-server is not on PATH (apt-get install redis-server)"
    conf = tmp_path / "redis.conf"
    conf.write_text(f"requirepass {PASSWORD}\n")
    proc, url = _start_redis(exe, tmp_path, config=conf, password=PASSWORD)
    try:
        yield url.replace("redis://", f"redis://:{PASSWORD}@")
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.fixture
def port() -> Iterator[int]:
    """The dispatcher's port; afterwards `ridepool down` for it, whatever the test left."""
    import shutil

    p = _free_port()
    yield p
    ridepool("down", "--port", str(p), timeout_s=60.0)
    shutil.rmtree(services_dir(f"http://127.0.0.1:{p}"), ignore_errors=True)  # its logs


def healthz(port: int) -> int | None:
    try:
        return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2.0).status_code
    except httpx.HTTPError:
        return None


def test_up_replay_down_and_up_fresh(secured: str, port: int, tmp_path: Path) -> None:
    run = f"up-{uuid.uuid4().hex[:8]}"
    up = ["up", *SLICE, "--redis-url", secured, "--run", run, "--port", str(port),
          "--repositioning", "react", "--no-redis"]  # fmt: skip
    replay = ["replay", "--dispatcher", f"http://127.0.0.1:{port}", *SLICE, "--fleet", "5",
              "--repositioning", "react", "--no-progress", "--json"]  # fmt: skip
    started = ridepool(*up)
    assert started.returncode == 0, started.stderr
    assert PASSWORD not in started.stderr  # the URL is shown redacted
    assert healthz(port) == 200  # up returned: the services answer
    assert httpx.get(f"http://127.0.0.1:{port}/clock").status_code == 401
    dispatcher = f"http://127.0.0.1:{port}"
    token = token_path(dispatcher)
    assert stat.S_IMODE(token.stat().st_mode) == 0o600
    assert stat.S_IMODE(token.parent.stat().st_mode) == 0o700
    headers = {"Authorization": f"Bearer {token.read_text().strip()}"}
    assert httpx.get(f"{dispatcher}/clock", headers=headers).status_code == 200

    first = ridepool(*replay, "--out", str(tmp_path / "a"))  # no --token: the file's
    assert first.returncode == 0, first.stderr
    again = ridepool(*replay, "--out", str(tmp_path / "b"))
    assert again.returncode == 2 and "has already run batches" in again.stderr
    other = ridepool(*[w if w != "react" else "qt" for w in replay], "--out", str(tmp_path / "c"))
    assert other.returncode == 2
    assert other.stderr.splitlines()[-1].startswith(
        f"ridepool: error: repositioning: this replay has qt, run {run!r} has react; forecast: "
        f"this replay has perfect, run {run!r} has none"
    )

    down = ridepool("down", "--port", str(port), timeout_s=60.0)
    assert down.returncode == 0, down.stderr
    assert down.stderr.startswith("ridepool down: stopped repositioner ")
    assert healthz(port) is None and not token.exists()
    client = redis.Redis.from_url(secured)
    try:
        assert client.exists(Keys.for_run(run).run)  # the run's keys stay
        restarted = ridepool(*up, "--fresh")
        assert restarted.returncode == 0, restarted.stderr
        assert f"--fresh: deleted run {run!r}" in restarted.stderr
        second = ridepool(*replay, "--out", str(tmp_path / "d"))
        assert second.returncode == 0, second.stderr
        assert (tmp_path / "d" / "kpis.json").read_text() != ""
        assert ridepool("down", "--port", str(port), timeout_s=60.0).returncode == 0
    finally:
        for key in client.scan_iter(match=Keys.for_run(run).pattern):
            client.delete(key)
        client.close()


def test_up_gives_a_redis_it_starts_the_urls_password_in_a_private_file(tmp_path: Path) -> None:
    child = redis_child(f"redis://:{PASSWORD}@127.0.0.1:6401/0", config_dir=tmp_path)
    if child is None:
        pytest.fail("redis-server is not on PATH (apt-get install redis-server)")
    conf = tmp_path / "redis.conf"
    assert child.argv[1] == str(conf) and PASSWORD not in " ".join(child.argv)
    assert conf.read_text() == f'requirepass "{PASSWORD}"\n'
    assert stat.S_IMODE(conf.stat().st_mode) == 0o600


def test_services_dir_is_one_per_address() -> None:
    a = services_dir("http://127.0.0.1:8000")
    assert services_dir("http://localhost:8000/") == a == services_dir("http://0.0.0.0:8000")
    assert services_dir("http://127.0.0.1:8001") != a


def up_tokens(url: str, run: str) -> list[str]:
    """Ids of the operator tokens `ridepool up` made for `run` that Redis still holds."""
    from services.state.tokens import RedisTokenStore

    client = redis.Redis.from_url(url)
    try:
        records = RedisTokenStore(client).tokens()
    finally:
        client.close()
    return [r.token_id for r in records if (r.label or "").endswith(f" run {run}")]


@pytest.mark.parametrize("failure", ["a refused worker", "no time to start"])
def test_a_failed_up_leaves_no_token(failure: str, secured: str, port: int) -> None:
    from services.state.redis_store import RedisFleetStore

    run = f"up-{uuid.uuid4().hex[:8]}"
    up = ["up", *SLICE, "--redis-url", secured, "--run", run, "--port", str(port), "--no-redis",
          "--repositioning", "qt"]  # fmt: skip
    client = redis.Redis.from_url(secured)
    try:
        if failure == "a refused worker":  # the run was played with react before
            RedisFleetStore(client, prefix=Keys.for_run(run).prefix).claim_run(
                {"repositioning": "react"}
            )
        else:
            up += ["--startup-timeout-s", "0"]
        failed = ridepool(*up)
        assert failed.returncode == 1, failed.stderr
        (error,) = [x for x in failed.stderr.splitlines() if x.startswith("ridepool: error:")]
        if failure == "a refused worker":  # the worker's own reason, not only its log's path
            assert "repositioner exited with code 2" in error, error
            assert "repositioning: this worker has qt, the run has react" in error, error
        else:
            assert "not healthy after 0 s" in error, error
        assert up_tokens(secured, run) == []  # revoked
        assert not token_path(f"http://127.0.0.1:{port}").exists()
    finally:
        for key in client.scan_iter(match=Keys.for_run(run).pattern):
            client.delete(key)
        client.close()
