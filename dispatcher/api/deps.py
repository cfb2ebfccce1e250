"""FastAPI dependencies: the objects `create_app` put on `app.state`, as typed parameters.

They are `async def` on purpose: FastAPI runs a plain `def` dependency in its thread pool, a
thread hop per dependency per call for a mere attribute read."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from dispatcher.api.convert import Wire
from dispatcher.api.errors import NotReady
from dispatcher.service import DispatcherCore
from services.state.protocol import FleetStore


async def get_core(request: Request) -> DispatcherCore:
    core = getattr(request.app.state, "core", None)
    if core is None:
        raise NotReady("the dispatcher is starting (scenario and store not loaded yet)")
    return core  # type: ignore[no-any-return]


async def get_store(request: Request) -> FleetStore:
    return (await get_core(request)).store


async def get_wire(request: Request) -> Wire:
    await get_core(request)
    return request.app.state.wire  # type: ignore[no-any-return]


CoreDep = Annotated[DispatcherCore, Depends(get_core)]
StoreDep = Annotated[FleetStore, Depends(get_store)]
WireDep = Annotated[Wire, Depends(get_wire)]
