"""`/requests`: post a trip request (idempotent on client_request_id), read it, cancel it."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.models import (
    RequestCancelled,
    RequestCreate,
    RequestItemAnswer,
    RequestPublic,
    RequestsBulk,
    RequestsBulkAnswer,
)
from dispatcher.service import BadInput, Conflict
from services.ids import RequestId

router = APIRouter(prefix="/requests", tags=["requests"])


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses={200: {"model": RequestPublic, "description": "Posted before: the same request"}},
)
def create_request(
    body: RequestCreate, core: CoreDep, wire: WireDep, response: Response
) -> RequestPublic:
    """A new pending request (201); the same `client_request_id` again: that request (200)."""
    record, created = core.add_request(
        origin=wire.node_in("origin", body.origin),
        destination=wire.node_in("destination", body.destination),
        time_s=body.time_s,
        client_request_id=body.client_request_id,
    )
    if not created:
        response.status_code = status.HTTP_200_OK
    return wire.request(record)


@router.post("/bulk")
def create_requests(body: RequestsBulk, core: CoreDep, wire: WireDep) -> RequestsBulkAnswer:
    """Many requests in one call, in order; each one answered as `POST /requests` would."""
    results = []
    for item in body.requests:
        try:
            record, created = core.add_request(
                origin=wire.node_in("origin", item.origin),
                destination=wire.node_in("destination", item.destination),
                time_s=item.time_s,
                client_request_id=item.client_request_id,
            )
        except (BadInput, Conflict) as exc:
            code = 422 if isinstance(exc, BadInput) else 409
            results.append(RequestItemAnswer(status_code=code, request=None, detail=str(exc)))
            continue
        code = 201 if created else 200
        results.append(
            RequestItemAnswer(status_code=code, request=wire.request(record), detail=None)
        )
    return RequestsBulkAnswer(results=results)


@router.get("/{request_id}")
def read_request(request_id: int, core: CoreDep, wire: WireDep) -> RequestPublic:
    return wire.request(core.get_request(RequestId(request_id)))


@router.delete("/{request_id}")
def cancel_request(request_id: int, core: CoreDep, wire: WireDep) -> RequestCancelled:
    """Cancel before pick-up; the answer holds the vehicle's new schedule. After: 409."""
    done = core.cancel_request(RequestId(request_id))
    return wire.cancelled(done.request, done.vehicle)
