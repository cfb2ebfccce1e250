"""`/clock` (the lockstep step), `/healthz` and `/metrics`."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from dispatcher.api import metrics
from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.models import ClockAdvance, ClockAnswerPublic, ClockPublic, Health
from services.ids import VehicleId

router = APIRouter(tags=["clock"])


@router.get("/clock")
def read_clock(core: CoreDep, wire: WireDep) -> ClockPublic:
    return wire.clock(core.clock())


@router.post("/clock")
def advance_clock(body: ClockAdvance, core: CoreDep, wire: WireDep) -> ClockAnswerPublic:
    """Replay mode: apply the `vehicles` reports (if any), then run every batch due up to
    `now_s` (waiting for the repositioner at a tick); their decisions, the new schedules and the
    repositioning orders applied."""
    reports = None
    if body.vehicles is not None:
        reports = [
            (VehicleId(v.vehicle_id), wire.events(v.events, f"vehicles[{i}]."))
            for i, v in enumerate(body.vehicles)
        ]
    return wire.clock_answer(core.advance_clock(body.now_s, reports=reports))


@router.get("/healthz")
def health(core: CoreDep, request: Request) -> Health:
    """Alive, and the store answers (a Redis round trip)."""
    core.store.get_clock()
    return Health(status="ok", store=type(core.store).__name__, run=request.app.state.run)


@router.get("/metrics", response_class=Response)
def read_metrics(core: CoreDep) -> Response:
    return Response(metrics.render(core.counters.snapshot()), media_type=metrics.CONTENT_TYPE)
