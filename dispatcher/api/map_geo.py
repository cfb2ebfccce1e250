"""The map's base layer as GeoJSON (pure): the network's nodes and edges, and the zones.

Coordinates are the network's `lon`/`lat` arrays (WGS84); ids on the way out are the network's
external node ids. `GET /network*` and `GET /zones` answer these, and `ridepool view` serves the
same for a finished run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from services.network import RoadNetwork

BBox = tuple[float, float, float, float]
"""(min_lon, min_lat, max_lon, max_lat)."""


class ZonesLike(Protocol):
    @property
    def centroids(self) -> np.ndarray: ...

    @property
    def zone_count(self) -> int: ...

    def nodes_of_zone(self, zone: int) -> np.ndarray: ...


def parse_bbox(text: str | None) -> BBox | None:
    """`"min_lon,min_lat,max_lon,max_lat"` -> a tuple; ValueError naming the value."""
    if text is None or text == "":
        return None
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4 or not all(np.isfinite(values)):
        raise ValueError(f"bbox={text!r}: give four numbers min_lon,min_lat,max_lon,max_lat")
    a, b, c, d = values
    if a > c or b > d:
        raise ValueError(f"bbox={text!r}: the minimum must not exceed the maximum")
    return (a, b, c, d)


def network_bbox(network: RoadNetwork) -> list[float]:
    lon, lat = network.lon, network.lat
    return [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())]


def network_info(network: RoadNetwork) -> dict[str, Any]:
    return {
        "name": network.name,
        "bbox": network_bbox(network),
        "node_count": network.node_count,
        "access_node_count": int(np.count_nonzero(network.access)),
    }


def _inside(network: RoadNetwork, bbox: BBox | None) -> np.ndarray:
    if bbox is None:
        return np.ones(network.node_count, dtype=bool)
    lon, lat = network.lon, network.lat
    return (lon >= bbox[0]) & (lon <= bbox[2]) & (lat >= bbox[1]) & (lat <= bbox[3])


def _collection(features: Sequence[dict[str, Any]]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features)}


def _point(lon: float, lat: float) -> list[float]:
    return [float(lon), float(lat)]


def nodes_geojson(network: RoadNetwork, bbox: BBox | None = None) -> dict[str, Any]:
    """The nodes inside `bbox` as Points, properties `{id, access}`."""
    ext, lon, lat, access = network.external_ids, network.lon, network.lat, network.access
    return _collection(
        [
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": _point(lon[i], lat[i])},
                "properties": {"id": int(ext[i]), "access": bool(access[i])},
            }
            for i in np.flatnonzero(_inside(network, bbox))
        ]
    )


def edges_geojson(network: RoadNetwork, bbox: BBox | None = None) -> dict[str, Any]:
    """The edges with an end inside `bbox` as LineStrings, properties `{from, to}`."""
    ext, lon, lat = network.external_ids, network.lon, network.lat
    inside = _inside(network, bbox)
    a, b = network.edge_from, network.edge_to
    keep = np.flatnonzero(inside[a] | inside[b])
    return _collection(
        [
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [_point(lon[a[e]], lat[a[e]]), _point(lon[b[e]], lat[b[e]])],
                },
                "properties": {"from": int(ext[a[e]]), "to": int(ext[b[e]])},
            }
            for e in keep
        ]
    )


def zones_geojson(network: RoadNetwork, zoning: ZonesLike) -> dict[str, Any]:
    """Each zone as a MultiPoint of its nodes, properties `{zone_id, centroid_node,
    centroid_lat, centroid_lon, node_count}`."""
    ext, lon, lat = network.external_ids, network.lon, network.lat
    features = []
    for z in range(zoning.zone_count):
        nodes = zoning.nodes_of_zone(z)
        c = int(zoning.centroids[z])
        features.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "MultiPoint",
                    "coordinates": [_point(lon[i], lat[i]) for i in nodes],
                },
                "properties": {
                    "zone_id": z,
                    "centroid_node": int(ext[c]),
                    "centroid_lat": float(lat[c]),
                    "centroid_lon": float(lon[c]),
                    "node_count": int(len(nodes)),
                },
            }
        )
    return _collection(features)
