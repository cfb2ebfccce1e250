"""`GET /network`, `/network/nodes`, `/network/edges` and `/zones`: the map's base layer (GeoJSON).

The minimal version of the `coords` contract (CONTRACTS.md) that the map branch needs; the
GeoJSON itself is `dispatcher.api.map_geo`.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query

from dispatcher.api import map_geo
from dispatcher.api.deps import CoreDep
from dispatcher.service import BadInput

router = APIRouter(tags=["network"])

BBOX = Query(None, description="min_lon,min_lat,max_lon,max_lat (WGS84 degrees)")


def _bbox(text: str | None) -> map_geo.BBox | None:
    try:
        return map_geo.parse_bbox(text)
    except ValueError as exc:
        raise BadInput(str(exc)) from None


@router.get("/network")
def read_network(core: CoreDep) -> dict[str, Any]:
    """The network's name, bounding box `[min_lon, min_lat, max_lon, max_lat]` and node counts."""
    return map_geo.network_info(core.network)


@router.get("/network/nodes")
def read_nodes(core: CoreDep, bbox: str | None = BBOX) -> dict[str, Any]:
    """The nodes (inside `bbox`) as GeoJSON Points with their external id."""
    return map_geo.nodes_geojson(core.network, _bbox(bbox))


@router.get("/network/edges")
def read_edges(core: CoreDep, bbox: str | None = BBOX) -> dict[str, Any]:
    """The edges (touching `bbox`) as GeoJSON LineStrings `{from, to}`."""
    return map_geo.edges_geojson(core.network, _bbox(bbox))


@router.get("/zones")
def read_zones(core: CoreDep) -> dict[str, Any]:
    """The zones as GeoJSON MultiPoints of their nodes, with their centroid."""
    return map_geo.zones_geojson(core.network, core.scenario.zoning)
