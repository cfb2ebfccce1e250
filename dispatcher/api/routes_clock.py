"""`/clock` (the lockstep step), `/healthz` and `/metrics`."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from dispatcher.api import metrics
from dispatcher.api.auth import PrincipalDep
from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.models import ClockAdvance, ClockAnswerPublic, ClockPublic, Health
from dispatcher.api.routes_requests import item_answers, parse_items
from services.ids import VehicleId

router = APIRouter(tags=["clock"])


@router.get("/clock")
def read_clock(core: CoreDep, wire: WireDep) -> ClockPublic:
    return wire.clock(core.clock())


@router.post("/clock")
def advance_clock(
    body: ClockAdvance, core: CoreDep, wire: WireDep, who: PrincipalDep, request: Request
) -> ClockAnswerPublic:
    """Replay mode: apply the `vehicles` reports and store the new `requests` (if any), then run
    every batch due up to `now_s` (waiting for the repositioner at a tick); their decisions, the
    new schedules, the repositioning orders applied and each request's answer. A refused call
    (live mode, a clock going back, a refused report) stores nothing."""
    reports = None
    if body.vehicles is not None:
        reports = [
            (VehicleId(v.vehicle_id), wire.events(v.events, f"vehicles[{i}]."))
            for i, v in enumerate(body.vehicles)
        ]
    items = (
        None
        if body.requests is None
        else parse_items(body.requests, wire, owner=who.token_id, operator=who.is_operator)
    )
    step, stored = core.step(
        body.now_s, reports=reports, requests=[] if items is None else items.new
    )
    answer = wire.clock_answer(step)
    answer.requests = None if items is None else item_answers(items, stored, wire)
    run_finished(request, core)
    return answer


def run_finished(request: Request, core: CoreDep) -> None:
    """After the run's last batch, once: the app's `on_finished` (its keys start to expire)."""
    hook = request.app.state.on_finished
    if hook is not None and core.lockstep.last_batch == core.lockstep.last_k:
        request.app.state.on_finished = None
        hook()


@router.get("/healthz")
def health(core: CoreDep, request: Request) -> Health:
    """Alive, the store answers and still holds the run (else 503; `run_lost` if it lost it).
    `degraded` (still 200): a live batch failed in the last 15 batches, or the live loop cannot
    reach the store."""
    core.store.check_run()
    state = core.health_state()
    return Health(
        status=state.status,  # type: ignore[arg-type]  # "ok" or "degraded"
        reason=state.reason,
        store=type(core.store).__name__,
        run=request.app.state.run,
    )


@router.get("/metrics", response_class=Response)
def read_metrics(core: CoreDep) -> Response:
    return Response(metrics.render(core.counters.snapshot()), media_type=metrics.CONTENT_TYPE)
