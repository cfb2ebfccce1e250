"""Fault injection: real processes killed -9 at exact points, restarted, and the run is the same.

A short slice (chicago 07:00-07:45, 46 batches, React repositioning: ticks at 07:00, 07:15,
07:30) runs through `ridepool dispatcher`, `ridepool repositioner` and `ridepool replay` on a
redis-server of the test's own with AOF (`appendfsync always`: with `everysec` a Redis killed
while its disk is slow loses the writes of up to 2 s it had acknowledged, as this test saw once
on a loaded machine: request ids handed out again). A seeded random schedule arms
kill points (`services.faults`, `RIDEPOOL_FAULT_POINT=name@key`) in each process: the dispatcher
mid-batch (planned, not committed), between commit and answer, at a tick while it waits, after
a tick's commit and with a step's answer ready; the worker mid-tick (after its snapshot, with its
orders planned) and after its push-and-ack; the replay client before a step, with an answer not
applied yet, and before its final report; Redis itself once (kill -9, restart on its AOF). Each
process killed is restarted with its next kill point armed (the client with `--resume`); the
final kpis.json, event log and tables must equal the embedded run's (`ridepool simulate`, which
tests/test_services_integration.py shows equal to an uninterrupted replay).

The second test restarts a Redis without persistence under a running run: the dispatcher must
answer 503 with one line, /healthz fail, the worker and the client stop, and nothing of the run
be written again into the empty store.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import httpx
import pytest
import redis
from auth_helpers import operator_token
from test_services_integration import RIDEPOOL, _free_port, assert_same_run
from test_services_integration import Proc as ServiceProc

from services.faults import ENV
from services.state.keys import Keys
from services.state.protocol import RUN_GONE
from simulator_client.cli.main import main

pytestmark = [pytest.mark.slow, pytest.mark.redis]

SLICE = ["--scenario", "chicago", "--seed", "0", "--start", "7h", "--end", "7:45"]
FLEET = "30"
ALGORITHM = "react"
LAST_BATCH = 45  # ceil(45 min / 60 s)
TICKS = (0, 1, 2)  # at batches 0, 15, 30
PER_TICK = 15
SCHEDULE_SEED = 11
RUN_S = 1200.0
"""Bound on the whole faulted run (kills and restarts included): a guard against a hang, not a
speed check, so far above the ~1-3 min it takes (a loaded machine must not fail it)."""
START_S = 300.0

# each kill point and where it lies in the run: (batch, stage) orders the points of a process
DISPATCHER_STAGES = ["batch.planned", "batch.committed", "tick.waiting", "tick.committed"]
DISPATCHER_STAGES += ["step.answer"]
WORKER_STAGES = ["tick.snapshot", "tick.planned", "tick.pushed"]
REPLAY_STAGES = ["step.start", "step.answered", "drained"]


@dataclass(frozen=True, order=True)
class Fault:
    position: tuple[int, int]
    """(batch, stage): when in the run it falls; a process's faults fire in this order."""
    process: str
    point: str
    key: int

    @property
    def armed(self) -> str:
        return f"{self.point}@{self.key}"


def schedule(seed: int) -> tuple[dict[str, list[Fault]], int]:
    """Every process's kill points, in run order, and the batch after which Redis is killed."""
    rng = random.Random(seed)
    out: dict[str, list[Fault]] = {"dispatcher": [], "repositioner": [], "replay": []}

    def add(process: str, stages: list[str], stage: str, key: int, batch: int) -> None:
        point = f"{process if process != 'repositioner' else 'worker'}.{stage}"
        out[process].append(Fault((batch, stages.index(stage)), process, point, key))

    # the dispatcher: three batches (not ticks), two ticks, distinct
    batches = rng.sample([k for k in range(1, LAST_BATCH) if k % PER_TICK], 3)
    for stage, k in zip(["batch.planned", "batch.committed", "step.answer"], batches, strict=True):
        add("dispatcher", DISPATCHER_STAGES, stage, k, k)
    for stage in ("tick.waiting", "tick.committed"):
        j = rng.choice(TICKS[1:])  # tick 0 is reached before the first restart could matter
        add("dispatcher", DISPATCHER_STAGES, stage, j, j * PER_TICK)
    for stage in WORKER_STAGES:
        j = rng.choice(TICKS)
        add("repositioner", WORKER_STAGES, stage, j, j * PER_TICK)
    for stage in ("step.start", "step.answered"):
        k = rng.randrange(1, LAST_BATCH + 1)
        add("replay", REPLAY_STAGES, stage, k, k)
    add("replay", REPLAY_STAGES, "drained", 0, LAST_BATCH + 1)
    for faults in out.values():
        faults.sort()
    return out, rng.randrange(5, LAST_BATCH - 5)


@dataclass
class Proc(ServiceProc):
    """One service, restarted by the test with another kill point armed each time."""

    faults: list[Fault] = field(default_factory=list)
    armed: Fault | None = None
    fired: list[Fault] = field(default_factory=list)

    def start(self, *extra: str) -> Proc:  # type: ignore[override]
        self.armed = self.faults.pop(0) if self.faults else None
        env = dict(os.environ)
        env.pop(ENV, None)
        if self.armed is not None:
            env[ENV] = self.armed.armed
        with open(self.log, "ab") as fh:
            fh.write(f"--- start {' '.join(extra)} armed {env.get(ENV)}\n".encode())
            self.popen = subprocess.Popen(
                [*self.argv, *extra], stdout=fh, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, env=env,
            )  # fmt: skip
        return self


@dataclass
class RedisServer:
    """A redis-server of the test's own on a free port; `restart` keeps port and data dir."""

    folder: Path
    persistent: bool
    port: int = field(default_factory=_free_port)
    popen: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        exe = "redis-server"
        persistence = ["--appendonly", "yes", "--appendfsync", "always"]
        if not self.persistent:
            persistence = ["--appendonly", "no"]
        argv = [exe, "--port", str(self.port), "--bind", "127.0.0.1", "--save", ""]
        argv += [*persistence, "--dir", str(self.folder)]
        self.log = open(self.folder / "redis.log", "ab")  # noqa: SIM115 (closed in kill)
        self.popen = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 20.0
        while True:
            try:
                if redis.Redis.from_url(self.url, socket_timeout=1.0).ping():
                    return
            except redis.RedisError:
                pass
            assert self.popen.poll() is None, (self.folder / "redis.log").read_text()
            assert time.monotonic() < deadline, "redis-server did not answer PING"
            time.sleep(0.02)

    def kill(self) -> None:
        assert self.popen is not None
        self.popen.kill()  # SIGKILL: no shutdown save, only what the AOF holds
        self.popen.wait()
        if self.log is not None:
            self.log.close()

    def client(self) -> redis.Redis:
        return redis.Redis.from_url(self.url, socket_timeout=5.0)


@pytest.fixture
def own_redis(tmp_path: Path) -> Iterator[list[RedisServer]]:
    made: list[RedisServer] = []
    yield made
    for server in made:
        if server.popen is not None and server.popen.poll() is None:
            server.kill()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    made: list[Proc] = []
    yield made
    for p in reversed(made):
        p.stop()


def _services(url: str, run: str, port: int, folder: Path, out: Path) -> dict[str, Proc]:
    """The three processes of a run; the replay with an operator token made in the store."""
    store = ["--redis-url", url, "--run", run]
    dispatcher = [*RIDEPOOL, "dispatcher", *SLICE, *store, "--host", "127.0.0.1"]
    worker = [*RIDEPOOL, "repositioner", *SLICE, *store, "--repositioning", ALGORITHM]
    replay = [*RIDEPOOL, "replay", "--dispatcher", f"http://127.0.0.1:{port}", *SLICE]
    replay += ["--fleet", FLEET, "--repositioning", ALGORITHM, "--out", str(out), "--no-progress"]
    replay += ["--token", operator_token(url)]
    return {
        "dispatcher": Proc("dispatcher", [*dispatcher, "--port", str(port)], folder / "d.log"),
        "repositioner": Proc("repositioner", worker, folder / "w.log"),
        "replay": Proc("replay", replay, folder / "r.log"),
    }


def _healthy(port: int) -> bool:
    try:
        return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1.0).status_code == 200
    except httpx.HTTPError:
        return False


def _wait(what: str, cond, procs: list[Proc], timeout_s: float = START_S) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not cond():
        for p in procs:
            code = p.poll()
            if code is not None and p.name != "replay":
                pytest.fail(f"{p.name} exited ({code}) waiting for {what}\n" + _logs(procs))
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}\n" + _logs(procs))
        time.sleep(0.05)


def _logs(procs: list[Proc]) -> str:
    return "\n".join(p.tail() for p in procs)


def test_processes_killed_at_every_kill_point_and_restarted_give_the_same_run(
    own_redis, procs, tmp_path, tmp_path_factory
):
    faults, redis_after = schedule(SCHEDULE_SEED)
    planned = sum(len(f) for f in faults.values()) + 1  # + the Redis kill
    server = RedisServer(tmp_path, persistent=True)
    own_redis.append(server)
    server.start()
    port, out, run = _free_port(), tmp_path / "replay", f"faults-{uuid.uuid4().hex[:8]}"
    svc = _services(server.url, run, port, tmp_path, out)
    for name, p in svc.items():
        p.faults = list(faults[name])
        procs.append(p)
    svc["dispatcher"].start()
    svc["repositioner"].start()
    _wait("the dispatcher's /healthz", lambda: _healthy(port), procs)
    svc["replay"].start()
    store, run_prefix = server.client(), Keys.for_run(run).prefix
    redis_killed = False
    deadline = time.monotonic() + RUN_S
    while True:
        replay = svc["replay"]
        if replay.poll() == 0:
            break
        for p in procs:
            code = p.poll()
            if code is None:
                continue
            if code != -signal.SIGKILL or p.armed is None:
                pytest.fail(f"{p.name} exited with {code}\n" + _logs(procs))
            if p is replay and not _healthy(port):
                continue  # restart the client once the dispatcher answers again
            p.fired.append(p.armed)
            p.start(*(["--resume"] if p is replay else []))
        if not redis_killed and int(store.get(f"{run_prefix}:ack:dispatcher") or 0) >= redis_after:
            server.kill()
            server.start()  # the same port and AOF: nothing acknowledged is lost
            store = server.client()
            redis_killed = True
        if time.monotonic() > deadline:
            pytest.fail(f"the faulted run took over {RUN_S:.0f} s\n" + _logs(procs))
        time.sleep(0.05)
    fired = [f for p in procs for f in p.fired]
    assert sorted(fired) == sorted(f for fs in faults.values() for f in fs), _logs(procs)
    assert redis_killed and len(fired) + 1 == planned == 12  # 11 kill points and Redis
    for p in procs:
        text = p.log.read_text(errors="replace")
        for f in p.fired:
            assert f"fault point {f.armed}: SIGKILL" in text
    embedded = tmp_path_factory.mktemp("embedded")
    argv = ["simulate", *SLICE, "--fleet", FLEET, "--repositioning", ALGORITHM]
    assert main([*argv, "--out", str(embedded), "--no-progress", "--json"]) == 0
    assert_same_run(out, embedded)


def test_a_redis_restarted_without_persistence_is_refused_not_refilled(own_redis, procs, tmp_path):
    server = RedisServer(tmp_path, persistent=False)
    own_redis.append(server)
    server.start()
    port, run = _free_port(), f"lost-{uuid.uuid4().hex[:8]}"
    svc = _services(server.url, run, port, tmp_path, tmp_path / "replay")
    procs.extend(svc.values())
    svc["dispatcher"].start()
    svc["repositioner"].start()
    _wait("the dispatcher's /healthz", lambda: _healthy(port), procs)
    svc["replay"].start()
    prefix = Keys.for_run(run).prefix
    client = server.client()
    _wait("batch 20", lambda: int(client.get(f"{prefix}:ack:dispatcher") or 0) >= 20, procs)
    server.kill()
    server.start()  # empty: no AOF, no snapshot
    client = server.client()
    for name in ("replay", "repositioner"):
        p = svc[name]
        assert p.popen is not None
        try:
            code = p.popen.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{name} did not stop after the store lost the run\n" + _logs(procs))
        text = p.log.read_text(errors="replace")
        assert code == 1, f"{name} exited {code}\n" + text[-3000:]
        assert f"ridepool: error: the store lost run '{run}'" in text or (
            f"the store lost run '{run}': {RUN_GONE}" in text
        ), text[-3000:]
    health = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5.0)
    assert health.status_code == 503
    assert health.json()["detail"] == (f"the store lost run '{run}': {RUN_GONE}")
    # the token went with the run: its call says the run is lost, not that the token is bad
    auth = {"Authorization": f"Bearer {svc['replay'].argv[-1]}"}
    step = httpx.post(
        f"http://127.0.0.1:{port}/clock", json={"now_s": 30000.0}, headers=auth, timeout=30.0
    )
    assert step.status_code == 503 and step.json()["error"] == "run_lost"
    for path in ("/clock", "/clock/answers"):
        got = httpx.get(f"http://127.0.0.1:{port}{path}", headers=auth, timeout=5.0)
        assert got.status_code == 503
    assert sorted(client.scan_iter(match=f"{prefix}:*")) == []  # nothing re-created from zero
