"""The records a fleet store keeps, and their exact JSON codecs.

A `RequestRecord` is a `Request` plus where it stands (status, vehicle, pick-up ETA, the times of
its status changes). A `VehicleRecord` is a `VehiclePlan` plus a repositioning leg in progress and
a store-assigned `revision` (see `services.state.protocol`). The JSON is orjson's (several times
faster than `json` on the dispatcher's hot path): floats in their shortest round-trip form, which
reads back bit for bit; non-finite numbers are refused, since JSON has none. Dictionaries are
written as `[key, value]` pairs sorted by key so the bytes, and the order of a decoded dict, are
deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import orjson

from services.domain import Request, Schedule, Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId


class RequestStatus(StrEnum):
    PENDING = "pending"
    ASSIGNED = "assigned"
    REJECTED = "rejected"
    PICKED_UP = "picked_up"
    DELIVERED = "delivered"
    CANCELLED = "cancelled"
    NO_SHOW = "no_show"
    """Live mode: the pick-up was not confirmed by its latest pick-up time (docs/SERVICES.md)."""


LEGAL_TRANSITIONS: dict[RequestStatus, frozenset[RequestStatus]] = {
    RequestStatus.PENDING: frozenset(
        {RequestStatus.ASSIGNED, RequestStatus.REJECTED, RequestStatus.CANCELLED}
    ),
    # assigned -> assigned: moved to another vehicle, or a new pick-up ETA; -> no_show, and
    # -> rejected (a late vehicle's request that no vehicle can take any more): live mode only
    RequestStatus.ASSIGNED: frozenset(
        {
            RequestStatus.ASSIGNED,
            RequestStatus.PICKED_UP,
            RequestStatus.CANCELLED,
            RequestStatus.NO_SHOW,
            RequestStatus.REJECTED,
        }
    ),
    RequestStatus.PICKED_UP: frozenset({RequestStatus.DELIVERED}),
    RequestStatus.REJECTED: frozenset(),
    RequestStatus.DELIVERED: frozenset(),
    RequestStatus.CANCELLED: frozenset(),
    RequestStatus.NO_SHOW: frozenset(),
}
"""Status -> the statuses it may change to. Rejected, delivered, cancelled, no_show are final."""


@dataclass(frozen=True, slots=True)
class StatusUpdate:
    """A change of one request's status at simulation time `at_s`."""

    request_id: RequestId
    status: RequestStatus
    at_s: float
    vehicle_id: VehicleId | None = None
    """Required for `assigned`; for any other status it must be None or the assigned vehicle."""
    pickup_eta_s: float | None = None
    """Only for `assigned`: when the vehicle is planned to pick the customer up."""


@dataclass(frozen=True, slots=True)
class RequestRecord:
    request: Request
    client_request_id: str
    """The caller's idempotency key: a second `add_request` with it creates nothing."""
    status: RequestStatus = RequestStatus.PENDING
    vehicle_id: VehicleId | None = None
    pickup_eta_s: float | None = None
    history: tuple[tuple[RequestStatus, float], ...] = ()
    """Every status the request entered, with the simulation time, oldest first."""
    owner: str | None = None
    """The id of the API token that posted it (`services.state.tokens`); None without auth."""

    @staticmethod
    def new(
        request: Request,
        *,
        client_request_id: str,
        at_s: float | None = None,
        owner: str | None = None,
    ) -> RequestRecord:
        """A pending record; `at_s` (the time it was received) defaults to the request time."""
        received_s = request.time_s if at_s is None else float(at_s)
        return RequestRecord(
            request=request,
            client_request_id=client_request_id,
            history=((RequestStatus.PENDING, received_s),),
            owner=owner,
        )

    @property
    def id(self) -> RequestId:
        return self.request.id

    def entered_s(self, status: RequestStatus) -> float | None:
        """When the request last entered `status` (None if it never did)."""
        for entered, at_s in reversed(self.history):
            if entered is status:
                return at_s
        return None

    def to_json(self) -> str:
        return _dumps(
            {
                "request": request_to_obj(self.request),
                "client_request_id": self.client_request_id,
                "status": self.status.value,
                "vehicle_id": _opt_int(self.vehicle_id),
                "pickup_eta_s": _opt_float("pickup_eta_s", self.pickup_eta_s),
                "history": [[s.value, _float("history.at_s", t)] for s, t in self.history],
                # only when set: a record without an owner encodes as before
                **({} if self.owner is None else {"owner": self.owner}),
            }
        )

    @staticmethod
    def from_json(text: str | bytes) -> RequestRecord:
        obj = orjson.loads(text)
        vehicle_id = obj["vehicle_id"]
        eta = obj["pickup_eta_s"]
        return RequestRecord(
            request=request_from_obj(obj["request"]),
            client_request_id=str(obj["client_request_id"]),
            status=RequestStatus(obj["status"]),
            vehicle_id=None if vehicle_id is None else VehicleId(int(vehicle_id)),
            pickup_eta_s=None if eta is None else float(eta),
            history=tuple((RequestStatus(s), float(t)) for s, t in obj["history"]),
            owner=obj.get("owner"),
        )


@dataclass(frozen=True, slots=True)
class VehicleRecord:
    plan: VehiclePlan
    repositioning: tuple[NodeId, float] | None = None
    """A repositioning leg in progress: target node and arrival time there."""
    revision: int = 0
    """Set by the store on every write; a write must carry the revision it read (0 creates)."""

    @property
    def id(self) -> VehicleId:
        return self.plan.id

    @property
    def is_idle(self) -> bool:
        """No schedule and no repositioning leg: the repositioner may send it."""
        return not self.plan.schedule and self.repositioning is None

    def to_json(self) -> str:
        plan = self.plan
        repositioning = None
        if self.repositioning is not None:
            target, arrival_s = self.repositioning
            repositioning = [int(target), _float("repositioning.arrival_s", arrival_s)]
        return _dumps(
            {
                "id": int(plan.id),
                "node": int(plan.node),
                "time_s": _float("time_s", plan.time_s),
                "capacity_seats": int(plan.capacity_seats),
                "onboard": [int(r) for r in plan.onboard],
                "ride_deadline_s": [
                    [int(r), _float("ride_deadline_s", t)]
                    for r, t in sorted(plan.ride_deadline_s.items())
                ],
                "schedule": schedule_to_obj(plan.schedule),
                "repositioning": repositioning,
                "revision": int(self.revision),
            }
        )

    @staticmethod
    def from_json(text: str | bytes) -> VehicleRecord:
        obj = orjson.loads(text)
        plan = VehiclePlan(
            id=VehicleId(int(obj["id"])),
            node=NodeId(int(obj["node"])),
            time_s=float(obj["time_s"]),
            capacity_seats=int(obj["capacity_seats"]),
            onboard=tuple(RequestId(int(r)) for r in obj["onboard"]),
            ride_deadline_s={RequestId(int(r)): float(t) for r, t in obj["ride_deadline_s"]},
            schedule=schedule_from_obj(obj["schedule"]),
        )
        leg = obj["repositioning"]
        return VehicleRecord(
            plan=plan,
            repositioning=None if leg is None else (NodeId(int(leg[0])), float(leg[1])),
            revision=int(obj["revision"]),
        )


def decodes_to_itself(record: VehicleRecord) -> bool:
    """Is `record` exactly what decoding its own JSON gives: Python ints and floats (no numpy
    scalars), tuples, deadlines in id order? Then a store may keep the object it wrote instead of
    decoding the text again (a check of a few microseconds, against ~8 for the decode)."""
    plan, leg = record.plan, record.repositioning
    if not (
        type(plan.id) is int
        and type(plan.node) is int
        and type(plan.time_s) is float
        and type(plan.capacity_seats) is int
        and type(record.revision) is int
        and type(plan.onboard) is tuple
        and type(plan.schedule) is tuple
        and all(type(r) is int for r in plan.onboard)
    ):
        return False
    if leg is not None and not (
        type(leg) is tuple and len(leg) == 2 and type(leg[0]) is int and type(leg[1]) is float
    ):
        return False
    deadlines = plan.ride_deadline_s
    if type(deadlines) is not dict or list(deadlines) != sorted(deadlines):
        return False
    if not all(type(r) is int and type(t) is float for r, t in deadlines.items()):
        return False
    return all(
        type(s) is Stop and type(s.node) is int and type(s.request_id) is int
        and type(s.kind) is StopKind
        for s in plan.schedule
    )  # fmt: skip


class OrderLike(Protocol):
    """What `push_orders` needs of an order (`repositioner.base.RepositionOrder` fits)."""

    @property
    def vehicle_id(self) -> VehicleId: ...

    @property
    def target_node(self) -> NodeId: ...


@dataclass(frozen=True, slots=True)
class OrderRecord:
    """A repositioning order as read back from the store."""

    vehicle_id: VehicleId
    target_node: NodeId
    from_node: NodeId | None = None
    """Where the vehicle was when the dispatcher applied the order (an applied order's); None as
    the repositioner pushed it. The fleet map draws the arrow from here, not from where the
    vehicle is by the time the message is built."""


@dataclass(frozen=True, slots=True)
class OrderBatch:
    """The orders the repositioner pushed for one tick, at `stream_id` of the orders stream."""

    stream_id: str
    tick: int
    orders: tuple[OrderRecord, ...] = field(default=())
    solver: dict[str, float] = field(default_factory=dict)
    """The worker's solver counts of the tick (`services.solver_counts`), pushed with them."""


def orders_to_json(orders: Iterable[OrderLike]) -> str:
    return _dumps(
        [{"vehicle_id": int(o.vehicle_id), "target_node": int(o.target_node)} for o in orders]
    )


def orders_from_json(text: str | bytes) -> tuple[OrderRecord, ...]:
    return tuple(
        OrderRecord(VehicleId(int(o["vehicle_id"])), NodeId(int(o["target_node"])))
        for o in orjson.loads(text)
    )


def solver_to_json(counts: Mapping[str, float]) -> str:
    """A tick's solver counts (`services.solver_counts`): names to finite numbers."""
    return _dumps({str(k): _number(k, v) for k, v in sorted(counts.items())})


def solver_from_json(text: str | bytes) -> dict[str, float]:
    return {str(k): v for k, v in orjson.loads(text).items()}


def _number(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"solver count {name}={value!r}: must be a finite number")
    return value


# -- domain types (defined in services.domain, so codecs are functions here) ---------------------


def request_to_obj(r: Request) -> dict[str, Any]:
    return {
        "id": int(r.id),
        "time_s": _float("time_s", r.time_s),
        "origin": int(r.origin),
        "destination": int(r.destination),
        "direct_time_s": _float("direct_time_s", r.direct_time_s),
        "direct_distance_m": _float("direct_distance_m", r.direct_distance_m),
        "latest_pickup_s": _float("latest_pickup_s", r.latest_pickup_s),
        "max_ride_time_s": _float("max_ride_time_s", r.max_ride_time_s),
    }


def request_from_obj(obj: dict[str, Any]) -> Request:
    return Request(
        id=RequestId(int(obj["id"])),
        time_s=float(obj["time_s"]),
        origin=NodeId(int(obj["origin"])),
        destination=NodeId(int(obj["destination"])),
        direct_time_s=float(obj["direct_time_s"]),
        direct_distance_m=float(obj["direct_distance_m"]),
        latest_pickup_s=float(obj["latest_pickup_s"]),
        max_ride_time_s=float(obj["max_ride_time_s"]),
    )


def stop_to_obj(stop: Stop) -> dict[str, Any]:
    return {"node": int(stop.node), "request_id": int(stop.request_id), "kind": stop.kind.value}


def stop_from_obj(obj: dict[str, Any]) -> Stop:
    return Stop(NodeId(int(obj["node"])), RequestId(int(obj["request_id"])), StopKind(obj["kind"]))


def schedule_to_obj(schedule: Schedule) -> list[dict[str, Any]]:
    return [stop_to_obj(s) for s in schedule]


def schedule_from_obj(obj: list[dict[str, Any]]) -> Schedule:
    return tuple(stop_from_obj(s) for s in obj)


def request_to_json(r: Request) -> str:
    return _dumps(request_to_obj(r))


def request_from_json(text: str | bytes) -> Request:
    return request_from_obj(orjson.loads(text))


def stop_to_json(stop: Stop) -> str:
    return _dumps(stop_to_obj(stop))


def stop_from_json(text: str | bytes) -> Stop:
    return stop_from_obj(orjson.loads(text))


def schedule_to_json(schedule: Schedule) -> str:
    return _dumps(schedule_to_obj(schedule))


def schedule_from_json(text: str | bytes) -> Schedule:
    return schedule_from_obj(orjson.loads(text))


def _dumps(obj: object) -> str:
    # the callers refuse non-finite floats first (`_float`): orjson would write them as null
    return orjson.dumps(obj).decode()


def _float(name: str, value: float) -> float:
    # float() also turns numpy scalars (float32 travel times) into exact Python floats
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name}={value!r}: a stored time or distance must be finite")
    return x


def _opt_float(name: str, value: float | None) -> float | None:
    return None if value is None else _float(name, value)


def _opt_int(value: int | None) -> int | None:
    return None if value is None else int(value)
