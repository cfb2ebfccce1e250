"""Chicago geography: census tracts, community areas, city limits, and the access nodes in each.

Polygons come as GeoJSON in WGS84 (`data/chicago/`). A `PolygonLayer` keeps them sorted by
their integer key (tract GEOID `geoid10`, community-area number `area_numbe`); `polygon_nodes`
finds, for given node coordinates, the access nodes inside each polygon (boundary included, so a
node on a shared boundary street belongs to both sides) and the nearest access node to every
polygon. Distances for "nearest" use a local equirectangular projection (metres up to a constant),
which is exact enough at city scale.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from services.data_paths import chicago_dir

TRACTS_FILE = "census_tracts_2010.geojson"
AREAS_FILE = "community_areas.geojson"
CITY_FILE = "city_boundary.geojson"


class GeoDataError(ValueError):
    """A geography file is missing a property or holds a bad key."""


@dataclass(frozen=True, eq=False)
class PolygonLayer:
    """Polygons keyed by a unique int, sorted by key."""

    keys: np.ndarray  # int64 (k,), ascending
    geometries: np.ndarray  # object (k,) shapely (Multi)Polygons
    names: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.keys.shape[0])

    def index_of(self, keys: np.ndarray) -> np.ndarray:
        """Position of each key in the layer (int64), -1 where the key is not in it."""
        keys = np.asarray(keys, dtype=np.int64)
        if len(self) == 0:
            return np.full(keys.shape, -1, dtype=np.int64)
        pos = np.searchsorted(self.keys, keys).clip(0, len(self) - 1)
        return np.where(self.keys[pos] == keys, pos, -1).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Geography:
    """Tracts (with their community area), community areas and the city boundary."""

    tracts: PolygonLayer
    tract_area: np.ndarray  # int64 (len(tracts),): community-area number of each tract
    areas: PolygonLayer
    city: BaseGeometry

    def inside_city(self, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        return inside_city(lon, lat, city=self.city)


@dataclass(frozen=True, eq=False)
class PolygonNodes:
    """Access nodes inside each polygon of a layer: `nodes[offsets[i]:offsets[i + 1]]`."""

    offsets: np.ndarray  # int64 (k + 1,)
    nodes: np.ndarray  # int32, ascending within each polygon
    nearest: np.ndarray  # int32 (k,): the first node inside, else the nearest access node

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)

    def of(self, index: int) -> np.ndarray:
        return self.nodes[self.offsets[index] : self.offsets[index + 1]]


def _features(path: Path) -> list[dict]:
    with open(path, encoding="utf-8") as fh:
        collection = json.load(fh)
    features = collection.get("features") if isinstance(collection, dict) else None
    if not features:
        raise GeoDataError(f"{path}: no GeoJSON features")
    return features


def _int_property(path: Path, feature: dict, name: str) -> int:
    value = (feature.get("properties") or {}).get(name)
    try:
        number = float(str(value))
    except ValueError:
        raise GeoDataError(f"{path}: property {name!r} = {value!r} is not a number") from None
    if not number.is_integer():
        raise GeoDataError(f"{path}: property {name!r} = {value!r} is not an integer")
    return int(number)


def load_layer(
    path: Path, *, key: str, name: str | None = None, extra: str | None = None
) -> tuple[PolygonLayer, np.ndarray]:
    """Polygons of a GeoJSON file keyed by integer property `key`; also property `extra` (int)."""
    path = Path(path)
    features = _features(path)
    keys = np.array([_int_property(path, f, key) for f in features], dtype=np.int64)
    if len(np.unique(keys)) != len(keys):
        raise GeoDataError(f"{path}: property {key!r} is not unique")
    geoms = shapely.from_geojson([json.dumps(f["geometry"]) for f in features])
    names = [str((f.get("properties") or {}).get(name, "")) for f in features] if name else []
    values = (
        np.array([_int_property(path, f, extra) for f in features], dtype=np.int64)
        if extra
        else np.zeros(len(keys), dtype=np.int64)
    )
    order = np.argsort(keys, kind="stable")
    shapely.prepare(geoms)
    layer = PolygonLayer(
        keys=keys[order],
        geometries=geoms[order],
        names=tuple(names[i] for i in order) if names else (),
    )
    return layer, values[order]


def load_city_boundary(path: Path) -> BaseGeometry:
    """The union of all polygons in the file (Chicago's limits are one MultiPolygon)."""
    path = Path(path)
    geoms = shapely.from_geojson([json.dumps(f["geometry"]) for f in _features(path)])
    city = shapely.union_all(geoms)
    shapely.prepare(city)
    return city


def load_geography(folder: Path | None = None) -> Geography:
    """Tracts (`geoid10`, `commarea_n`), community areas (`area_numbe`) and city limits, from
    `folder` (default: the data folder's `chicago/`, `services.data_paths`)."""
    folder = chicago_dir() if folder is None else Path(folder)
    tracts, tract_area = load_layer(folder / TRACTS_FILE, key="geoid10", extra="commarea_n")
    areas, _ = load_layer(folder / AREAS_FILE, key="area_numbe", name="community")
    return Geography(
        tracts=tracts,
        tract_area=tract_area,
        areas=areas,
        city=load_city_boundary(folder / CITY_FILE),
    )


def default_geography(folder: Path | None = None) -> Geography:
    """`load_geography` loaded once per folder (the files are read-only data)."""
    return _cached_geography(chicago_dir() if folder is None else Path(folder))


@lru_cache(maxsize=4)
def _cached_geography(folder: Path) -> Geography:
    return load_geography(folder)


def _default_city() -> BaseGeometry:
    return _cached_city(chicago_dir() / CITY_FILE)


@lru_cache(maxsize=2)
def _cached_city(path: Path) -> BaseGeometry:
    return load_city_boundary(path)


def inside_city(
    lon: np.ndarray, lat: np.ndarray, *, city: BaseGeometry | None = None
) -> np.ndarray:
    """Bool mask of the points strictly inside the city limits (default: Chicago's)."""
    boundary = _default_city() if city is None else city
    return np.asarray(shapely.contains_xy(boundary, np.asarray(lon), np.asarray(lat)), dtype=bool)


def _projection(lat: np.ndarray):
    scale = float(np.cos(np.radians(np.mean(lat)))) if len(lat) else 1.0

    def project(coords: np.ndarray) -> np.ndarray:
        return coords * np.array([scale, 1.0])

    return project


def polygon_nodes(
    layer: PolygonLayer, lon: np.ndarray, lat: np.ndarray, access: np.ndarray
) -> PolygonNodes:
    """The access nodes inside each polygon of `layer`, and the nearest one to each polygon.

    Ties for "nearest" go to the smallest node index, so the result is deterministic.
    """
    lon = np.asarray(lon, dtype=np.float64)
    lat = np.asarray(lat, dtype=np.float64)
    access_idx = np.flatnonzero(np.asarray(access, dtype=bool)).astype(np.int32)
    if access_idx.size == 0:
        raise ValueError("the network has no access nodes to place trips on")
    k = len(layer)
    points = shapely.points(lon[access_idx], lat[access_idx])
    tree = shapely.STRtree(layer.geometries)
    point_pos, poly_pos = tree.query(points, predicate="intersects")
    nodes = access_idx[point_pos]
    order = np.lexsort((nodes, poly_pos))
    poly_sorted, nodes = poly_pos[order], nodes[order]
    offsets = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(np.bincount(poly_sorted, minlength=k), out=offsets[1:])

    nearest = np.full(k, -1, dtype=np.int32)
    filled = offsets[1:] > offsets[:-1]
    nearest[filled] = nodes[offsets[:-1][filled]]
    empty = np.flatnonzero(~filled)
    if empty.size:
        project = _projection(lat[access_idx])
        point_tree = shapely.STRtree(shapely.transform(points, project))
        polys = shapely.transform(layer.geometries[empty], project)
        poly_hit, point_hit = point_tree.query_nearest(polys, all_matches=True)
        candidates = access_idx[point_hit]
        best = np.lexsort((candidates, poly_hit))
        poly_hit, candidates = poly_hit[best], candidates[best]
        first = np.r_[True, poly_hit[1:] != poly_hit[:-1]]
        nearest[empty[poly_hit[first]]] = candidates[first]
    return PolygonNodes(offsets=offsets, nodes=nodes.astype(np.int32), nearest=nearest)
