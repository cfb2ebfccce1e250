"""Load the CATS Chicago regional network (TNTP format), clipped to the city limits.

Facts about this data that the loader relies on (measured on ChicagoRegional_net.tntp):
  - link_type 3 are zone connectors (all 3,558 of them touch a centroid node 1..1,790);
  - link_type 2 is freeway/expressway: 958 links between street nodes, capacity 2,000-12,000
    (median 6,000, against 810 for type 1), coded speeds mostly 62 and 72 mph, free-flow times
    that work out to 46-75 mph (median 75; type 1: median 35 mph);
  - link_type 1 is everything else: arterials and streets (coded 18-70 mph, nearly all 22-50) and
    the freeway ramps (short links coded 30 mph), so a node where a ramp meets a freeway is an
    access node;
  - the 92 street links with zero free-flow time are exactly the tolled links: toll plazas of
    0.04 mi and capacity 100,000, whose "speed" field mostly holds 0.2-2.9 (not a speed). In the
    city only the two Chicago Skyway plaza links (8239->8238, 8242->8243) remain.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import shape

from services.network.core import RoadNetwork
from services.network.tables import NetworkArrays, build_network, prune_to_largest_scc

METRES_PER_MILE = 1609.344
FREEWAY_LINK_TYPES = (2,)
# Zero free-flow time: time = length / speed, floored at MIN_LINK_TIME_S. The speed is the link's
# own when it is a plausible road speed, else ZERO_TIME_FALLBACK_MPH: the plazas' speed field
# (0.2 mph) would make a 64 m plaza take 12 minutes. The Skyway plazas get 5.8 s each.
MIN_LINK_TIME_S = 1.0
MIN_PLAUSIBLE_SPEED_MPH = 5.0
ZERO_TIME_FALLBACK_MPH = 25.0
# Much of the city limit runs along streets, and this network's nodes on them fall either side
# of the line: a strict clip keeps 2,081 nodes and 6,449 links. With 200 m, 2,167 / 6,768 are
# kept; 80 of those nodes lie outside the polygon, by 19 m (median) and at most 160 m.
BOUNDARY_BUFFER_M = 200.0
_FIELDS = (
    *("init_node", "term_node", "capacity", "length", "free_flow_time", "b", "power"),
    *("speed", "toll", "link_type"),
)
_INT_FIELDS = ("init_node", "term_node", "link_type")


@dataclass(eq=False)
class TntpLinks:
    """The link table of a TNTP network file (lengths in miles, times in minutes)."""

    first_thru_node: int
    init_node: np.ndarray  # int64
    term_node: np.ndarray  # int64
    length_mi: np.ndarray
    free_flow_min: np.ndarray
    speed_mph: np.ndarray
    toll: np.ndarray
    link_type: np.ndarray  # int64


def _parse_metadata(lines: list[str], path: Path) -> tuple[dict[str, str], int]:
    """Metadata tags and the index of the first line after <END OF METADATA>."""
    meta: dict[str, str] = {}
    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line or line.startswith("~"):
            continue
        if not line.startswith("<") or ">" not in line:
            raise ValueError(f"{path}:{i + 1}: expected a <TAG> metadata line, got {line[:60]!r}")
        tag, value = line[1:].split(">", 1)
        if tag.strip().upper() == "END OF METADATA":
            return meta, i + 1
        meta[tag.strip().upper()] = value.strip()
    raise ValueError(f"{path}: no <END OF METADATA> line")


def _int_tag(meta: dict[str, str], tag: str, path: Path) -> int:
    try:
        return int(meta[tag])
    except KeyError:
        raise ValueError(f"{path}: metadata has no <{tag}>") from None
    except ValueError:
        raise ValueError(f"{path}: <{tag}> is {meta[tag]!r}, not an integer") from None


def _parse_link(line: str, path: Path, lineno: int) -> tuple[float, ...]:
    fields = line.rstrip(";").split()
    if len(fields) < len(_FIELDS):
        raise ValueError(
            f"{path}:{lineno}: expected {len(_FIELDS)} link fields, got {len(fields)}: {line!r}"
        )
    values: list[float] = []
    for name, text in zip(_FIELDS, fields, strict=False):
        try:
            value = (
                float(int(text)) if name in ("init_node", "term_node", "link_type") else float(text)
            )
        except ValueError:
            raise ValueError(f"{path}:{lineno}: {name} is {text!r}, not a number") from None
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{path}:{lineno}: {name} is {text!r}, expected a finite value >= 0")
        values.append(value)
    return tuple(values)


def read_tntp_links(net_path: Path | str) -> TntpLinks:
    """Parse a TNTP `_net.tntp` file; a malformed line raises ValueError naming file and line."""
    path = Path(net_path)
    lines = path.read_text(encoding="utf-8").splitlines()
    meta, start = _parse_metadata(lines, path)
    first_thru = _int_tag(meta, "FIRST THRU NODE", path)
    rows = []
    for i in range(start, len(lines)):
        line = lines[i].strip()
        if line and not line.startswith("~"):
            rows.append(_parse_link(line, path, i + 1))
    if "NUMBER OF LINKS" in meta and _int_tag(meta, "NUMBER OF LINKS", path) != len(rows):
        raise ValueError(
            f"{path}: <NUMBER OF LINKS> is {meta['NUMBER OF LINKS']}, read {len(rows)}"
        )
    table = np.array(rows, dtype=np.float64).reshape(-1, len(_FIELDS))
    return TntpLinks(
        first_thru_node=first_thru,
        init_node=table[:, 0].astype(np.int64),
        term_node=table[:, 1].astype(np.int64),
        length_mi=table[:, 3],
        free_flow_min=table[:, 4],
        speed_mph=table[:, 7],
        toll=table[:, 8],
        link_type=table[:, 9].astype(np.int64),
    )


def read_node_csv(node_csv_path: Path | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(node, lon, lat) arrays from a `node,lon,lat` CSV; errors name the file and line."""
    path = Path(node_csv_path)
    lines = path.read_text(encoding="utf-8").splitlines()
    header = [h.strip().lower() for h in lines[0].split(",")] if lines else []
    try:
        cols = [header.index(name) for name in ("node", "lon", "lat")]
    except ValueError:
        raise ValueError(f"{path}:1: header must have node, lon, lat; got {lines[:1]}") from None
    nodes, lons, lats = [], [], []
    for i, raw in enumerate(lines[1:], start=2):
        if not raw.strip():
            continue
        fields = raw.split(",")
        try:
            node, lon, lat = int(fields[cols[0]]), float(fields[cols[1]]), float(fields[cols[2]])
        except (ValueError, IndexError):
            raise ValueError(f"{path}:{i}: expected node,lon,lat numbers, got {raw!r}") from None
        if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
            raise ValueError(f"{path}:{i}: lon/lat ({lon}, {lat}) is not a WGS84 position")
        nodes.append(node)
        lons.append(lon)
        lats.append(lat)
    node_arr = np.array(nodes, dtype=np.int64)
    uniq, counts = np.unique(node_arr, return_counts=True)
    if (counts > 1).any():
        raise ValueError(f"{path}: node {uniq[counts > 1][0]} appears more than once")
    return node_arr, np.array(lons, dtype=np.float64), np.array(lats, dtype=np.float64)


def read_boundary(geojson_path: Path | str) -> shapely.Geometry:
    """The union of the (multi)polygons of a GeoJSON file, in WGS84 lon/lat."""
    path = Path(geojson_path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        features = data["features"] if data.get("type") == "FeatureCollection" else [data]
        geoms = [shape(f["geometry"] if "geometry" in f else f) for f in features]
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise ValueError(f"{path}: not a GeoJSON polygon file ({exc})") from exc
    polygons = [g for g in geoms if g.geom_type in ("Polygon", "MultiPolygon")]
    if not polygons:
        raise ValueError(f"{path}: no Polygon or MultiPolygon geometry")
    return shapely.union_all(polygons)


def inside_boundary(
    lon: np.ndarray, lat: np.ndarray, boundary: shapely.Geometry, *, buffer_m: float
) -> np.ndarray:
    """Bool mask of the points inside `boundary` grown by `buffer_m` metres.

    The buffer is taken in a local equirectangular projection about the boundary's centre,
    accurate to well under 1 % across a city.
    """
    lon0, lat0 = boundary.centroid.x, boundary.centroid.y
    kx = math.cos(math.radians(lat0)) * 111_320.0
    ky = 110_574.0

    def to_local(xy: np.ndarray) -> np.ndarray:
        return np.column_stack(((xy[:, 0] - lon0) * kx, (xy[:, 1] - lat0) * ky))

    area = shapely.transform(boundary, to_local)
    if buffer_m:
        area = area.buffer(buffer_m)
    shapely.prepare(area)
    return shapely.contains_xy(area, (lon - lon0) * kx, (lat - lat0) * ky)


def link_time_s(links: TntpLinks) -> np.ndarray:
    """Free-flow time in seconds, with zero times clamped (see MIN_LINK_TIME_S)."""
    time_s = links.free_flow_min * 60.0
    speed_mph = np.where(
        links.speed_mph >= MIN_PLAUSIBLE_SPEED_MPH, links.speed_mph, ZERO_TIME_FALLBACK_MPH
    )
    clamped = np.maximum(MIN_LINK_TIME_S, links.length_mi / speed_mph * 3600.0)
    return np.where(time_s > 0, time_s, clamped)


def load_tntp_chicago(
    net_path: Path | str,
    node_csv_path: Path | str,
    boundary_geojson_path: Path | str,
    *,
    name: str = "chicago_tntp",
    boundary_buffer_m: float = BOUNDARY_BUFFER_M,
    freeway_link_types: tuple[int, ...] = FREEWAY_LINK_TYPES,
    use_cache: bool = True,
    routing: str = "auto",
) -> RoadNetwork:
    """The TNTP network without zones, clipped to the city, as its largest strongly connected part.

    Centroid nodes (below <FIRST THRU NODE>) and every link touching one are dropped; a node is
    kept when it lies inside the boundary (grown by `boundary_buffer_m`), a link when both its
    ends are kept. Access nodes: incident to at least one link that is neither a freeway
    (`freeway_link_types`) nor tolled (the Skyway toll plazas are type 1 but on the freeway).
    """
    net_path, node_csv_path = Path(net_path), Path(node_csv_path)
    boundary_geojson_path = Path(boundary_geojson_path)
    links = read_tntp_links(net_path)
    node_ids, lon, lat = read_node_csv(node_csv_path)
    order = np.argsort(node_ids)
    node_ids, lon, lat = node_ids[order], lon[order], lat[order]
    boundary = read_boundary(boundary_geojson_path)

    thru = (links.init_node >= links.first_thru_node) & (links.term_node >= links.first_thru_node)
    index = np.searchsorted(node_ids, np.concatenate([links.init_node, links.term_node]))
    index = np.minimum(index, node_ids.shape[0] - 1)
    missing = node_ids[index] != np.concatenate([links.init_node, links.term_node])
    if missing.any():
        i = int(np.flatnonzero(missing)[0]) % links.init_node.shape[0]
        raise ValueError(
            f"{node_csv_path}: no position for node of link {links.init_node[i]}->"
            f"{links.term_node[i]} in {net_path}"
        )
    m = links.init_node.shape[0]
    edge_from, edge_to = index[:m], index[m:]
    node_ok = inside_boundary(lon, lat, boundary, buffer_m=boundary_buffer_m)
    node_ok &= node_ids >= links.first_thru_node
    keep_link = thru & node_ok[edge_from] & node_ok[edge_to]
    ordinary = keep_link & ~np.isin(links.link_type, freeway_link_types) & (links.toll <= 0)
    access = np.zeros(node_ids.shape[0], dtype=bool)
    access[edge_from[ordinary]] = True
    access[edge_to[ordinary]] = True
    used = np.zeros(node_ids.shape[0], dtype=bool)
    used[edge_from[keep_link]] = True
    used[edge_to[keep_link]] = True

    arrays = NetworkArrays(
        external_ids=node_ids,
        lon=lon,
        lat=lat,
        edge_from=edge_from[keep_link],
        edge_to=edge_to[keep_link],
        edge_length_m=links.length_mi[keep_link] * METRES_PER_MILE,
        edge_time_s=link_time_s(links)[keep_link],
        access=access,
    )
    arrays = prune_to_largest_scc(arrays.subset(used), use_cache=use_cache)
    params = {
        "loader": "tntp_chicago",
        "boundary_buffer_m": boundary_buffer_m,
        "freeway_link_types": list(freeway_link_types),
    }
    return build_network(
        arrays,
        name=name,
        source_files=(net_path, node_csv_path, boundary_geojson_path),
        params=params,
        use_cache=use_cache,
        routing=routing,
    )
