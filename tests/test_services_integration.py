"""The services path end to end: real redis-server, `ridepool dispatcher` (uvicorn) and
`ridepool repositioner` as separate processes on 127.0.0.1, driven by `ridepool replay`; it must
give exactly the KPIs (and the event log) of `ridepool simulate` on the same slice.

Every process is started by a fixture whose finalizer stops it (SIGTERM, then SIGKILL), and every
wait has a deadline, so a hung service fails the test instead of hanging it.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pandas as pd
import pytest
import redis
from auth_helpers import operator_token
from conftest import delete_prefix

from services.state.keys import Keys
from services.state.redis_store import RedisFleetStore
from simulator_client.cli.main import main
from simulator_client.run.kpis import deterministic_kpis
from simulator_client.world.events import read_events

pytestmark = [pytest.mark.slow, pytest.mark.redis]

SLICE = ["--scenario", "chicago", "--seed", "0", "--start", "7h", "--end", "8h"]
FLEET = "60"
RIDEPOOL = [sys.executable, "-m", "simulator_client.cli"]
STARTUP_S = 900.0
"""Guard on a service's start (a cold cache builds the all-pairs tables first, and a fresh
checkout compiles the kernels): against a hang, not a speed check, so far above the usual."""
RUN_S = 1200.0
"""Guard on one replay of the slice (as STARTUP_S: a hang, not a speed check)."""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Proc:
    name: str
    argv: list[str]
    log: Path
    popen: subprocess.Popen[bytes] | None = None
    stopped: bool = False
    """Stopped on purpose (not a failure when it is seen to have exited)."""

    def start(self) -> Proc:
        with open(self.log, "ab") as fh:
            self.popen = subprocess.Popen(
                self.argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
        return self

    def stop(self, sig: int = signal.SIGTERM) -> None:
        self.stopped = True
        p = self.popen
        if p is None or p.poll() is not None:
            return
        p.send_signal(sig)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    def poll(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def tail(self) -> str:
        text = self.log.read_text(errors="replace") if self.log.exists() else ""
        return f"--- {self.name} ({self.log}) ---\n{text[-3000:]}"


@dataclass
class Services:
    """Dispatcher + worker of one run (a unique key prefix) on the session's Redis."""

    redis_url: str
    run: str
    workdir: Path
    repositioning: str
    port: int = field(default_factory=_free_port)
    procs: list[Proc] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def store_args(self) -> list[str]:
        return ["--redis-url", self.redis_url, "--run", self.run]

    def start_dispatcher(self) -> Proc:
        argv = [*RIDEPOOL, "dispatcher", *SLICE, *self.store_args()]
        argv += ["--host", "127.0.0.1", "--port", str(self.port)]
        return self._start("dispatcher", argv)

    def start_worker(self) -> Proc:
        argv = [*RIDEPOOL, "repositioner", *SLICE, *self.store_args()]
        argv += ["--repositioning", self.repositioning]
        return self._start("repositioner", argv)

    def _start(self, name: str, argv: list[str]) -> Proc:
        proc = Proc(name, argv, self.workdir / f"{name}.log").start()
        self.procs.append(proc)
        return proc

    def replay(self, out: Path, *extra: str) -> Proc:
        argv = [*RIDEPOOL, "replay", "--dispatcher", self.url, *SLICE, "--fleet", FLEET]
        argv += ["--token", operator_token(self.redis_url), "--run", self.run]
        argv += ["--repositioning", self.repositioning, "--out", str(out), "--no-progress"]
        return self._start("replay", [*argv, *extra])

    def store(self) -> RedisFleetStore:
        return RedisFleetStore(
            redis.Redis.from_url(self.redis_url), prefix=Keys.for_run(self.run).prefix
        )

    def wait(self, what: str, cond: Callable[[], bool], timeout_s: float = STARTUP_S) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            for p in self.procs:
                if p.stopped or p.popen is None:
                    continue
                if p.popen.poll() is not None:
                    pytest.fail(
                        f"{p.name} exited ({p.popen.returncode}) waiting for {what}\n" + self.logs()
                    )
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}\n" + self.logs())
            time.sleep(0.05)

    def wait_healthy(self, store: RedisFleetStore) -> None:
        self.wait("the dispatcher's /healthz", self._healthz)
        self.wait("the worker's heartbeat", lambda: store.alive("repositioner"))

    def _healthz(self) -> bool:
        try:
            return httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    def finish(self, proc: Proc) -> None:
        """Wait for a one-shot process (the replay) to exit 0."""
        assert proc.popen is not None
        try:
            code = proc.popen.wait(timeout=RUN_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{proc.name} did not finish in {RUN_S:.0f} s\n" + self.logs())
        assert code == 0, f"{proc.name} exited with {code}\n" + self.logs()

    def logs(self) -> str:
        return "\n".join(p.tail() for p in self.procs)

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture
def services(redis_url: str, tmp_path: Path) -> Iterator[Callable[[str], Services]]:
    """A factory of started services; the finalizer stops them and deletes the run's keys."""
    made: list[Services] = []

    def make(repositioning: str) -> Services:
        s = Services(redis_url, f"it-{uuid.uuid4().hex[:10]}", tmp_path, repositioning)
        made.append(s)
        return s

    yield make
    client = redis.Redis.from_url(redis_url)
    try:
        for s in made:
            s.stop_all()
            delete_prefix(client, Keys.for_run(s.run).prefix)
    finally:
        client.close()


_simulated: dict[str, Path] = {}


def simulated(repositioning: str, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`ridepool simulate` of the slice (once per algorithm per session)."""
    if repositioning not in _simulated:
        out = tmp_path_factory.mktemp(f"simulate-{repositioning}")
        argv = ["simulate", *SLICE, "--fleet", FLEET, "--repositioning", repositioning]
        assert main([*argv, "--out", str(out), "--no-progress", "--json"]) == 0
        _simulated[repositioning] = out
    return _simulated[repositioning]


def assert_same_run(replayed: Path, embedded: Path) -> None:
    a = deterministic_kpis(json.loads((replayed / "kpis.json").read_text()))
    b = deterministic_kpis(json.loads((embedded / "kpis.json").read_text()))
    assert {k: a[k] for k in sorted(a) if a[k] != b.get(k)} == {}
    assert a == b
    events_a, events_b = (
        read_events(replayed / "events.parquet"),
        read_events(embedded / "events.parquet"),
    )
    assert len(events_a) == len(events_b)
    first = next(
        (i for i, (x, y) in enumerate(zip(events_a, events_b, strict=True)) if x != y), None
    )
    assert first is None, f"event {first}: {events_a[first]} != {events_b[first]}"
    for name in ("fleet_states.csv", "zones.csv", "zones.geojson"):
        assert (replayed / name).read_text() == (embedded / name).read_text(), name
    for name in ("requests.parquet", "vehicles.parquet"):
        pd.testing.assert_frame_equal(
            pd.read_parquet(replayed / name), pd.read_parquet(embedded / name)
        )


@pytest.mark.parametrize("repositioning", ["react", "qt", "hor"])
def test_replay_through_the_services_equals_the_embedded_run(
    services, repositioning, tmp_path, tmp_path_factory
):
    s = services(repositioning)
    store = s.store()
    s.start_dispatcher()
    s.start_worker()
    s.wait_healthy(store)
    out = tmp_path / "replay"
    s.finish(s.replay(out))
    assert store.acked_tick("repositioner") == 3  # ticks 07:00, 07:15, 07:30, 07:45
    assert_same_run(out, simulated(repositioning, tmp_path_factory))
    solver = json.loads((out / "kpis.json").read_text())["solver"]
    assert solver["assignment_ilps"] > 0  # the dispatcher's counts reached the replay
    if repositioning == "hor":  # and the worker's, through the orders stream
        assert solver["hor_solves"] == 4


def test_a_worker_killed_mid_run_is_restarted_and_the_run_is_the_same(
    services, tmp_path, tmp_path_factory
):
    s = services("react")
    store = s.store()
    s.start_dispatcher()
    worker = s.start_worker()
    s.wait_healthy(store)
    out = tmp_path / "replay"
    replay = s.replay(out, "--sequential")  # the other path of steps 1-2 (see replay.py)

    def acked(process: str) -> int:
        value = store.acked_tick(process)
        return -1 if value is None else value

    s.wait("tick 1 done", lambda: acked("repositioner") >= 1, RUN_S)
    worker.stop(signal.SIGKILL)
    assert worker.popen is not None and worker.popen.returncode == -signal.SIGKILL
    # the dispatcher commits the batch of tick 2 (07:30) and then waits for an ack nobody gives
    s.wait("the batch of tick 2", lambda: acked("dispatcher") >= 30, RUN_S)
    time.sleep(0.5)
    assert acked("repositioner") == 1 and replay.popen is not None and replay.popen.poll() is None
    s.start_worker()  # a new process: resumes at tick 2
    s.finish(replay)
    assert acked("repositioner") == 3
    assert "next tick 2" in (tmp_path / "repositioner.log").read_text()
    assert_same_run(out, simulated("react", tmp_path_factory))
