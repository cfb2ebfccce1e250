"""GET /network, /network/nodes, /network/edges, /zones: the summary and valid GeoJSON
(RFC 7946 FeatureCollections that shapely parses), filtered by a validated bbox.

The tiny line network: nodes at (lat 0, lon 0..5), external ids 100..105, links both ways
between neighbours; two zones of three nodes (centroids 100 and 103).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator

import httpx
import pytest
import shapely
from asgi_sync import sync_client
from dispatch_calls import app_for, ok, refused
from dispatch_harness import tiny_scenario

from services.state.memory import MemoryFleetStore

GEOMETRY_DEPTH = {"Point": 1, "LineString": 2, "MultiPoint": 2, "Polygon": 3}


@pytest.fixture
def api() -> Iterator[httpx.Client]:
    with sync_client(app_for(MemoryFleetStore(), tiny_scenario(6, [], zones=2))) as client:
        yield client


def positions(coords: list, depth: int) -> list[list[float]]:
    return [coords] if depth == 1 else [p for c in coords for p in positions(c, depth - 1)]


def feature_collection(response: httpx.Response, geometry: str) -> list[dict]:
    """The features of a valid GeoJSON FeatureCollection whose geometries are all `geometry`."""
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/geo+json"
    fc = response.json()
    assert set(fc) == {"type", "features"} and fc["type"] == "FeatureCollection"
    for f in fc["features"]:
        assert set(f) == {"type", "geometry", "properties"} and f["type"] == "Feature"
        assert f["geometry"]["type"] == geometry and isinstance(f["properties"], dict)
        for lon, lat in positions(f["geometry"]["coordinates"], GEOMETRY_DEPTH[geometry]):
            assert math.isfinite(lon) and -180 <= lon <= 180
            assert math.isfinite(lat) and -90 <= lat <= 90
    parsed = shapely.from_geojson(json.dumps(fc))  # raises on invalid GeoJSON
    assert len(shapely.get_parts(parsed)) == len(fc["features"])
    return fc["features"]


def test_the_network_summary(api: httpx.Client) -> None:
    assert ok(api.get("/network")) == {
        "name": "tiny",
        "crs": "EPSG:4326",
        "bbox": [0.0, 0.0, 5.0, 0.0],
        "node_count": 6,
        "access_node_count": 6,
        "edge_count": 10,
        "max_snap_m": 500.0,
    }


def test_nodes_as_points_filtered_by_bbox(api: httpx.Client) -> None:
    every = feature_collection(api.get("/network/nodes"), "Point")
    assert [f["properties"] for f in every] == [{"id": 100 + i, "access": True} for i in range(6)]
    assert [f["geometry"]["coordinates"] for f in every] == [[float(i), 0.0] for i in range(6)]
    inside = feature_collection(api.get("/network/nodes", params={"bbox": "0.5,-1,3,1"}), "Point")
    assert [f["properties"]["id"] for f in inside] == [101, 102, 103]  # the border is inside
    for f in inside:
        lon, lat = f["geometry"]["coordinates"]
        assert 0.5 <= lon <= 3 and -1 <= lat <= 1
    for box in ("10,-1,11,1", "0,0.5,5,1", "0,-1,5,-0.5"):  # beside it: east, north, south
        assert feature_collection(api.get("/network/nodes", params={"bbox": box}), "Point") == []


def test_edges_as_lines_with_an_end_in_the_bbox(api: httpx.Client) -> None:
    every = feature_collection(api.get("/network/edges"), "LineString")
    assert len(every) == 10
    assert {(f["properties"]["from"], f["properties"]["to"]) for f in every} == {
        (100 + a, 100 + b) for a in range(6) for b in range(6) if abs(a - b) == 1
    }
    first = next(f for f in every if f["properties"]["from"] == 100)
    assert first["geometry"]["coordinates"] == [[0.0, 0.0], [1.0, 0.0]]
    assert first["properties"]["length_m"] == 1000.0
    some = feature_collection(
        api.get("/network/edges", params={"bbox": "3.5,-1,5,1"}), "LineString"
    )
    assert {(f["properties"]["from"], f["properties"]["to"]) for f in some} == {
        (103, 104), (104, 103), (104, 105), (105, 104)
    }  # fmt: skip


def test_zones_as_multipoints_with_their_centroids(api: httpx.Client) -> None:
    zones = feature_collection(api.get("/zones"), "MultiPoint")
    assert [f["properties"] for f in zones] == [
        {"zone_id": 0, "centroid_node": 100, "centroid_lat": 0.0, "centroid_lon": 0.0,
         "node_count": 3},
        {"zone_id": 1, "centroid_node": 103, "centroid_lat": 0.0, "centroid_lon": 3.0,
         "node_count": 3},
    ]  # fmt: skip
    assert zones[1]["geometry"]["coordinates"] == [[3.0, 0.0], [4.0, 0.0], [5.0, 0.0]]


@pytest.mark.parametrize(
    ("bbox", "why"),
    [
        ("1,2,3", "expected 4 numbers min_lon,min_lat,max_lon,max_lat"),
        ("1,2,3,4,5", "expected 4 numbers"),
        ("a,0,1,1", "expected 4 numbers"),
        ("", "expected 4 numbers"),
        ("0,nan,1,1", "the numbers must be finite"),
        ("0,0,inf,1", "the numbers must be finite"),
        ("2,0,1,1", "min_lon < max_lon and min_lat < max_lat"),
        ("0,1,1,1", "min_lon < max_lon and min_lat < max_lat"),
    ],
)
def test_a_bad_bbox_is_refused(api: httpx.Client, bbox: str, why: str) -> None:
    for path in ("/network/nodes", "/network/edges"):
        detail = refused(api.get(path, params={"bbox": bbox}), 422)
        assert detail == f"bbox={bbox!r}: {why}" or detail.startswith(f"bbox={bbox!r}: {why}")
