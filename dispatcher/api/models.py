"""Wire models of the dispatcher API, split by role: `*Create` / `*Report` bodies in,
`*Public` answers out (docs/SERVICES.md). A node is the network's external id (an int), or in a
body a WGS84 point `{"lat", "lon"}` snapped to the nearest access node; an answer that names a
node gives its coordinates beside it. Times are float seconds since the scenario's midnight.
Bodies refuse unknown fields, so a misspelt field is a 422 that names it rather than a silent
default; they refuse NaN and Infinity, and ints beyond 64 bits. Every field's docstring is its
description in the OpenAPI schema (`use_attribute_docstrings`); the examples are the default
scenario's (chicago)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import Path
from pydantic import BaseModel, ConfigDict, Discriminator, Field, JsonValue, Tag
from pydantic.config import JsonDict

INT64_MAX = 2**63 - 1
DAY_S = 86400.0
"""A vehicle registers within the scenario's day [0, 86400] s."""
EVENT_MAX_S = 2 * DAY_S
"""A vehicle's report may run into the night after the day (the last trips end after 24 h)."""
MAX_SEATS = 20

EXAMPLE_NODE = 2775
"""A chicago access node (the Loop, at 41.87834 N, 87.62981 W)."""
EXAMPLE_POINT: JsonDict = {"lat": 41.8827, "lon": -87.6233}
"""A point in chicago (Millennium Park), 143 m from access node 4374."""
EXAMPLE_DESTINATION: JsonDict = {"lat": 41.9484, "lon": -87.6553}
"""A point in chicago (Wrigley Field), 163 m from access node 5839."""

Seconds = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite JSON number (an int is fine, a string is not)."""
Id = Annotated[int, Field(strict=True, ge=0, le=INT64_MAX)]
ExternalNode = Annotated[int, Field(strict=True, ge=-INT64_MAX - 1, le=INT64_MAX)]
RequestIdPath = Annotated[int, Path(ge=0, le=INT64_MAX, description="The request's id.")]
VehicleIdPath = Annotated[int, Path(ge=0, le=INT64_MAX, description="The vehicle's id.")]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, use_attribute_docstrings=True)


class _Out(BaseModel):
    model_config = ConfigDict(use_attribute_docstrings=True)


class LatLon(_In):
    """A WGS84 point; snapped to the nearest access node (422 if farther than --max-snap-m)."""

    model_config = ConfigDict(json_schema_extra={"examples": [EXAMPLE_DESTINATION]})

    lat: Annotated[float, Field(strict=True, ge=-90.0, le=90.0)]
    """Latitude, degrees north (WGS84)."""
    lon: Annotated[float, Field(strict=True, ge=-180.0, le=180.0)]
    """Longitude, degrees east (WGS84)."""


def _location_kind(value: Any) -> str:
    return "lat-lon" if isinstance(value, dict | LatLon) else "external-id"


LOCATION_TAGS = frozenset({"lat-lon", "external-id"})
"""The tags of `Location` in an error's location (not field names: dropped from messages)."""
Location = Annotated[
    Annotated[ExternalNode, Tag("external-id")] | Annotated[LatLon, Tag("lat-lon")],
    Discriminator(_location_kind),
]
"""A node: its external id, or a point snapped to the nearest access node (an object is
read as a point, anything else as an id: each error names one of them)."""


# -- requests ------------------------------------------------------------------------------------


class RequestCreate(_In):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "client_request_id": "rider-42-trip-1",
                    "origin": EXAMPLE_NODE,
                    "destination": EXAMPLE_DESTINATION,
                    "time_s": 30.0,
                }
            ]
        }
    )

    client_request_id: Annotated[str, Field(min_length=1, max_length=256)] | None = None
    """Idempotency key: the same key again answers the first request and creates nothing.
    Default: a key of the server's ("auto:<id>")."""
    origin: Location
    """Pick-up: an external node id, or {lat, lon} (degrees) snapped to an access node."""
    destination: Location
    """Drop-off: an external node id, or {lat, lon} (degrees) snapped to an access node."""
    time_s: Seconds | None = None
    """Request time, s since midnight. Default: the clock. Must be in the scenario slice and
    not before the clock."""


class RequestsBulk(_In):
    requests: Annotated[list[RequestCreate], Field(max_length=10_000)]
    """Created in the order given (their ids grow in that order); at most 10,000."""


class StatusEntry(_Out):
    status: str
    """A status the request entered."""
    time_s: float
    """When, s since midnight."""


class RequestPublic(_Out):
    id: int
    """The request's id (0, 1, ... in the order received)."""
    client_request_id: str
    """The idempotency key posted, or the server's ("auto:<id>")."""
    status: Literal[
        "pending", "assigned", "rejected", "picked_up", "delivered", "cancelled", "no_show"
    ]
    """Where the request is in its life."""
    vehicle_id: int | None
    """The vehicle serving it; null while pending, rejected or cancelled before assignment."""
    pickup_eta_s: float | None
    """Planned pick-up time, s since midnight; null when not assigned."""
    time_s: float
    """Request time, s since midnight."""
    origin: int
    """Pick-up node (external id)."""
    origin_lat: float | None
    """Pick-up node's latitude, degrees (null on a network without a CRS)."""
    origin_lon: float | None
    """Pick-up node's longitude, degrees (null on a network without a CRS)."""
    destination: int
    """Drop-off node (external id)."""
    destination_lat: float | None
    """Drop-off node's latitude, degrees (null on a network without a CRS)."""
    destination_lon: float | None
    """Drop-off node's longitude, degrees (null on a network without a CRS)."""
    latest_pickup_s: float
    """Latest pick-up time, s since midnight (time_s + the maximum wait)."""
    direct_time_s: float
    """Fastest direct drive origin -> destination, s."""
    direct_distance_m: float
    """Length of that drive, m."""
    max_ride_time_s: float
    """Longest ride allowed (direct time times 1 + the maximum detour), s."""
    history: list[StatusEntry]
    """Every status entered, in order."""


class StopPublic(_Out):
    node: int
    """The stop's node (external id)."""
    lat: float | None
    """The node's latitude, degrees (null on a network without a CRS)."""
    lon: float | None
    """The node's longitude, degrees (null on a network without a CRS)."""
    request_id: int
    """The request picked up or dropped off there."""
    kind: Literal["pickup", "dropoff"]
    """Pick-up or drop-off."""


class RequestItemAnswer(_Out):
    status_code: int
    """What `POST /requests` would answer for the item alone: 201, 200 (a repeat), 409, 422."""
    request: RequestPublic | None
    """The request (201, 200); null if the item was refused."""
    detail: str | None
    """Why the item was refused (409, 422), naming the field and value; null otherwise."""


class RequestsBulkAnswer(_Out):
    results: list[RequestItemAnswer]
    """One per item, in the order posted."""


class RequestCancelled(RequestPublic):
    schedule: list[StopPublic] | None
    """The new schedule of `vehicle_id` without the request's stops (null if it had none)."""


# -- vehicles ------------------------------------------------------------------------------------


class VehicleCreate(_In):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"vehicle_id": 0, "node": EXAMPLE_POINT, "capacity_seats": 4}]
        }
    )

    vehicle_id: Id
    """The vehicle's id (the client's choice, unique in the run)."""
    node: Location
    """Where it starts: an external node id, or {lat, lon} (degrees) snapped to an access node."""
    time_s: Annotated[float, Field(strict=True, ge=0.0, le=DAY_S)] | None = None
    """When it is there and free, s since midnight, within the day [0, 86400]. Default: the
    clock."""
    capacity_seats: Annotated[int, Field(strict=True, ge=1, le=MAX_SEATS)] | None = None
    """Passenger seats, 1 to 20. Default: the scenario's capacity."""


class VehiclesBulk(_In):
    vehicles: Annotated[list[VehicleCreate], Field(max_length=10_000)]
    """Registered in the order given; at most 10,000."""


class RepositioningPublic(_Out):
    target_node: int
    """Where the vehicle drives empty (external id)."""
    target_lat: float | None
    """The target's latitude, degrees (null on a network without a CRS)."""
    target_lon: float | None
    """The target's longitude, degrees (null on a network without a CRS)."""
    arrival_s: float
    """Planned arrival, s since midnight."""


class VehiclePublic(_Out):
    vehicle_id: int
    """The vehicle's id."""
    state: Literal["idle", "to_pickup", "occupied", "repositioning"]
    """Occupied, else repositioning, else on its way to a pick-up, else idle."""
    node: int
    """Planning node (external id): the next node the vehicle passes (or the stop it boards at)."""
    lat: float | None
    """The planning node's latitude, degrees (null on a network without a CRS)."""
    lon: float | None
    """The planning node's longitude, degrees (null on a network without a CRS)."""
    time_s: float
    """When it is there and free to drive on, s since midnight."""
    capacity_seats: int
    """Passenger seats."""
    onboard: list[int]
    """Ids of the requests on board."""
    ride_deadline_s: dict[int, float]
    """Latest drop-off arrival of each on-board request, s since midnight."""
    schedule: list[StopPublic]
    """Stops planned, in order."""
    repositioning: RepositioningPublic | None
    """The empty drive it is on, if any."""
    revision: int
    """The record's revision (grows with every write)."""


class VehicleItemAnswer(_Out):
    status_code: int
    """What `POST /vehicles` would answer for the item alone: 201, 409 (registered), 422."""
    vehicle: VehiclePublic | None
    """The vehicle registered (201); null if the item was refused."""
    detail: str | None
    """Why the item was refused, naming the field and value; null otherwise."""


class VehiclesBulkAnswer(_Out):
    results: list[VehicleItemAnswer]
    """One per item, in the order posted."""


class VehicleList(_Out):
    vehicles: list[VehiclePublic]
    """Every vehicle, by id."""


EventTime = Annotated[float, Field(strict=True, ge=0.0, le=EVENT_MAX_S)]


class PositionReport(_In):
    kind: Literal["position"]
    """A planning position: where the vehicle will be next and when."""
    node: Location
    """The next node it passes: an external id, or {lat, lon} (degrees) snapped to an access
    node."""
    time_s: EventTime
    """When it is there, s since midnight (0 to 172800: the day and the night after it)."""


class PickedUpReport(_In):
    kind: Literal["picked_up"]
    """A rider boarded."""
    request_id: Id
    """The request picked up."""
    time_s: EventTime
    """When the vehicle arrived at the stop, s since midnight."""
    departure_s: EventTime
    """When it left the stop, s since midnight."""


class DroppedOffReport(_In):
    kind: Literal["dropped_off"]
    """A rider alighted."""
    request_id: Id
    """The request dropped off."""
    time_s: EventTime
    """When, s since midnight."""


class RepositioningEndedReport(_In):
    kind: Literal["repositioning_ended"]
    """An empty drive ended."""
    node: Location
    """Where: an external id, or {lat, lon} (degrees) snapped to an access node."""
    time_s: EventTime
    """When, s since midnight."""


VehicleEventReport = Annotated[
    PositionReport | PickedUpReport | DroppedOffReport | RepositioningEndedReport,
    Field(discriminator="kind"),
]

_EXAMPLE_EVENTS: list[JsonValue] = [
    {"kind": "position", "node": EXAMPLE_POINT, "time_s": 60.0},
]


class VehicleEvents(_In):
    model_config = ConfigDict(json_schema_extra={"examples": [{"events": _EXAMPLE_EVENTS}]})

    events: list[VehicleEventReport]
    """The vehicle's events since its last report, in order."""


class FleetVehicleEvents(_In):
    vehicle_id: Id
    """The vehicle reporting."""
    events: list[VehicleEventReport]
    """Its events since its last report, in order."""


class FleetEvents(_In):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"vehicles": [{"vehicle_id": 0, "events": _EXAMPLE_EVENTS}]}]
        }
    )

    vehicles: list[FleetVehicleEvents]
    """Each vehicle's events."""


class FleetEventsApplied(_Out):
    vehicles: int
    """Vehicles named in the call."""
    events: int
    """Events received (a repeat of an event applied before changes nothing)."""


# -- clock ---------------------------------------------------------------------------------------


class ClockAdvance(_In):
    model_config = ConfigDict(json_schema_extra={"examples": [{"now_s": 60.0}]})

    now_s: Seconds
    """The new clock, s since midnight: not before the clock, not after the run's last batch."""
    vehicles: list[FleetVehicleEvents] | None = None
    """The vehicles' reports of the step, as `POST /vehicles/events` takes them: applied (one
    atomic write) before the batches run."""
    requests: Annotated[list[RequestCreate], Field(max_length=10_000)] | None = None
    """New requests of the step, as `POST /requests/bulk` takes them: stored first (each item
    answered in the answer's `requests`), so the batches plan them."""


class ClockPublic(_Out):
    now_s: float
    """The clock, s since midnight."""
    mode: Literal["replay", "live"]
    """Replay: the client moves the clock (POST /clock); live: the wall clock does."""
    batch_no: int | None
    """The last batch committed (k of start + 60 k), null before the first."""
    last_batch_s: float | None
    """Its time, s since midnight; null before the first."""
    start_s: float
    """The run's slice [start_s, end_s) and repositioning interval: a replay client checks
    that they are its own. Slice start, s since midnight."""
    end_s: float
    """Slice end (exclusive), s since midnight."""
    repositioning_interval_s: float
    """Seconds between repositioning ticks."""


class BatchPublic(_Out):
    batch_no: int
    """k of the batch at start + 60 k."""
    now_s: float
    """The batch's time, s since midnight."""
    assigned: dict[int, int]
    """New request id -> vehicle id, in request id order."""
    rejected: list[int]
    """Ids of the requests rejected."""
    reassigned: dict[int, int]
    """Request id -> its new vehicle, for pick-ups moved to another vehicle."""
    duration_s: float | None
    """Wall time of the assignment call, s (timing KPIs only)."""
    repositioning_s: float | None
    """At a repositioning tick: wall time waiting for the worker's acknowledgement, s."""
    solver: dict[str, float] = {}
    """Counts of the solvers' shortcuts in this batch (and, at a tick, the worker's): summed by
    the replay into kpis.json's `solver` block (names in `services.solver_counts`)."""


class OrderPublic(_Out):
    vehicle_id: int
    """The vehicle sent."""
    target_node: int
    """Where to (external id)."""
    target_lat: float | None
    """The target's latitude, degrees (null on a network without a CRS)."""
    target_lon: float | None
    """The target's longitude, degrees (null on a network without a CRS)."""


class ClockAnswerPublic(_Out):
    now_s: float
    """The clock after the call, s since midnight."""
    batches: list[BatchPublic]
    """The batches run, in order."""
    schedules: dict[int, list[StopPublic]]
    """The new schedule of every vehicle whose schedule changed."""
    orders: list[OrderPublic]
    """Repositioning orders applied to vehicles still idle."""
    requests: list[RequestItemAnswer] | None = None
    """One answer per item of the body's `requests`, in order (null if it had none)."""


class Health(_Out):
    status: Literal["ok", "degraded"]
    """degraded: a live batch failed recently (HTTP 200 still: the dispatcher serves and runs
    the next batches; docs/SERVICES.md)."""
    reason: str | None = None
    """Why it is degraded (the failed batch and its error); null when ok."""
    store: str
    """The fleet store's kind."""
    run: str | None
    """The run's key prefix (null for a store given in-process)."""
