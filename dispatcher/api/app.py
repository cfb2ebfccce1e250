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
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Any

from fastapi import FastAPI

from dispatcher.api import routes_clock, routes_requests, routes_resume, routes_vehicles
from dispatcher.api.convert import Wire
from dispatcher.api.errors import install_error_handlers
from dispatcher.api.settings import DispatcherSettings
from dispatcher.service import DispatcherCore
from services.state.run_settings import RunMismatch, claim_or_refuse, seconds

if TYPE_CHECKING:
    from dispatcher.service import WaitForAck
    from services.scenario import Scenario
    from services.state.protocol import FleetStore

log = logging.getLogger(__name__)

REDIS_CONNECT_TIMEOUT_S = 5.0
REDIS_TIMEOUT_S = 30.0
"""A store call that gets no answer in this time fails (503) instead of hanging a thread."""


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
        )
        claim_or_refuse(st, run_settings(settings, sc), who="this dispatcher", run=settings.run)
        app.state.core = core
        app.state.wire = Wire(sc.network)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        client = None
        if getattr(app.state, "core", None) is None:
            st = store
            if st is None:
                import redis  # only here: the rest of the service takes the store it is given

                from services.state.redis_store import RedisFleetStore

                client = redis.Redis.from_url(
                    settings.redis_url,
                    socket_connect_timeout=REDIS_CONNECT_TIMEOUT_S,
                    socket_timeout=REDIS_TIMEOUT_S,
                    health_check_interval=30,
                )
                st = RedisFleetStore(client, prefix=settings.key_prefix)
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
        live = None
        if settings.clock == "live":
            live = asyncio.create_task(_live_loop(app.state.core), name="live-batches")
        try:
            yield
        finally:
            if live is not None:
                live.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await live
            if client is not None:
                client.close()

    app = FastAPI(
        title="ridepool dispatcher",
        description="Batch assignment of ride-pooling requests (docs/SERVICES.md).",
        lifespan=lifespan,
    )
    app.state.run = settings.key_prefix if store is None else None
    if store is not None and scenario is not None:
        install(app, store, scenario)
    install_error_handlers(app)
    for module in (routes_requests, routes_vehicles, routes_clock):
        app.include_router(module.router)
    app.include_router(routes_resume.router)
    return app


def run_settings(settings: DispatcherSettings, scenario: Scenario) -> dict[str, str]:
    """What the dispatcher claims as the run's settings (`FleetStore.claim_run`)."""
    return {
        "start_s": seconds(settings.start_s),
        "end_s": seconds(settings.slice_end_s),
        "batch_interval_s": seconds(scenario.params.batch_interval_s),
        "repositioning_interval_s": seconds(settings.repositioning_interval_s),
        "scenario": settings.scenario,
        "seed": str(settings.seed),
    }


async def _live_loop(core: DispatcherCore) -> None:
    """Fire each batch when its time comes on the wall clock; stop after the last one."""
    while True:
        delay = core.seconds_to_next_batch()
        if delay is None:
            log.info("live mode: the last batch ran")
            return
        await asyncio.sleep(delay)
        try:
            await asyncio.to_thread(core.run_live)
        except Exception:  # keep serving: the next batch retries whatever failed
            log.exception("live batch failed")
            await asyncio.sleep(1.0)
