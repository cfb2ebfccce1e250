"""The fake geography and network of the trips tests, and CSV writing helpers.

The fake world (lon/lat in degrees near 0, 0):

    y=2 +-----------+                      area 3 = [0,2]x[1,2], no access node;
        |  7   | 301|                      tract 301 = [1,2]x[1,2]
    y=1 +------+----+-----------+
        |  1   |  3 |     | 6   |          area 1 = [0,2]x[0,1]: tract 101 = [0,1]x[0,1],
        |  0   +----+  4  |     |            tract 102 = [1,2]x[0,0.5] (node 2 is no access node)
        | 101  | 2  | 201 | 5 202|          area 2 = [2,4]x[0,1]: tracts 201, 202
    y=0 +------+----+-----+-----+
        x=0    1    2     3     4
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import shapely

from services.geo import Geography, PolygonLayer
from services.network.core import RoadNetwork

DATA = Path(__file__).resolve().parents[1] / "data" / "chicago"
NODES = [
    (0.5, 0.5, True),  # 0: tract 101
    (0.5, 0.8, True),  # 1: tract 101
    (1.5, 0.25, False),  # 2: tract 102, no access
    (1.5, 0.75, True),  # 3: area 1, in no tract
    (2.5, 0.5, True),  # 4: tract 201, its only node
    (3.5, 0.3, True),  # 5: tract 202
    (3.5, 0.7, True),  # 6: tract 202
    (0.5, 1.5, False),  # 7: area 3, no access
]
TAXI_HEADER = [
    "TRIP_START_TIMESTAMP",
    "TRIP_SECONDS",
    "TRIP_MILES",
    "PICKUP_CENSUS_TRACT",
    "DROPOFF_CENSUS_TRACT",
    "PICKUP_COMMUNITY_AREA",
    "DROPOFF_COMMUNITY_AREA",
    "COMPANY",
]
TNC_HEADER = [
    "Trip Start Timestamp",
    "Trip Seconds",
    "Trip Miles",
    "Pickup Census Tract",
    "Dropoff Census Tract",
    "Pickup Community Area",
    "Dropoff Community Area",
    "split",
]


def layer(boxes: dict[int, tuple[float, float, float, float]]) -> PolygonLayer:
    keys = sorted(boxes)
    geoms = np.array([shapely.box(*boxes[k]) for k in keys], dtype=object)
    return PolygonLayer(keys=np.array(keys, dtype=np.int64), geometries=geoms)


def fake_geography() -> Geography:
    areas = {1: (0, 0, 2, 1), 2: (2, 0, 4, 1), 3: (0, 1, 2, 2)}
    tracts = {
        101: (0, 0, 1, 1),
        102: (1, 0, 2, 0.5),
        201: (2, 0, 3, 1),
        202: (3, 0, 4, 1),
        301: (1, 1, 2, 2),
    }
    return Geography(
        tracts=layer(tracts),
        tract_area=np.array([1, 1, 2, 2, 3], dtype=np.int64),
        areas=layer(areas),
        city=shapely.union_all([shapely.box(*b) for b in areas.values()]),
    )


def network(lon: np.ndarray, lat: np.ndarray, access: np.ndarray, name: str) -> RoadNetwork:
    n = len(lon)
    index = np.arange(n)
    raw = (10.0 * np.abs(index[:, None] - index[None, :])).astype(np.float32)
    empty = np.zeros(0, dtype=np.int32)
    return RoadNetwork(
        external_ids=np.arange(100, 100 + n, dtype=np.int64),
        lon=np.asarray(lon, dtype=np.float64),
        lat=np.asarray(lat, dtype=np.float64),
        edge_from=empty,
        edge_to=empty,
        edge_length_m=np.zeros(0),
        edge_time_s=np.zeros(0),
        raw_time_s=raw,
        distance_m=raw * 10.0,
        predecessor=np.full((n, n), -1, dtype=np.int32),
        access=np.asarray(access, dtype=bool),
        name=name,
    )


def fake_network() -> RoadNetwork:
    lon, lat, access = (np.array(col) for col in zip(*NODES, strict=True))
    return network(lon, lat, access, "test")


def write_csv(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def taxi_row(start="05/16/2022 4:45:00 PM", s="900", mi="3", pt="101", dt_="202", pa="1", da="2"):
    return [start, s, mi, pt, dt_, pa, da, "Flash Cab"]
