"""`/requests`: post a trip request (idempotent on client_request_id), read it, cancel it."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status

from dispatcher.api.auth import PrincipalDep
from dispatcher.api.convert import Wire
from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.models import (
    RequestCancelled,
    RequestCreate,
    RequestIdPath,
    RequestItemAnswer,
    RequestPublic,
    RequestsBulk,
    RequestsBulkAnswer,
)
from dispatcher.service import BadInput, Conflict, DispatcherCore
from dispatcher.service.intake import NewRequest, Outcome
from services.ids import RequestId
from services.state.records import RequestStatus

router = APIRouter(prefix="/requests", tags=["requests"])


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses={200: {"model": RequestPublic, "description": "Posted before: the same request"}},
)
def create_request(
    body: RequestCreate, core: CoreDep, wire: WireDep, response: Response, who: PrincipalDep
) -> RequestPublic:
    """A new pending request (201); the same `client_request_id` again (from the same token):
    that request (200)."""
    record, created = core.add_request(
        origin=wire.node_in("origin", body.origin),
        destination=wire.node_in("destination", body.destination),
        time_s=body.time_s,
        client_request_id=body.client_request_id,
        owner=who.token_id,
        operator=who.is_operator,
    )
    if not created:
        response.status_code = status.HTTP_200_OK
    return wire.request(record)


@router.post("/bulk")
def create_requests(
    body: RequestsBulk, core: CoreDep, wire: WireDep, who: PrincipalDep
) -> RequestsBulkAnswer:
    """Many requests in one call, in order; each one answered as `POST /requests` would."""
    return RequestsBulkAnswer(
        results=add_items(body.requests, core, wire, owner=who.token_id, operator=who.is_operator)
    )


@dataclass(frozen=True, slots=True)
class Items:
    """Posted request items, their nodes converted: an error where one was refused."""

    refused: list[Outcome | None]
    """Per item: the error refusing it, or None (then it is in `new`)."""
    new: list[NewRequest]


def parse_items(
    items: Sequence[RequestCreate], wire: Wire, *, owner: str | None, operator: bool = False
) -> Items:
    """`owner`: the posting token's id (stored on each request); `operator`: posted by one."""
    refused: list[Outcome | None] = []
    new: list[NewRequest] = []
    for item in items:
        try:
            origin = wire.node_in("origin", item.origin)
            destination = wire.node_in("destination", item.destination)
        except BadInput as exc:
            refused.append(exc)
            continue
        refused.append(None)
        new.append(
            NewRequest(origin, destination, item.time_s, item.client_request_id, owner, operator)
        )
    return Items(refused, new)


def item_answers(items: Items, stored: Sequence[Outcome], wire: Wire) -> list[RequestItemAnswer]:
    """Each item's answer, as `POST /requests` would give it; `stored`: the outcomes of
    `items.new`, in order."""
    rest = iter(stored)
    return [_item_answer(o if o is not None else next(rest), wire) for o in items.refused]


def add_items(
    items: Sequence[RequestCreate],
    core: DispatcherCore,
    wire: Wire,
    *,
    owner: str | None,
    operator: bool = False,
) -> list[RequestItemAnswer]:
    """Store `items` in order (one store transaction); each answered as `POST /requests` would."""
    parsed = parse_items(items, wire, owner=owner, operator=operator)
    return item_answers(parsed, core.add_requests(parsed.new), wire)


def _item_answer(outcome: Outcome, wire: Wire) -> RequestItemAnswer:
    if isinstance(outcome, BadInput | Conflict):
        code = 422 if isinstance(outcome, BadInput) else 409
        return RequestItemAnswer(status_code=code, request=None, detail=str(outcome))
    record, created = outcome
    return RequestItemAnswer(
        status_code=201 if created else 200, request=wire.request(record), detail=None
    )


MAX_WAIT_S = 30.0
"""Longest long-poll (`GET /requests/{id}?wait_s=`): below common proxy and client timeouts."""
POLL_S = 0.5
"""A long-poll looks at the request again at least this often (a cancellation is no batch)."""


@router.get("/{request_id}")
async def read_request(
    request_id: RequestIdPath,
    core: CoreDep,
    wire: WireDep,
    request: Request,
    wait_s: Annotated[
        float,
        Query(
            ge=0,
            le=MAX_WAIT_S,
            allow_inf_nan=False,
            description="Long-poll: wait up to this many wall seconds (at most 30) while the "
            "request is pending; the answer comes as soon as its status changes.",
        ),
    ] = 0.0,
) -> RequestPublic:
    """The request; with `wait_s`, once it is no longer pending or `wait_s` ran out (then still
    pending: 200, the client polls again). A rider: only one it posted (`dispatcher.api.auth`)."""
    rid = RequestId(request_id)
    record = await asyncio.to_thread(core.get_request, rid)
    deadline = time.monotonic() + wait_s
    pulse = getattr(request.app.state, "batches", None)
    while record.status is RequestStatus.PENDING:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        await (pulse.wait(min(left, POLL_S)) if pulse else asyncio.sleep(min(left, POLL_S)))
        record = await asyncio.to_thread(core.get_request, rid)
    return wire.request(record)


@router.delete("/{request_id}")
def cancel_request(request_id: RequestIdPath, core: CoreDep, wire: WireDep) -> RequestCancelled:
    """Cancel before pick-up; the answer holds the vehicle's new schedule. After: 409.
    A rider may cancel only a request it posted (`dispatcher.api.auth` checks)."""
    done = core.cancel_request(RequestId(request_id))
    return wire.cancelled(done.request, done.vehicle)
