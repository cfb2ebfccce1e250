"""Wire models of the dispatcher API, split by role: `*Create` / `*Report` bodies in,
`*Public` answers out (docs/SERVICES.md). Nodes are the network's external ids; times are float
seconds since the scenario's midnight. Bodies refuse unknown fields, so a misspelt field is a 422
that names it rather than a silent default."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Seconds = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite JSON number (an int is fine, a string is not)."""
Id = Annotated[int, Field(strict=True, ge=0, lt=2**63)]
"""A vehicle or request id: it must fit a signed 64-bit int (what Redis scores and orjson hold)."""
Node = Annotated[int, Field(strict=True, ge=-(2**63), lt=2**63)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- requests ------------------------------------------------------------------------------------


class RequestCreate(_In):
    client_request_id: Annotated[str, Field(min_length=1, max_length=256)] | None = None
    """Idempotency key: the same key again answers the first request and creates nothing."""
    origin: Node
    destination: Node
    time_s: Seconds | None = None
    """Default: the clock. Must be in the scenario slice and not before the clock."""


class RequestsBulk(_In):
    requests: Annotated[list[RequestCreate], Field(max_length=10_000)]
    """Created in the order given (their ids grow in that order)."""


class StatusEntry(BaseModel):
    status: str
    time_s: float


class RequestPublic(BaseModel):
    id: int
    client_request_id: str
    status: Literal["pending", "assigned", "rejected", "picked_up", "delivered", "cancelled"]
    vehicle_id: int | None
    pickup_eta_s: float | None
    time_s: float
    origin: int
    destination: int
    latest_pickup_s: float
    direct_time_s: float
    direct_distance_m: float
    max_ride_time_s: float
    history: list[StatusEntry]


class StopPublic(BaseModel):
    node: int
    request_id: int
    kind: Literal["pickup", "dropoff"]


class RequestItemAnswer(BaseModel):
    status_code: int
    """What `POST /requests` would answer for the item alone: 201, 200 (a repeat), 409, 422."""
    request: RequestPublic | None
    """The request (201, 200); null if the item was refused."""
    detail: str | None
    """Why the item was refused (409, 422), naming the field and value; null otherwise."""


class RequestsBulkAnswer(BaseModel):
    results: list[RequestItemAnswer]
    """One per item, in the order posted."""


class RequestCancelled(RequestPublic):
    schedule: list[StopPublic] | None
    """The new schedule of `vehicle_id` without the request's stops (null if it had none)."""


# -- vehicles ------------------------------------------------------------------------------------


class VehicleCreate(_In):
    vehicle_id: Id
    node: Node
    time_s: Seconds | None = None
    """Default: the clock."""
    capacity_seats: Annotated[int, Field(strict=True, ge=1)] | None = None
    """Default: the scenario's capacity."""


class VehiclesBulk(_In):
    vehicles: Annotated[list[VehicleCreate], Field(max_length=10_000)]
    """Registered in the order given."""


class RepositioningPublic(BaseModel):
    target_node: int
    arrival_s: float


class VehiclePublic(BaseModel):
    vehicle_id: int
    state: Literal["idle", "to_pickup", "occupied", "repositioning"]
    node: int
    """Planning node: the next node the vehicle passes (or the stop it boards at)."""
    time_s: float
    """When it is there and free to drive on."""
    capacity_seats: int
    onboard: list[int]
    ride_deadline_s: dict[int, float]
    """Latest drop-off arrival of each on-board request."""
    schedule: list[StopPublic]
    repositioning: RepositioningPublic | None
    revision: int


class VehicleItemAnswer(BaseModel):
    status_code: int
    """What `POST /vehicles` would answer for the item alone: 201, 409 (registered), 422."""
    vehicle: VehiclePublic | None
    """The vehicle registered (201); null if the item was refused."""
    detail: str | None
    """Why the item was refused, naming the field and value; null otherwise."""


class VehiclesBulkAnswer(BaseModel):
    results: list[VehicleItemAnswer]
    """One per item, in the order posted."""


class VehicleList(BaseModel):
    vehicles: list[VehiclePublic]


class PositionReport(_In):
    kind: Literal["position"]
    node: Node
    time_s: Seconds


class PickedUpReport(_In):
    kind: Literal["picked_up"]
    request_id: Id
    time_s: Seconds
    departure_s: Seconds


class DroppedOffReport(_In):
    kind: Literal["dropped_off"]
    request_id: Id
    time_s: Seconds


class RepositioningEndedReport(_In):
    kind: Literal["repositioning_ended"]
    node: Node
    time_s: Seconds


VehicleEventReport = Annotated[
    PositionReport | PickedUpReport | DroppedOffReport | RepositioningEndedReport,
    Field(discriminator="kind"),
]


class VehicleEvents(_In):
    events: list[VehicleEventReport]


class FleetVehicleEvents(_In):
    vehicle_id: Id
    events: list[VehicleEventReport]


class FleetEvents(_In):
    vehicles: list[FleetVehicleEvents]


class FleetEventsApplied(BaseModel):
    vehicles: int
    """Vehicles named in the call."""
    events: int
    """Events received (a repeat of an event applied before changes nothing)."""


# -- clock ---------------------------------------------------------------------------------------


class ClockAdvance(_In):
    now_s: Seconds
    vehicles: list[FleetVehicleEvents] | None = None
    """The vehicles' reports of the step, as `POST /vehicles/events` takes them: applied (one
    atomic write) before the batches run."""
    requests: Annotated[list[RequestCreate], Field(max_length=10_000)] | None = None
    """New requests of the step, as `POST /requests/bulk` takes them: stored first (each item
    answered in the answer's `requests`), so the batches plan them."""


class ClockPublic(BaseModel):
    now_s: float
    mode: Literal["replay", "live"]
    batch_no: int | None
    """The last batch committed (k of start + 60 k), null before the first."""
    last_batch_s: float | None
    start_s: float
    """The run's slice [start_s, end_s) and repositioning interval: a replay client checks
    that they are its own."""
    end_s: float
    repositioning_interval_s: float


class BatchPublic(BaseModel):
    batch_no: int
    now_s: float
    assigned: dict[int, int]
    """New request id -> vehicle id, in request id order."""
    rejected: list[int]
    reassigned: dict[int, int]
    """Request id -> its new vehicle, for pick-ups moved to another vehicle."""
    duration_s: float | None
    """Wall time of the assignment call (timing KPIs only)."""
    repositioning_s: float | None
    """At a repositioning tick: wall time waiting for the worker's acknowledgement."""


class OrderPublic(BaseModel):
    vehicle_id: int
    target_node: int


class ClockAnswerPublic(BaseModel):
    now_s: float
    batches: list[BatchPublic]
    schedules: dict[int, list[StopPublic]]
    """The new schedule of every vehicle whose schedule changed."""
    orders: list[OrderPublic]
    """Repositioning orders applied to vehicles still idle."""
    requests: list[RequestItemAnswer] | None = None
    """One answer per item of the body's `requests`, in order (null if it had none)."""


class Health(BaseModel):
    status: Literal["ok"]
    store: str
    run: str | None
