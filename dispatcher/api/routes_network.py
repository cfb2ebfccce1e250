"""`/network` and `/zones`: the road network's summary and GeoJSON of its nodes, edges, zones.

The GeoJSON answers are built once (`NetworkGeo`) and sent as `application/geo+json`; the
models below only document their shape. A network without a CRS (projected x/y) has no GeoJSON
(409); its `GET /network` says `"crs": "projected"`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import orjson
from fastapi import APIRouter, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.geojson import BadBBox, BBox, NetworkGeo, parse_bbox
from dispatcher.service import BadInput, Conflict

router = APIRouter(tags=["network"])
GEOJSON = "application/geo+json"
CHICAGO_LOOP_BBOX = "-87.64,41.87,-87.62,41.89"


class _Doc(BaseModel):
    model_config = ConfigDict(use_attribute_docstrings=True)


class NetworkPublic(_Doc):
    name: str
    """The network's name."""
    crs: Literal["EPSG:4326", "projected"]
    """EPSG:4326: positions are WGS84 degrees; projected: x/y of a network without a CRS
    (bbox in its units, no {lat, lon} input, no GeoJSON)."""
    bbox: list[float]
    """[min_lon, min_lat, max_lon, max_lat] of the nodes, degrees."""
    node_count: int
    """Nodes."""
    access_node_count: int
    """Nodes where riders may board or alight (what {lat, lon} input snaps to)."""
    edge_count: int
    """Directed road links."""
    max_snap_m: float
    """A {lat, lon} farther than this from every access node is refused, m."""


class PointGeometry(_Doc):
    type: Literal["Point"]
    """GeoJSON geometry type."""
    coordinates: list[float]
    """[lon, lat], degrees."""


class NodeProperties(_Doc):
    id: int
    """External node id (what the API takes and answers)."""
    access: bool
    """Riders may board or alight here."""


class NodeFeature(_Doc):
    type: Literal["Feature"]
    """GeoJSON object type."""
    geometry: PointGeometry
    """The node's position."""
    properties: NodeProperties
    """The node."""


class NodeCollection(_Doc):
    type: Literal["FeatureCollection"]
    """GeoJSON object type."""
    features: list[NodeFeature]
    """One point per node."""


class LineGeometry(_Doc):
    type: Literal["LineString"]
    """GeoJSON geometry type."""
    coordinates: list[list[float]]
    """[[lon, lat] of the from node, [lon, lat] of the to node], degrees."""


class EdgeProperties(_Doc):
    from_: int = Field(alias="from")
    """External id of the node the link leaves."""
    to: int
    """External id of the node it enters."""
    length_m: float
    """Link length, m."""


class EdgeFeature(_Doc):
    type: Literal["Feature"]
    """GeoJSON object type."""
    geometry: LineGeometry
    """The link as a straight line."""
    properties: EdgeProperties
    """The link."""


class EdgeCollection(_Doc):
    type: Literal["FeatureCollection"]
    """GeoJSON object type."""
    features: list[EdgeFeature]
    """One line per directed link."""


class MultiPointGeometry(_Doc):
    type: Literal["MultiPoint"]
    """GeoJSON geometry type."""
    coordinates: list[list[float]]
    """[lon, lat] of each node of the zone, degrees."""


class ZoneProperties(_Doc):
    zone_id: int
    """The zone's id in its source (0..Z-1 for built zones)."""
    centroid_node: int
    """External id of the zone's centroid node."""
    centroid_lat: float
    """The centroid's latitude, degrees."""
    centroid_lon: float
    """The centroid's longitude, degrees."""
    node_count: int
    """Nodes in the zone (its points)."""


class ZoneFeature(_Doc):
    type: Literal["Feature"]
    """GeoJSON object type."""
    geometry: MultiPointGeometry
    """The zone's nodes."""
    properties: ZoneProperties
    """The zone."""


class ZoneCollection(_Doc):
    type: Literal["FeatureCollection"]
    """GeoJSON object type."""
    features: list[ZoneFeature]
    """One feature per zone."""


BBoxQuery = Annotated[
    str | None,
    Query(
        description="min_lon,min_lat,max_lon,max_lat (degrees; border included). Default: all.",
        examples=[CHICAGO_LOOP_BBOX],
    ),
]


def _geo(request: Request, core: CoreDep) -> NetworkGeo:
    geo: NetworkGeo = request.app.state.geo  # built with the core (`create_app`)
    if not core.network.geographic:
        raise Conflict(
            f"network {core.network.name!r} has no CRS (projected x/y): GeoJSON needs WGS84"
        )
    return geo


def _box(text: str | None) -> BBox | None:
    if text is None:
        return None
    try:
        return parse_bbox(text)
    except BadBBox as exc:
        raise BadInput(str(exc)) from None


def _answer(obj: dict[str, Any]) -> Response:
    return Response(orjson.dumps(obj), media_type=GEOJSON)


def _doc(model: type[BaseModel], what: str) -> dict[int | str, dict[str, Any]]:
    return {200: {"model": model, "description": what, "content": {GEOJSON: {}}}}


@router.get("/network")
def read_network(core: CoreDep, wire: WireDep) -> NetworkPublic:
    """The network's name, CRS, bounding box and counts."""
    net = core.network
    lon, lat = net.lon, net.lat
    return NetworkPublic(
        name=net.name,
        crs="EPSG:4326" if net.geographic else "projected",
        bbox=[float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())],
        node_count=net.node_count,
        access_node_count=int(net.access.sum()),
        edge_count=net.edge_count,
        max_snap_m=wire.max_snap_m,
    )


@router.get(
    "/network/nodes",
    response_class=Response,
    responses=_doc(NodeCollection, "GeoJSON FeatureCollection of Points"),
)
def read_nodes(request: Request, core: CoreDep, bbox: BBoxQuery = None) -> Response:
    """The nodes (inside `bbox`) as GeoJSON points with their external id."""
    box = _box(bbox)
    return _answer(_geo(request, core).nodes(box))


@router.get(
    "/network/edges",
    response_class=Response,
    responses=_doc(EdgeCollection, "GeoJSON FeatureCollection of LineStrings"),
)
def read_edges(request: Request, core: CoreDep, bbox: BBoxQuery = None) -> Response:
    """The links with an end inside `bbox` as GeoJSON lines (a map's base layer)."""
    box = _box(bbox)
    return _answer(_geo(request, core).edges(box))


@router.get(
    "/zones",
    response_class=Response,
    responses=_doc(ZoneCollection, "GeoJSON FeatureCollection of MultiPoints"),
)
def read_zones(request: Request, core: CoreDep) -> Response:
    """The repositioning zones: each a MultiPoint of its nodes, with its id and centroid."""
    return _answer(_geo(request, core).zones())
