"""`GET /run`: the run's name and settings as the store holds them (the replay client checks
that its algorithm, forecast and assignment are the services')."""

from __future__ import annotations

from fastapi import APIRouter, Request

from dispatcher.api.deps import CoreDep
from dispatcher.api.models_run import RunPublic

router = APIRouter(tags=["clock"])


@router.get("/run")
def read_run(core: CoreDep, request: Request) -> RunPublic:
    """The run's settings: what the dispatcher and the worker claimed (operator only); 503
    `run_lost` if the store lost the run (read only: a lost run is not made again)."""
    stored = core.store.run_settings()
    return RunPublic(run=request.app.state.run_name, settings=stored)
