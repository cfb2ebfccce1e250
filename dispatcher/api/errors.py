"""Every refused call answers JSON `{"detail": "<field>=<value>: <why>"}` with one status.

FastAPI's own 422 (a body or path that does not parse) is rewritten to the same shape, naming
each field and the value given, with the single errors under "errors". The service's and the
store's exceptions map to statuses here; anything else is a bug and stays a 500.
"""

from __future__ import annotations

import json
import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from dispatcher.api.models import LOCATION_TAGS
from dispatcher.service import AckTimeout, BadInput, Busy, Conflict, NotFound
from services.state.protocol import (
    BackendError,
    ClockError,
    DuplicateRequest,
    IllegalTransition,
    RunLost,
    StaleWrite,
    UnknownRequest,
    UnknownVehicle,
    WriteConflict,
)

log = logging.getLogger(__name__)


class NotReady(Exception):
    """The app has no dispatcher yet (its lifespan has not finished loading)."""


STATUS: tuple[tuple[type[Exception], int], ...] = (
    (BadInput, 422),
    (ClockError, 422),
    (NotFound, 404),
    (UnknownRequest, 404),
    (UnknownVehicle, 404),
    (Conflict, 409),
    (IllegalTransition, 409),
    (StaleWrite, 409),
    (DuplicateRequest, 409),
    (AckTimeout, 504),
    (Busy, 503),
    (WriteConflict, 503),
    (BackendError, 503),
    (NotReady, 503),
)
_TAGS = {"position", "picked_up", "dropped_off", "repositioning_ended"}
"""Discriminator values pydantic puts in an error's location (dropped from field names)."""
MAX_VALUE_CHARS = 80


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http_error)  # type: ignore[arg-type]
    for exc_type, status in STATUS:
        app.add_exception_handler(exc_type, _handler(status))
    app.add_exception_handler(RunLost, _run_lost)


async def _run_lost(request: Request, exc: Exception) -> JSONResponse:
    """503 with one line, and `"error": "run_lost"`: a client must not wait for it to pass."""
    log.error("%s %s: %s", request.method, request.url.path, exc)
    return JSONResponse({"detail": str(exc), "error": "run_lost"}, status_code=503)


def _handler(status: int) -> Any:
    async def handle(request: Request, exc: Exception) -> JSONResponse:
        if status >= 500:
            log.warning("%s %s: %s", request.method, request.url.path, exc)
        elif (lost := _lost_run(request)) is not None:
            # an unknown vehicle or request in a store that lost the run: say that, not 4xx
            return await _run_lost(request, lost)
        retry = getattr(exc, "retry_after_s", None)
        headers = None if retry is None else {"Retry-After": str(max(1, round(retry)))}
        return JSONResponse({"detail": str(exc)}, status_code=status, headers=headers)

    return handle


def _lost_run(request: Request) -> RunLost | None:
    """The store's `RunLost`, if it lost the run (read only when a call is refused)."""
    core = getattr(request.app.state, "core", None)
    if core is None:
        return None
    try:
        core.store.check_run()
    except RunLost as exc:
        return exc
    except Exception:  # the store failing is not this answer's business
        return None
    return None


FASTAPI_BODY_ERROR = "There was an error parsing the body"
"""FastAPI's 400 detail for a body it could not decode at all (e.g. not UTF-8)."""


async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
    """FastAPI's own 400 for an undecodable body, in this API's shape (naming the body and
    where it breaks); every other HTTP error as FastAPI answers it."""
    if exc.status_code == 400 and exc.detail == FASTAPI_BODY_ERROR:
        body = await request.body()
        try:
            body.decode("utf-8")
            why = "cannot be read as JSON"
        except UnicodeDecodeError as bad:
            why = f"not UTF-8 text (byte 0x{body[bad.start]:02x} at position {bad.start})"
        return JSONResponse({"detail": f"body: {why}"}, status_code=400)
    return await http_exception_handler(request, exc)


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    found = exc.errors()
    errors = [describe(e) for e in found]
    kind = request.headers.get("content-type", "")
    if any(_whole_body_not_json(e) for e in found) and kind and "json" not in kind:
        # a JSON body sent as another Content-Type reaches the model as bytes: say so
        message = f"body: Content-Type {kind!r} is not JSON; send Content-Type: application/json"
        errors = [{"field": "body", "value": kind, "message": message}]
    detail = "; ".join(e["message"] for e in errors)
    return JSONResponse({"detail": detail, "errors": errors}, status_code=422)


def _whole_body_not_json(error: Any) -> bool:
    return tuple(error.get("loc", ())) == ("body",) and isinstance(error.get("input"), bytes)


def describe(error: Any) -> dict[str, Any]:
    """One pydantic error as {field, value (if one was given), message}."""
    loc = list(error.get("loc", ()))
    field = field_name(loc[1:]) or (str(loc[0]) if loc else "body")
    kind = error.get("type", "")
    if kind == "missing":
        return {"field": field, "message": f"{field}: required, not given"}
    if kind == "json_invalid":
        why = (error.get("ctx") or {}).get("error", "invalid JSON")
        return {"field": "body", "message": f"body: not valid JSON ({why})"}
    value = _show(error.get("input"))
    return {"field": field, "value": value, "message": f"{field}={value}: {error.get('msg')}"}


def field_name(path: list[Any]) -> str:
    """("vehicles", 0, "events", 1, "picked_up", "time_s") -> "vehicles[0].events[1].time_s"."""
    out = ""
    previous_int = False
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
            previous_int = True
            continue
        if part in LOCATION_TAGS:
            pass
        elif not (previous_int and part in _TAGS):
            out += f".{part}" if out else str(part)
        previous_int = False
    return out


def _show(value: Any) -> str:
    try:
        text = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= MAX_VALUE_CHARS else text[: MAX_VALUE_CHARS - 3] + "..."
