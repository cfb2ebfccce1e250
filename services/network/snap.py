"""Snap WGS84 points to the nearest access node of a network (a KD-tree, built once).

The tree holds the access nodes as points on a sphere of the Earth's mean radius, in 3-D
Cartesian coordinates. The straight-line (chord) distance between two points of a sphere grows
with their great-circle distance, so the nearest node by chord is the nearest by haversine,
exactly, anywhere on Earth (no local projection whose error grows away from its centre). The
distance reported is the great-circle one, in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from services.ids import NodeId

EARTH_RADIUS_M = 6_371_008.8
"""The mean Earth radius (IUGG), the radius of the haversine distance."""


def unit_xyz(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """(k, 3) points on the unit sphere of the given latitudes and longitudes (degrees)."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    cos_lat = np.cos(lat)
    return np.stack([cos_lat * np.cos(lon), cos_lat * np.sin(lon), np.sin(lat)], axis=-1)


def haversine_m(
    lat1_deg: np.ndarray | float,
    lon1_deg: np.ndarray | float,
    lat2_deg: np.ndarray | float,
    lon2_deg: np.ndarray | float,
) -> np.ndarray:
    """Great-circle distance in metres (elementwise)."""
    lat1, lon1 = np.radians(lat1_deg), np.radians(lon1_deg)
    lat2, lon2 = np.radians(lat2_deg), np.radians(lon2_deg)
    a = (
        np.sin((lat2 - lat1) / 2) ** 2
        + np.cos(lat1) * np.cos(lat2) * np.sin((lon2 - lon1) / 2) ** 2
    )
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


@dataclass(frozen=True, slots=True)
class Snapped:
    """Dense node ids of the nearest access nodes and their great-circle distances (m)."""

    nodes: np.ndarray  # int32 (k,)
    distance_m: np.ndarray  # float64 (k,)


class Snapper:
    """Nearest access node of WGS84 points; `lat`/`lon` are the network's node arrays."""

    def __init__(self, lat: np.ndarray, lon: np.ndarray, access: np.ndarray) -> None:
        self._access = np.flatnonzero(np.asarray(access, dtype=bool)).astype(np.int32)
        if self._access.size == 0:
            raise ValueError("the network has no access nodes to snap to")
        self._lat = np.asarray(lat, dtype=np.float64)
        self._lon = np.asarray(lon, dtype=np.float64)
        self._tree = cKDTree(unit_xyz(self._lat[self._access], self._lon[self._access]))

    @property
    def access_nodes(self) -> np.ndarray:
        return self._access

    def nearest_many(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> Snapped:
        """The nearest access node of each point (one tree query for all of them)."""
        points = unit_xyz(lat_deg, lon_deg).reshape(-1, 3)
        _, pos = self._tree.query(points, k=1)
        nodes = self._access[np.asarray(pos, dtype=np.int64)]
        distance = haversine_m(
            np.asarray(lat_deg, dtype=np.float64).reshape(-1),
            np.asarray(lon_deg, dtype=np.float64).reshape(-1),
            self._lat[nodes],
            self._lon[nodes],
        )
        return Snapped(nodes=nodes, distance_m=np.asarray(distance, dtype=np.float64))

    def nearest(self, lat_deg: float, lon_deg: float) -> tuple[NodeId, float]:
        """The nearest access node of one point and its distance in metres (scalar math: a
        one-point call of `nearest_many` spends most of its time building arrays)."""
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        cos_lat = math.cos(lat)
        _, pos = self._tree.query((cos_lat * math.cos(lon), cos_lat * math.sin(lon), math.sin(lat)))
        node = int(self._access[pos])
        lat2, lon2 = math.radians(self._lat[node]), math.radians(self._lon[node])
        a = (
            math.sin((lat2 - lat) / 2) ** 2
            + cos_lat * math.cos(lat2) * math.sin((lon2 - lon) / 2) ** 2
        )
        distance_m = 2 * EARTH_RADIUS_M * math.asin(math.sqrt(min(1.0, max(0.0, a))))
        return NodeId(node), distance_m
