"""Domain records: requests, stops and the planning view of a vehicle.

A schedule is a tuple of stops. A vehicle's planning position is the next network node it will
pass and the time it gets there (a vehicle always finishes the street it is on).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import StrEnum

from services.ids import NodeId, RequestId, VehicleId
from services.service_rules import check_rules, max_ride_time_s, release_time_s


class StopKind(StrEnum):
    PICKUP = "pickup"
    DROPOFF = "dropoff"


@dataclass(frozen=True, slots=True)
class ServiceParams:
    """Service design parameters of the paper's case study (§5)."""

    capacity_seats: int = 4
    max_wait_s: float = 360.0
    max_detour: float = 0.4
    boarding_s: float = 30.0
    batch_interval_s: float = 60.0
    repositioning_interval_s: float = 900.0
    assignment_reward_s: float = 100_000.0
    """π of eq. 5: reward per served request, in seconds of system time."""
    objective: str = "system-time"
    """How schedules are rated: "system-time" (eq. 5) or "distance-and-user-times" (FleetPy's
    `distance_and_user_times_man`, weights below; `services.objective`)."""
    value_of_time_ct_per_s: float = 0.45833
    distance_cost_ct_per_m: float = 0.0694
    release: str = "request"
    """When a request is released and its wait starts: "request" or "floored" to the batch step
    (FleetPy's; `services.service_rules`)."""
    detour_limit: str = "paper"
    """"paper": (1 + max_detour) × direct from the pick-up's departure; "fleetpy": (1 +
    max_detour) × (direct + boarding) from the start of boarding (`services.service_rules`)."""

    def __post_init__(self) -> None:
        check_rules(self)


@dataclass(frozen=True, slots=True)
class Request:
    """A trip request for one seat, with its time windows derived from the service parameters."""

    id: RequestId
    time_s: float
    origin: NodeId
    destination: NodeId
    direct_time_s: float
    direct_distance_m: float
    latest_pickup_s: float
    max_ride_time_s: float

    @staticmethod
    def create(
        id: RequestId,
        time_s: float,
        origin: NodeId,
        destination: NodeId,
        *,
        direct_time_s: float,
        direct_distance_m: float,
        params: ServiceParams,
    ) -> Request:
        released_s = float(release_time_s(float(time_s), params))
        return Request(
            id=id,
            time_s=released_s,
            origin=origin,
            destination=destination,
            direct_time_s=float(direct_time_s),
            direct_distance_m=float(direct_distance_m),
            latest_pickup_s=released_s + params.max_wait_s,
            max_ride_time_s=float(max_ride_time_s(float(direct_time_s), params)),
        )


@dataclass(frozen=True, slots=True)
class Stop:
    node: NodeId
    request_id: RequestId
    kind: StopKind

    @property
    def is_pickup(self) -> bool:
        return self.kind is StopKind.PICKUP


Schedule = tuple[Stop, ...]


@dataclass(frozen=True, slots=True)
class VehiclePlan:
    """What the planner knows of a vehicle: where and when it is free, who is on board.

    Immutable by contract: the stores hand one object to every reader, so `ride_deadline_s` (a
    dict) is copied before any change, never changed in place."""

    id: VehicleId
    node: NodeId
    time_s: float
    """When the vehicle reaches `node` (or finishes boarding there) and can drive on. A vehicle
    at rest keeps the time it got there: it is free from then on (see `at`)."""
    capacity_seats: int
    onboard: tuple[RequestId, ...] = ()
    """Requests on board, sorted by id."""
    ride_deadline_s: dict[RequestId, float] = field(default_factory=dict)
    """Latest drop-off arrival of each on-board request (pick-up departure + max ride time)."""
    schedule: Schedule = ()
    """The schedule the vehicle currently follows (assigned, not yet served stops)."""

    @property
    def onboard_seats(self) -> int:
        return len(self.onboard)

    def at(self, now_s: float) -> VehiclePlan:
        """The plan as of `now_s`: a vehicle free since before `now_s` is free at `now_s`.

        A world's planning view of a vehicle at rest says "at its node, now"; a stored plan need
        not be rewritten every batch to say so, because this gives the same view.
        """
        return self if self.time_s >= now_s else replace(self, time_s=float(now_s))
