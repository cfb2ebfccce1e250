"""The repositioning interface: a fleet snapshot and a forecast in, repositioning orders out."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.network import RoadNetwork
from services.zones import Zoning


@dataclass(frozen=True, slots=True)
class RepositionOrder:
    vehicle_id: VehicleId
    target_node: NodeId


RECENT_WINDOW_S = 3600.0
"""How far back a snapshot's `recent_requests` reach: the last hour (at least one repositioning
interval). The myopic forecast reads the last interval of it, the learned one the whole hour."""


def recent_since_s(now_s: float, interval_s: float) -> float:
    """Start of the snapshot's recent window at `now_s`: [now - max(interval, 1 h), now)."""
    return now_s - max(interval_s, RECENT_WINDOW_S)


@dataclass(frozen=True, slots=True)
class FleetSnapshot:
    """What a repositioning algorithm sees at time `now_s`."""

    now_s: float
    vehicles: Sequence[VehiclePlan]
    """Every vehicle, sorted by id, with planning position and current schedule."""
    idle: tuple[VehicleId, ...]
    """Vehicles with no schedule and no repositioning leg, sorted: the ones that may be sent."""
    repositioning_until: Mapping[VehicleId, tuple[NodeId, float]]
    """Vehicles still on a repositioning leg: target node and arrival time there."""
    requests: Mapping[RequestId, Request]
    """Every request referenced by a schedule or on board."""
    rejected_since_last: Sequence[Request]
    """Requests rejected since the previous repositioning call, sorted by id (React)."""
    recent_requests: Sequence[Request]
    """Requests that arrived in [`recent_since_s`(now_s, interval), now_s), sorted by id: the last
    hour, whatever their status (the myopic and learned forecasts)."""


@dataclass(frozen=True, slots=True)
class Context:
    """The static world a repositioning algorithm plans in."""

    network: RoadNetwork
    zoning: Zoning
    params: ServiceParams


class Forecast(Protocol):
    def rates(
        self,
        now_s: float,
        *,
        horizon_s: float,
        bin_s: float,
        recent_requests: Sequence[Request],
    ) -> np.ndarray:
        """Expected requests per (bin, origin zone, destination zone): shape (T, Z, Z), T =
        ceil(horizon_s / bin_s); bin k covers [now_s + k*bin_s, now_s + (k+1)*bin_s).
        `recent_requests` are the snapshot's: the requests of the last hour (or of the last
        repositioning interval if that is longer); a forecast reads the part it needs."""
        ...


class Repositioner(Protocol):
    def __call__(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> list[RepositionOrder]:
        """Orders for idle vehicles (at most one each, sorted by vehicle id)."""
        ...


def call_counted(
    algorithm: Repositioner,
    snapshot: FleetSnapshot,
    forecast: Forecast,
    context: Context,
    rng: np.random.Generator,
) -> tuple[list[RepositionOrder], dict[str, float]]:
    """The algorithm's orders and its solver counts (kpis.json's solver block; see
    `services.solver_counts`): through its `counted` method where it has one, else none."""
    counted = getattr(algorithm, "counted", None)
    if counted is None:
        return list(algorithm(snapshot, forecast, context, rng)), {}
    orders, counts = counted(snapshot, forecast, context, rng)
    return list(orders), dict(counts)
