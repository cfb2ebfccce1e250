"""GeoJSON of one network and its zones (RFC 7946: WGS84 positions as [lon, lat]).

`NetworkGeo` builds the features once; a bounding-box query only selects among them. Pure: no
FastAPI here (the routes are in `routes_network`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from services.network import RoadNetwork
from services.zones import Zoning

BBox = tuple[float, float, float, float]
"""(min_lon, min_lat, max_lon, max_lat), degrees."""


class BadBBox(ValueError):
    """A bbox query parameter that is not four finite numbers with min < max."""


def parse_bbox(text: str) -> BBox:
    """'min_lon,min_lat,max_lon,max_lat' -> floats; `BadBBox` says what is wrong."""
    parts = text.split(",")
    if len(parts) != 4:
        raise BadBBox(f"bbox={text!r}: expected 4 numbers min_lon,min_lat,max_lon,max_lat")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise BadBBox(
            f"bbox={text!r}: expected 4 numbers min_lon,min_lat,max_lon,max_lat"
        ) from None
    if not all(math.isfinite(v) for v in values):
        raise BadBBox(f"bbox={text!r}: the numbers must be finite")
    min_lon, min_lat, max_lon, max_lat = values
    if not (min_lon < max_lon and min_lat < max_lat):
        raise BadBBox(f"bbox={text!r}: min_lon < max_lon and min_lat < max_lat, please")
    return min_lon, min_lat, max_lon, max_lat


def collection(features: list[dict[str, Any]]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": features}


class NetworkGeo:
    """The nodes, edges and zones of a network as GeoJSON features."""

    def __init__(self, network: RoadNetwork, zoning: Zoning) -> None:
        self.network = network
        lon = np.asarray(network.lon, dtype=np.float64)
        lat = np.asarray(network.lat, dtype=np.float64)
        self._lon, self._lat = lon, lat
        ext = [int(x) for x in network.external_ids]
        access = [bool(a) for a in network.access]
        lon_l, lat_l = lon.tolist(), lat.tolist()
        self._nodes = [
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [lon_l[i], lat_l[i]]},
                "properties": {"id": ext[i], "access": access[i]},
            }
            for i in range(network.node_count)
        ]
        frm, to = network.edge_from.tolist(), network.edge_to.tolist()
        length_m = network.edge_length_m.tolist()
        self._edges = [
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [[lon_l[a], lat_l[a]], [lon_l[b], lat_l[b]]],
                },
                "properties": {"from": ext[a], "to": ext[b], "length_m": length_m[j]},
            }
            for j, (a, b) in enumerate(zip(frm, to, strict=True))
        ]
        self._zones = collection(
            [self._zone(z, zoning, ext, lon_l, lat_l) for z in range(zoning.zone_count)]
        )

    @staticmethod
    def _zone(
        z: int, zoning: Zoning, ext: list[int], lon: list[float], lat: list[float]
    ) -> dict[str, Any]:
        members = np.flatnonzero(zoning.zone_of_node == z).tolist()
        c = int(zoning.centroids[z])
        return {
            "type": "Feature",
            "geometry": {"type": "MultiPoint", "coordinates": [[lon[i], lat[i]] for i in members]},
            "properties": {
                "zone_id": int(zoning.labels[z]),
                "centroid_node": ext[c],
                "centroid_lat": lat[c],
                "centroid_lon": lon[c],
                "node_count": len(members),
            },
        }

    def bbox(self) -> list[float]:
        """[min_lon, min_lat, max_lon, max_lat] of every node."""
        return [
            float(self._lon.min()),
            float(self._lat.min()),
            float(self._lon.max()),
            float(self._lat.max()),
        ]

    def _inside(self, box: BBox | None) -> np.ndarray:
        if box is None:
            return np.ones(self.network.node_count, dtype=bool)
        min_lon, min_lat, max_lon, max_lat = box
        lon, lat = self._lon, self._lat
        return (lon >= min_lon) & (lon <= max_lon) & (lat >= min_lat) & (lat <= max_lat)

    def nodes(self, box: BBox | None = None) -> dict[str, Any]:
        """Points of the nodes inside `box` (border included), by dense id."""
        inside = np.flatnonzero(self._inside(box)).tolist()
        return collection([self._nodes[i] for i in inside])

    def edges(self, box: BBox | None = None) -> dict[str, Any]:
        """LineStrings of the edges with an end inside `box` (so lines leaving it are drawn)."""
        inside = self._inside(box)
        keep = inside[self.network.edge_from] | inside[self.network.edge_to]
        return collection([self._edges[j] for j in np.flatnonzero(keep).tolist()])

    def zones(self) -> dict[str, Any]:
        """A MultiPoint of each zone's nodes, with its id and centroid."""
        return self._zones
