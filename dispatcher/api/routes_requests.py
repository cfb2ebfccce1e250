"""`/requests`: post a trip request (idempotent on client_request_id), read it, cancel it."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.models import RequestCancelled, RequestCreate, RequestPublic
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


@router.get("/{request_id}")
def read_request(request_id: int, core: CoreDep, wire: WireDep) -> RequestPublic:
    return wire.request(core.get_request(RequestId(request_id)))


@router.delete("/{request_id}")
def cancel_request(request_id: int, core: CoreDep, wire: WireDep) -> RequestCancelled:
    """Cancel before pick-up; the answer holds the vehicle's new schedule. After: 409."""
    done = core.cancel_request(RequestId(request_id))
    return wire.cancelled(done.request, done.vehicle)
