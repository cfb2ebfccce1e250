"""Scenarios: a calibrated road network, its zones, the trip requests and the service parameters."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from services.domain import Request, ServiceParams

if TYPE_CHECKING:
    from services.network.core import RoadNetwork
    from services.zones import Zoning


@dataclass(eq=False)
class Scenario:
    name: str
    network: RoadNetwork
    """Calibrated: `network.time_s` are the planning travel times."""
    zoning: Zoning
    requests: tuple[Request, ...]
    """Sorted by (time_s, id); ids are 0 .. len-1 in that order."""
    params: ServiceParams
    summary: dict[str, Any] = field(default_factory=dict)

    def requests_between(self, start_s: float, end_s: float) -> tuple[Request, ...]:
        """Requests with start_s <= time_s < end_s, in order."""
        return tuple(r for r in self.requests if start_s <= r.time_s < end_s)
