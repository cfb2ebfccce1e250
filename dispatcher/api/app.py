"""`create_app(settings)`: the dispatcher's FastAPI application.

Without a `store`, the lifespan opens the Redis client of `settings.redis_url` (and closes it at
shutdown) and keeps the run's keys under `settings.key_prefix`; without a `scenario`, it builds
the scenario of the settings (network tables come from the cache: about a second warm). Given
both, the app is ready at once, also without its lifespan (as `httpx.ASGITransport` runs it).
In live mode the lifespan runs a task that fires the batches on the wall clock.

Before it serves, the app claims the run's settings in the store (`run_settings`: slice,
intervals, scenario, seed; `services.state.run_settings`): a run whose stored settings differ
(a worker started with another slice, an older dispatcher) is refused with `RunMismatch`, its
message naming each setting and both values.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Callable
from typing import TYPE_CHECKING, Any

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline

from dispatcher.api import (
    routes_clock,
    routes_network,
    routes_requests,
    routes_resume,
    routes_run,
    routes_stream,
    routes_vehicles,
)
from dispatcher.api.auth import OPEN, install_auth
from dispatcher.api.convert import Wire
from dispatcher.api.errors import install_error_handlers
from dispatcher.api.geojson import NetworkGeo
from dispatcher.api.limits import BodyLimit
from dispatcher.api.openapi_errors import document_errors
from dispatcher.api.settings import DispatcherSettings
from dispatcher.service import DispatcherCore
from services.state.run_settings import RunMismatch, claim_or_refuse, seconds

if TYPE_CHECKING:
    from dispatcher.service import WaitForAck
    from services.scenario import Scenario
    from services.state.protocol import FleetStore
    from services.state.redis_store import RedisFleetStore

log = logging.getLogger(__name__)

REDIS_CONNECT_TIMEOUT_S = 5.0
REDIS_TIMEOUT_S = 30.0
"""A store call that gets no answer in this time fails (503) instead of hanging a thread."""
DESCRIPTION = """Batch assignment of ride-pooling requests (docs/SERVICES.md).

Nodes are the network's external ids; wherever a body takes a node it also takes a WGS84
point `{"lat": 41.9484, "lon": -87.6553}`, snapped to the nearest access node (refused, 422,
beyond `--max-snap-m`). Every answer that names a node gives its `lat`/`lon` beside it. Times
are seconds since the scenario's midnight. Bodies over `--max-body-bytes` (1 MiB; the bulk calls
and POST /clock: `--max-bulk-body-bytes`, 32 MiB) are refused with 413 unread; NaN, Infinity,
unknown fields and ints beyond 64 bits with 422."""
TAGS = [
    {"name": "requests", "description": "Trip requests: post (by node or lat/lon), read, cancel."},
    {"name": "vehicles", "description": "Register vehicles, read the fleet, report events."},
    {"name": "clock", "description": "The clock: read it; in replay mode, step it."},
    {"name": "network", "description": "The road network and zones (GeoJSON, WGS84)."},
    {"name": "map", "description": "The live fleet map page and its event stream (SSE)."},
    {"name": "operations", "description": "Health check and Prometheus metrics."},
]
OPERATIONS_PATHS = ("/healthz", "/metrics")
"""Routes shown under the "operations" tag whatever their router's tag."""


def create_app(
    settings: DispatcherSettings | None = None,
    *,
    store: FleetStore | None = None,
    scenario: Scenario | None = None,
    wait_for_ack: WaitForAck | None = None,
    assign: Any = None,
) -> FastAPI:
    """The app of one run. `wait_for_ack` and `assign` are test seams (see `DispatcherCore`)."""
    settings = settings or DispatcherSettings()

    def install(app: FastAPI, st: FleetStore, sc: Scenario) -> None:
        core = DispatcherCore(
            st,
            sc,
            assignment_config=settings.assignment_config(),
            start_s=settings.start_s,
            end_s=settings.slice_end_s,
            clock_mode=settings.clock,
            repositioning=settings.repositioning,
            repositioning_interval_s=settings.repositioning_interval_s,
            ack_timeout_s=settings.ack_timeout_s,
            wait_for_ack=wait_for_ack,
            assign=assign,
            speed=settings.speed,
            live_start_s=settings.live_start_s(),
            offline_after_s=settings.offline_after_s,
        )
        mine = run_settings(settings, sc)
        claim_or_refuse(st, mine, who="this dispatcher", run=settings.run)
        app.state.run_settings = mine
        app.state.run_name = settings.run
        app.state.core = core
        app.state.wire = Wire(sc.network, max_snap_m=settings.max_snap_m)
        app.state.geo = NetworkGeo(sc.network, sc.zoning)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        client = None
        if getattr(app.state, "core", None) is None:
            st = store
            if st is None:
                st, client = open_redis_store(settings)
                app.state.on_finished = finished_hook(st, settings)
            sc = scenario
            if sc is None:
                from services.scenario_build import build_scenario

                sc = await asyncio.to_thread(build_scenario, settings.scenario_config())
            try:
                await asyncio.to_thread(install, app, st, sc)
            except RunMismatch as exc:
                log.error("ridepool: error: %s", exc)  # one line, before uvicorn's traceback
                if client is not None:
                    client.close()
                raise
        pulse = BatchPulse(asyncio.get_running_loop())
        app.state.core.add_batch_listener(pulse)
        app.state.batches = pulse
        live = None
        if settings.clock == "live":
            live = asyncio.create_task(_live_loop(app), name="live-batches")
        try:
            yield
        finally:
            if live is not None:
                live.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await live
            if client is not None:
                client.close()

    # fastapi-offline: /docs and /redoc with the Swagger UI and ReDoc assets of the package,
    # served from /static-offline-docs (no CDN)
    app = FastAPIOffline(
        title="ridepool dispatcher",
        description=DESCRIPTION,
        openapi_tags=TAGS,
        lifespan=lifespan,
    )
    app.state.run = settings.key_prefix if store is None else None
    app.state.on_finished = None
    """Called once after the run's last batch (the Redis store: its keys expire after keep_s)."""
    if store is not None and scenario is not None:
        install(app, store, scenario)
    install_error_handlers(app)
    app.add_middleware(
        BodyLimit,
        max_bytes=settings.max_body_bytes,
        max_bulk_bytes=settings.max_bulk_body_bytes,
    )
    install_auth(app, enabled=settings.auth)  # before the routes: each one gets the check
    for module in (routes_requests, routes_vehicles, routes_clock, routes_network, routes_run):
        app.include_router(module.router)
    app.include_router(routes_stream.router)
    app.include_router(routes_resume.router)
    _tag_operations(app)
    return app


def _tag_operations(app: FastAPI) -> None:
    """Show /healthz and /metrics under their own tag (their router is the clock's), and every
    operation's error answers (`openapi_errors`): the generated schema is edited ("extending
    OpenAPI" in FastAPI's docs), the routes are not."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        schema = generate()  # cached by FastAPI: the edit below is made once and kept
        for path in OPERATIONS_PATHS:
            for operation in schema["paths"].get(path, {}).values():
                operation["tags"] = ["operations"]
        document_errors(schema, auth=app.state.auth, open_operations=OPEN)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def open_redis_store(settings: DispatcherSettings) -> tuple[RedisFleetStore, Any]:
    """The Redis fleet store of the run, and its client (the caller closes it)."""
    import redis  # only here: the rest of the service takes the store it is given

    from services.state.redis_store import RedisFleetStore

    client = redis.Redis.from_url(
        settings.redis_url,
        socket_connect_timeout=REDIS_CONNECT_TIMEOUT_S,
        socket_timeout=REDIS_TIMEOUT_S,
        health_check_interval=30,
    )
    return RedisFleetStore(client, prefix=settings.key_prefix), client


def finished_hook(store: RedisFleetStore, settings: DispatcherSettings) -> Callable[[], None]:
    """What runs when the run's last batch committed: its keys expire after `keep_s`, and so
    do the keys the dispatcher writes after it (`RedisFleetStore.expire_run`)."""

    def finished() -> None:
        store.expire_run(settings.keep_s)

    return finished


def run_settings(settings: DispatcherSettings, scenario: Scenario) -> dict[str, str]:
    """What the dispatcher claims as the run's settings (`FleetStore.claim_run`)."""
    return {
        "start_s": seconds(settings.start_s),
        "end_s": seconds(settings.slice_end_s),
        "batch_interval_s": seconds(scenario.params.batch_interval_s),
        "repositioning_interval_s": seconds(settings.repositioning_interval_s),
        "scenario": settings.scenario,
        "seed": str(settings.seed),
        "assignment": settings.assignment,
        "reassign_unpicked": str(not settings.lock_assigned).lower(),
        # without a worker the run has no repositioning: a worker claiming one is refused
        **({} if settings.repositioning else {"repositioning": "none"}),
    }


class BatchPulse:
    """A batch listener that wakes the long-polls waiting in the event loop (`wait`)."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._event = asyncio.Event()

    def __call__(self, event: object) -> None:  # the batch's thread: hand over, never block
        self._loop.call_soon_threadsafe(self._pulse)

    def _pulse(self) -> None:
        self._event.set()
        self._event = asyncio.Event()

    async def wait(self, timeout_s: float) -> None:
        """Until the next batch (or orders) or `timeout_s`, whichever comes first."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._event.wait(), timeout_s)


LIVE_POLL_S = 0.25
"""Wall seconds between two looks at the worker's orders while no batch is due."""
LIVE_RETRY_S = (0.5, 1.0, 2.0, 5.0)
"""Back-off of the live loop while it cannot run at all (the store unreachable)."""


async def _live_loop(app: FastAPI) -> None:
    """Fire each batch when its time comes on the live clock, and apply the worker's orders
    when they arrive; stop after the last batch (then the run's keys start to expire, as after
    replay mode's last `POST /clock`). A failed batch is isolated inside `run_live`; what fails
    here is the store itself: logged once per distinct error, retried with back-off,
    `/healthz` degraded meanwhile."""
    core: DispatcherCore = app.state.core
    failures = 0
    last_error = None
    while True:
        delay = core.seconds_to_next_batch()
        if delay is None:
            log.info("live mode: the last batch ran")
            hook, app.state.on_finished = app.state.on_finished, None
            if hook is not None:
                await asyncio.to_thread(hook)
            return
        await asyncio.sleep(min(delay, LIVE_POLL_S))
        try:
            await asyncio.to_thread(core.run_live)
        except Exception as exc:  # keep serving: the next round retries
            error = f"{type(exc).__name__}: {exc}"
            if error != last_error:
                log.exception("live loop failed; retrying")
            last_error = error
            core.health.loop_failed(f"the live loop cannot run: {error}")
            await asyncio.sleep(LIVE_RETRY_S[min(failures, len(LIVE_RETRY_S) - 1)])
            failures += 1
            continue
        failures, last_error = 0, None
