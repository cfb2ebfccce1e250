"""Typed ids used across the system."""

from __future__ import annotations

from typing import NewType

NodeId = NewType("NodeId", int)
"""Dense index of a node in a RoadNetwork's tables (0 .. node_count - 1)."""

ZoneId = NewType("ZoneId", int)
"""Dense index of a zone (0 .. zone_count - 1)."""

VehicleId = NewType("VehicleId", int)
RequestId = NewType("RequestId", int)
