"""New trip requests: each one checked, then all of one call written in one store transaction.

`POST /requests` is a call of one; `POST /requests/bulk` (the replay client posts a batch's
requests in one) is a call of many, and costs two store round trips however many it holds: one
id reservation (`next_request_ids`) and one atomic, idempotent write (`add_requests`). Each item
is answered on its own, as if posted alone and in order: a refused item (`BadInput`, `Conflict`)
takes nothing from the others. A repeat of a known client request id returns the stored request
and writes nothing (it uses up the id reserved for it: ids may have gaps, never go back).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from dispatcher.service.counters import Counters
from dispatcher.service.errors import BadInput, Conflict
from services.domain import Request
from services.ids import NodeId, RequestId
from services.state import rules
from services.state.protocol import FleetStore
from services.state.records import RequestRecord, RequestStatus

if TYPE_CHECKING:
    from services.domain import ServiceParams
    from services.network import RoadNetwork


@dataclass(frozen=True, slots=True)
class NewRequest:
    """One trip request as posted (dense node ids; time None: the clock's)."""

    origin: NodeId
    destination: NodeId
    time_s: float | None = None
    client_request_id: str | None = None
    owner: str | None = None
    """The posting token's id (stored on the request: a rider reads only its own)."""
    operator: bool = False
    """Posted by an operator, who may repeat any client's id (a resumed replay whose token
    changed); others may repeat only their own."""


AUTO_PREFIX = "auto:"
"""The client request id of a request posted without one is this + its id (so clients may not
choose ids with this prefix: they could name another client's request)."""

Outcome = tuple[RequestRecord, bool] | BadInput | Conflict
"""`(stored record, created?)`, or the error that refused the item."""


@dataclass(frozen=True, slots=True)
class _Trip:
    """A checked item, waiting for its id."""

    index: int
    item: NewRequest
    time_s: float
    direct_time_s: float
    direct_distance_m: float


class Intake:
    """Checks and stores new requests for one run (slice [start_s, end_s))."""

    def __init__(
        self,
        store: FleetStore,
        network: RoadNetwork,
        params: ServiceParams,
        *,
        start_s: float,
        end_s: float,
        now_s: Callable[[], float],
        clock_s: Callable[[], float | None],
        counters: Counters,
    ) -> None:
        self.store, self.network, self.params = store, network, params
        self.start_s, self.end_s = start_s, end_s
        self._now_s, self._clock_s, self.counters = now_s, clock_s, counters

    def add(self, items: Sequence[NewRequest]) -> list[Outcome]:
        """Each item's outcome, in order (see the module docstring)."""
        out: list[Outcome | None] = [None] * len(items)
        trips: list[_Trip] = []
        refused: list[tuple[int, BadInput]] = []
        for i, item in enumerate(items):
            try:
                trips.append(self._check(i, item))
            except BadInput as exc:
                refused.append((i, exc))
        ids = self.store.next_request_ids(len(trips)) if trips else []
        records = [
            RequestRecord.new(
                self._request(t, rid), client_request_id=_client_id(t, rid), owner=t.item.owner
            )
            for t, rid in zip(trips, ids, strict=True)
        ]
        stored = self.store.add_requests(records) if records else []
        created_at: dict[str, tuple[int, RequestRecord]] = {}  # client id -> (item, record)
        for t, (record, created) in zip(trips, stored, strict=True):
            if created:
                created_at[record.client_request_id] = (t.index, record)
                self.counters.request_entered(RequestStatus.PENDING)
                out[t.index] = (record, True)
            else:
                out[t.index] = _same_or_conflict(record, t.item)
        for i, error in refused:  # as if posted one by one: after the items before it
            out[i] = self._known_or(error, items[i], i, created_at)
        assert all(o is not None for o in out)
        return [o for o in out if o is not None]

    def _known_or(
        self,
        error: BadInput,
        item: NewRequest,
        index: int,
        created_at: dict[str, tuple[int, RequestRecord]],
    ) -> Outcome:
        """A refused item whose client id is known (its time passed since it was first
        posted, or an earlier item of the call posted it) still gets its request; any other
        refused item gets `error`. A request the call created after this item is unknown to
        it, as it would be to a post of the item alone."""
        cid = item.client_request_id
        if cid is None or not _client_id_ok(cid):
            return error
        if cid in created_at:
            first, record = created_at[cid]
            return _same_or_conflict(record, item) if first < index else error
        existing = self.store.find_request(cid)
        return error if existing is None else _same_or_conflict(existing, item)

    def _check(self, index: int, item: NewRequest) -> _Trip:
        """The item checked (`BadInput` naming the field refused), still without an id."""
        cid = item.client_request_id
        if cid is not None and not _client_id_ok(cid):
            raise BadInput(
                f"client_request_id={cid!r}: must be 1-{rules.MAX_CLIENT_ID_CHARS} characters, "
                f"not starting with {AUTO_PREFIX!r}"
            )
        net = self.network
        o = check_node(net, "origin", item.origin)
        d = check_node(net, "destination", item.destination)
        if o == d:
            raise BadInput(f"destination={external(net, d)}: the same node as the origin")
        n = net.node_count
        direct_s = net.tt_flat[o * n + d]
        if not math.isfinite(direct_s):
            raise BadInput(
                f"destination={external(net, d)}: not reachable from origin {external(net, o)}"
            )
        t = self._now_s() if item.time_s is None else finite_s("time_s", item.time_s)
        if not self.start_s <= t < self.end_s:
            raise BadInput(
                f"time_s={t!r}: outside the scenario slice [{self.start_s!r}, {self.end_s!r})"
            )
        clock = self._clock_s()
        if clock is not None and t < clock:
            raise BadInput(f"time_s={t!r}: before the clock {clock!r} (its batch has run)")
        return _Trip(index, item, t, direct_s, net.dist_flat[o * n + d])

    def _request(self, trip: _Trip, request_id: RequestId) -> Request:
        return Request.create(
            request_id,
            trip.time_s,
            trip.item.origin,
            trip.item.destination,
            direct_time_s=trip.direct_time_s,
            direct_distance_m=trip.direct_distance_m,
            params=self.params,
        )


def check_node(network: RoadNetwork, name: str, node: int) -> NodeId:
    """`node` as a node index of `network`, or `BadInput` naming the field."""
    if not 0 <= int(node) < network.node_count:
        raise BadInput(f"{name}={node}: not a node index of network {network.name!r}")
    return NodeId(int(node))


def external(network: RoadNetwork, node: int) -> int:
    """The node's external id: what messages show (the caller knows nodes by it)."""
    return int(network.external_ids[node])


def finite_s(name: str, value: float) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise BadInput(f"{name}={value!r}: must be a finite number of seconds")
    return x


def _client_id(trip: _Trip, request_id: RequestId) -> str:
    return trip.item.client_request_id or f"{AUTO_PREFIX}{request_id}"


def _client_id_ok(cid: str) -> bool:
    return 0 < len(cid) <= rules.MAX_CLIENT_ID_CHARS and not cid.startswith(AUTO_PREFIX)


def _same_or_conflict(record: RequestRecord, item: NewRequest) -> Outcome:
    """A repeated client request id must repeat its request, not name another one, and come
    from the token that posted it (client ids are per token: another's is not shown), or from an
    operator."""
    if item.owner is not None and not item.operator and record.owner != item.owner:
        return Conflict(
            f"client_request_id={item.client_request_id!r}: taken by another client; choose "
            "another (a UUID)"
        )
    r = record.request
    given = {"origin": item.origin, "destination": item.destination, "time_s": item.time_s}
    stored = {"origin": r.origin, "destination": r.destination, "time_s": r.time_s}
    for name, value in given.items():
        if value is not None and value != stored[name]:
            return Conflict(
                f"{name}: client_request_id={record.client_request_id!r} was posted before "
                f"(request {r.id}) with another {name}; a repeat must repeat the request"
            )
    return record, False
