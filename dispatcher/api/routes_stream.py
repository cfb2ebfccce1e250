"""`GET /stream` (Server-Sent Events of the fleet after every batch) and `GET /map` (the page).

The stream is sse-starlette's `EventSourceResponse` over one client's queue of a `StreamHub`
(`dispatcher.api.fleet_stream`); the hub starts with the first client. Events: `snapshot`
first, then `batch` after every committed batch and `orders` after every applied set of
repositioning orders; each `data` is one JSON message (`dispatcher.api.fleet_message`). A
stream that has been quiet for `RUN_CHECK_S` checks the run: a store that lost it ends the stream
with a `run_lost` event (`{"error": "run_lost", "detail"}`; no batch will come, and a reconnect
gets 503), instead of pinging forever.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from sse_starlette import EventSourceResponse

from dispatcher.api.deps import CoreDep
from dispatcher.api.fleet_stream import Client, StreamHub
from services.state.protocol import RunLost

router = APIRouter(tags=["map"])

STATIC = Path(__file__).with_name("static")
PING_S = 15
"""A comment line this often keeps proxies from closing an idle stream."""
RETRY_MS = 2000
"""How soon a browser's EventSource reconnects after its stream ended (e.g. dropped)."""
RUN_CHECK_S = 5.0
"""After this long without a message, a stream checks that the store still holds the run."""


def hub_of(request: Request, core: Any) -> StreamHub:
    hub: StreamHub | None = getattr(request.app.state, "stream_hub", None)
    if hub is None or hub.core is not core:
        hub = StreamHub(core)
        hub.start()
        request.app.state.stream_hub = hub
    return hub


async def _events(hub: StreamHub, client: Client) -> AsyncIterator[dict[str, Any]]:
    try:
        while True:
            try:
                item = await asyncio.wait_for(client.queue.get(), RUN_CHECK_S)
            except TimeoutError:
                try:
                    await asyncio.to_thread(hub.core.store.check_run)
                except RunLost as exc:
                    lost = {"error": "run_lost", "detail": str(exc)}
                    yield {"event": "run_lost", "data": json.dumps(lost), "retry": RETRY_MS}
                    return
                continue
            if item is None:
                return  # dropped (too slow) or the hub closed
            name, text = item
            yield {"event": name, "data": text, "retry": RETRY_MS}
    finally:
        hub.unsubscribe(client)


@router.get("/stream", response_class=EventSourceResponse)
async def stream(request: Request, core: CoreDep) -> EventSourceResponse:
    """The fleet as Server-Sent Events: a `snapshot` now, then a `batch` message after every
    batch and an `orders` message after every set of repositioning orders applied. A client
    more than 32 messages behind is dropped (its stream ends)."""
    hub = hub_of(request, core)
    client = await hub.subscribe()
    return EventSourceResponse(_events(hub, client), ping=PING_S)


def page_html(config: dict[str, Any]) -> str:
    """The map page with its script and style inlined (one request: it carries the token)."""
    html = (STATIC / "map.html").read_text()
    html = html.replace("/*MAP_CSS*/", (STATIC / "map.css").read_text())
    html = html.replace("/*MAP_JS*/", (STATIC / "map.js").read_text())
    return html.replace("/*MAP_CONFIG*/", f"window.FLEET_MAP_CONFIG = {json.dumps(config)};")


@router.get("/map", response_class=HTMLResponse)
async def fleet_map(core: CoreDep) -> HTMLResponse:
    """The live fleet map (opens `/stream`; `?access_token=` is passed on to its calls)."""
    return HTMLResponse(page_html({"mode": "live"}))
