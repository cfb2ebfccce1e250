"""The dispatcher app as a whole: clock modes, health, metrics, Redis left as it was by refused
calls, the lifespan opening Redis (with `httpx.AsyncClient`), settings and the command line."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import anyio
import httpx
import pytest
import redis
from asgi_sync import sync_client
from auth_helpers import bearer, operator_token
from conftest import delete_prefix
from dispatch_calls import END_S, app_for, assigned_trip, ok, position, refused, trip
from dispatch_harness import tiny_scenario

from dispatcher.api.app import create_app
from dispatcher.api.cli import settings_from_args
from dispatcher.api.settings import DispatcherSettings
from services.state.memory import MemoryFleetStore
from services.state.protocol import FleetStore
from services.state.redis_store import RedisFleetStore
from simulator_client.cli.main import build_parser


@pytest.fixture
def sc():
    return tiny_scenario(6, [])


@pytest.fixture
def api(store: FleetStore, sc) -> Iterator[httpx.Client]:
    with sync_client(app_for(store, sc)) as client:
        yield client


# -- clock modes, health, metrics ----------------------------------------------------------------


def test_live_mode_refuses_post_clock(store: FleetStore, sc) -> None:
    with sync_client(app_for(store, sc, clock="live")) as api:
        message = refused(api.post("/clock", json={"now_s": 60.0}), 409)
        assert message == "now_s: the dispatcher runs in live mode; its clock is the wall clock"
        assert ok(api.get("/clock"))["mode"] == "live"


def test_health_and_metrics(api: httpx.Client, store: FleetStore) -> None:
    health = ok(api.get("/healthz"))
    assert health == {"status": "ok", "reason": None, "store": type(store).__name__, "run": None}
    assigned_trip(api)
    response = api.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain; version=0.0.4")
    lines = response.text.splitlines()
    for line in [
        'ridepool_dispatcher_requests_total{status="pending"} 1',
        'ridepool_dispatcher_requests_total{status="assigned"} 1',
        'ridepool_dispatcher_requests_total{status="picked_up"} 0',
        "ridepool_dispatcher_batches_total 2",
        "ridepool_dispatcher_batch_duration_seconds_count 2",
        "ridepool_dispatcher_orders_applied_total 0",
        "ridepool_batch_failures_total 0",
        'ridepool_dispatcher_requests_total{status="no_show"} 0',
        "# TYPE ridepool_dispatcher_batch_duration_seconds summary",
    ]:
        assert line in lines
    assert (
        sum(line.startswith("ridepool_dispatcher_batch_duration_seconds{") for line in lines) == 3
    )


# -- Redis: a refused call leaves no key ---------------------------------------------------------


@pytest.mark.redis
def test_refused_calls_leave_redis_as_it_was(redis_client: redis.Redis, prefix: str, sc) -> None:
    store = RedisFleetStore(redis_client, prefix=prefix)
    with sync_client(app_for(store, sc)) as api:
        assigned_trip(api)

        def dump() -> dict[bytes, bytes]:
            keys = sorted(redis_client.scan_iter(match=f"{prefix}:*"))
            return {k: redis_client.dump(k) for k in keys}

        before = dump()
        assert before
        late = trip(client_request_id="late", time_s=1.0)  # before the clock
        for body in [trip(origin=999), late, trip(client_request_id="x", time_s=-5.0)]:
            assert api.post("/requests", json=body).status_code == 422
        assert api.post("/requests", json=trip(origin=103)).status_code == 409
        bad_fleet = {"vehicles": [{"vehicle_id": 0, "events": [position(101, 70.0)]},
                                  {"vehicle_id": 4, "events": []}]}  # fmt: skip
        assert api.post("/vehicles/events", json=bad_fleet).status_code == 422
        assert api.post("/vehicles", json={"vehicle_id": 0, "node": 100}).status_code == 409
        assert api.post("/clock", json={"now_s": 1.0}).status_code == 422
        assert dump() == before


# -- the app's lifespan, settings and command line -----------------------------------------------


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.mark.redis
@pytest.mark.anyio
async def test_lifespan_opens_redis_and_async_client(redis_url: str, sc) -> None:
    run = f"test-{uuid.uuid4().hex[:12]}"
    settings = DispatcherSettings(redis_url=redis_url, run=run, end_s=END_S, repositioning=False)
    app = create_app(settings, scenario=sc)
    try:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            headers = bearer(operator_token(app))
            async with httpx.AsyncClient(
                transport=transport, base_url="http://test", headers=headers
            ) as client:
                health = (await client.get("/healthz")).json()
                assert health == {
                    "status": "ok",
                    "reason": None,
                    "store": "RedisFleetStore",
                    "run": f"ridepool:{run}",
                }
                created = await client.post("/requests", json=trip())
                assert created.status_code == 201
        assert getattr(app.state, "core", None) is not None
    finally:
        client = redis.Redis.from_url(redis_url)
        assert client.exists(f"ridepool:{run}:request:0")
        delete_prefix(client, f"ridepool:{run}")
        client.close()


def test_settings_from_the_environment_and_the_command_line(monkeypatch) -> None:
    monkeypatch.setenv("RIDEPOOL_DISPATCHER_RUN", "exp-7")
    monkeypatch.setenv("RIDEPOOL_DISPATCHER_ASSIGNMENT", "insertion")
    monkeypatch.setenv("RIDEPOOL_DISPATCHER_SCENARIO", "fleetpy-example")
    s = DispatcherSettings()
    assert (s.key_prefix, s.assignment, s.slice_end_s, s.clock) == (
        "ridepool:exp-7",
        "insertion",
        7200.0,
        "replay",
    )
    args = build_parser().parse_args(
        ["dispatcher", "--start", "1h", "--end", "1h30m", "--run", "exp-8", "--no-repositioning"]
    )
    s = settings_from_args(args)
    assert (s.run, s.start_s, s.end_s, s.repositioning, s.assignment, s.scenario) == (
        "exp-8",
        3600.0,
        5400.0,
        False,
        "insertion",
        "fleetpy-example",
    )
    assert args.func.__name__ == "cmd_dispatcher" and (args.host, args.port) == ("127.0.0.1", 8000)
    with pytest.raises(ValueError, match="run='a:b': a run name may not contain ':'"):
        DispatcherSettings(run="a:b")
    bad = build_parser().parse_args(["dispatcher", "--start", "2h", "--end", "1h"])
    with pytest.raises(ValueError, match=r"slice start 02:00 \(--start .*not before its end 01:00"):
        settings_from_args(bad)


def test_the_dispatcher_falls_back_to_the_workers_variables(monkeypatch) -> None:
    monkeypatch.setenv("RIDEPOOL_REDIS_URL", "redis://redis:6379/0")
    monkeypatch.setenv("RIDEPOOL_RUN", "shared")
    s = settings_from_args(build_parser().parse_args(["dispatcher"]))
    assert (s.redis_url, s.run) == ("redis://redis:6379/0", "shared")  # as the worker reads
    monkeypatch.setenv("RIDEPOOL_DISPATCHER_RUN", "own")  # its own variable wins
    s = settings_from_args(build_parser().parse_args(["dispatcher"]))
    assert s.run == "own"
    s = settings_from_args(build_parser().parse_args(["dispatcher", "--run", "flag"]))
    assert s.run == "flag"  # and the command line over both
    with pytest.raises(SystemExit):
        build_parser().parse_args(["dispatcher", "--log-level", "verbose"])


def test_a_bad_setting_from_the_environment_names_the_variable(monkeypatch, capsys) -> None:
    """A value read from RIDEPOOL_DISPATCHER_* is named by its variable (the user typed no
    option), one from the command line by its option; a variable that names no setting (a typo)
    is a warning line, not ignored without a word."""
    from simulator_client.cli.main import main

    monkeypatch.setenv("RIDEPOOL_DISPATCHER_MAX_SNAP_M", "-5")
    monkeypatch.setenv("RIDEPOOL_DISPATCHER_STRAT_S", "1")
    monkeypatch.setenv("RIDEPOOL_DISPATCHER_URL", "http://127.0.0.1:9")  # the replay's: no warning
    assert main(["dispatcher"]) == 2  # refused before the port is bound
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "ridepool: warning: RIDEPOOL_DISPATCHER_STRAT_S is not a dispatcher setting; ignored "
        "(`ridepool env` lists the variables, `ridepool dispatcher --help` the settings)",
        "ridepool: error: RIDEPOOL_DISPATCHER_MAX_SNAP_M='-5': Input should be greater than 0",
    ], err
    monkeypatch.delenv("RIDEPOOL_DISPATCHER_STRAT_S")
    monkeypatch.setenv("RIDEPOOL_DISPATCHER_MAX_SNAP_M", "300")
    assert main(["dispatcher", "--max-snap-m", "-7"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "ridepool: error: --max-snap-m=-7.0: Input should be greater than 0"
    ]


@pytest.mark.anyio
async def test_live_mode_runs_its_batches_in_the_lifespan(sc) -> None:
    app = app_for(MemoryFleetStore(), sc, clock="live")
    core = app.state.core
    async with app.router.lifespan_context(app):
        with anyio.fail_after(30):  # a bound on the wait, not a timing assertion
            while core.clock().batch_no is None:
                await anyio.sleep(0.01)
    assert core.clock().batch_no == 0  # the batch at start_s ran at once; the next is 60 s away
    assert core.counters.snapshot().batches == 1
