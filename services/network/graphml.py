"""Load an OSM street graph saved by osmnx (`ox.save_graphml`) as a RoadNetwork.

osmnx writes every attribute as a string, lists as their Python repr ("['primary', 'trunk']").
Nodes: `x` (lon), `y` (lat). Edges: `length` (m); the time is `travel_time` (s) if present, else
`length / speed_kph`, else from `maxspeed` (the mean of a list, as osmnx does, "mph" converted),
else `default_speed_kph`. Parallel edges of the MultiDiGraph: the fastest is kept.
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import ParseError

import numpy as np

from services.network.core import RoadNetwork
from services.network.tables import NetworkArrays, build_network, prune_to_largest_scc

DEFAULT_SPEED_KPH = 30.0
NON_ACCESS_HIGHWAYS = frozenset({"motorway", "motorway_link", "trunk", "trunk_link"})
_KPH_PER_MPH = 1.609344
_SPEED = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(mph|km/h|kmh|kph)?\s*$", re.IGNORECASE)


def _as_list(value: Any) -> list[str]:
    """A tag value as a list of strings (osmnx stores lists as their repr)."""
    if isinstance(value, list | tuple):
        return [str(v) for v in value]
    text = str(value).strip()
    if text.startswith("["):
        try:
            parsed = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            parsed = text.strip("[]").replace("'", "").split(",")
        if isinstance(parsed, list | tuple):
            return [str(v).strip() for v in parsed]
    return [part.strip() for part in text.split(";")]


def parse_maxspeed_kph(value: Any) -> float | None:
    """km/h from an OSM maxspeed value ("50", "30 mph", "['40', '50']"); None if none is numeric."""
    speeds = []
    for part in _as_list(value):
        match = _SPEED.match(part)
        if match:
            kph = float(match.group(1))
            if (match.group(2) or "").lower() == "mph":
                kph *= _KPH_PER_MPH
            if kph > 0:
                speeds.append(kph)
    return sum(speeds) / len(speeds) if speeds else None


def _number(data: Mapping[str, Any], key: str, where: str, *, signed: bool = False) -> float | None:
    """The attribute as a float (None when absent or empty); ValueError names it if malformed."""
    if key not in data or data[key] in (None, ""):
        return None
    try:
        value = float(data[key])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {key} is {data[key]!r}, not a number") from None
    if not math.isfinite(value) or (value < 0 and not signed):
        kind = "a finite number" if signed else "a finite value >= 0"
        raise ValueError(f"{where}: {key} is {data[key]!r}, expected {kind}")
    return value


def edge_time_s(data: Mapping[str, Any], length_m: float, where: str, default_kph: float) -> float:
    """Free-flow time of one edge from its osmnx attributes (see the module docstring)."""
    travel_time = _number(data, "travel_time", where)
    if travel_time is not None:
        return travel_time
    speed_kph = _number(data, "speed_kph", where)
    if not speed_kph and "maxspeed" in data:
        speed_kph = parse_maxspeed_kph(data["maxspeed"])
    return length_m / ((speed_kph or default_kph) / 3.6)


def _node_index(graph: Any, path: Path) -> tuple[dict[Any, int], NetworkArrays]:
    """Dense index of each graph node, sorted by OSM id, and the node arrays (no edges yet)."""
    ids, lons, lats = [], [], []
    for node, data in graph.nodes(data=True):
        where = f"{path}: node {node}"
        try:
            ids.append(int(node))
        except (TypeError, ValueError):
            raise ValueError(f"{where}: the node id is not an integer") from None
        lon = _number(data, "x", where, signed=True)
        lat = _number(data, "y", where, signed=True)
        if lon is None or lat is None:
            raise ValueError(f"{where}: needs x (lon) and y (lat) attributes")
        lons.append(lon)
        lats.append(lat)
    order = np.argsort(np.array(ids, dtype=np.int64), kind="stable")
    nodes = list(graph.nodes)
    index = {nodes[i]: rank for rank, i in enumerate(order)}
    empty = np.zeros(0)
    arrays = NetworkArrays(
        external_ids=np.array(ids, dtype=np.int64)[order],
        lon=np.array(lons)[order],
        lat=np.array(lats)[order],
        edge_from=empty,
        edge_to=empty,
        edge_length_m=empty,
        edge_time_s=empty,
        access=np.ones(len(ids), dtype=bool),
    )
    return index, arrays


def load_graphml(
    path: Path | str,
    *,
    name: str | None = None,
    default_speed_kph: float = DEFAULT_SPEED_KPH,
    largest_scc: bool = True,
    use_cache: bool = True,
    routing: str = "auto",
) -> RoadNetwork:
    """A RoadNetwork from an osmnx GraphML file (restricted to its largest strongly connected part).

    Access nodes: all nodes; but when the edges carry `highway` tags, a node touching only
    motorway/trunk (and their _link) edges is not one. An undirected graph counts both ways.
    """
    import networkx as nx  # only GraphML users pay for importing networkx

    path = Path(path)
    try:
        graph = nx.read_graphml(path, force_multigraph=True)
    except (ParseError, nx.NetworkXError, OSError) as exc:
        raise ValueError(f"{path}: cannot read GraphML ({exc})") from exc
    index, nodes = _node_index(graph, path)
    rows: list[tuple[int, int, float, float, bool]] = []
    tagged = False
    for u, v, key, data in graph.edges(keys=True, data=True):
        where = f"{path}: edge {u}->{v} (key {key})"
        length_m = _number(data, "length", where)
        if length_m is None:
            raise ValueError(f"{where}: has no length")
        time_s = edge_time_s(data, length_m, where, default_speed_kph)
        highways = set(_as_list(data["highway"])) if "highway" in data else set()
        tagged |= bool(highways)
        ordinary = not highways or not highways <= NON_ACCESS_HIGHWAYS
        rows.append((index[u], index[v], length_m, time_s, ordinary))
        if not graph.is_directed():
            rows.append((index[v], index[u], length_m, time_s, ordinary))
    table = np.array([r[:4] for r in rows], dtype=np.float64).reshape(-1, 4)
    edge_from, edge_to = table[:, 0].astype(np.int32), table[:, 1].astype(np.int32)
    access = nodes.access
    if tagged:
        ordinary_edges = np.array([r[4] for r in rows], dtype=bool)
        access = np.zeros(nodes.node_count, dtype=bool)
        access[edge_from[ordinary_edges]] = True
        access[edge_to[ordinary_edges]] = True
    arrays = NetworkArrays(
        external_ids=nodes.external_ids,
        lon=nodes.lon,
        lat=nodes.lat,
        edge_from=edge_from,
        edge_to=edge_to,
        edge_length_m=table[:, 2],
        edge_time_s=table[:, 3],
        access=access,
    )
    if largest_scc:
        arrays = prune_to_largest_scc(arrays, use_cache=use_cache)
    params = {"loader": "graphml", "default_speed_kph": default_speed_kph, "scc": largest_scc}
    return build_network(
        arrays,
        name=name or path.stem,
        source_files=(path,),
        params=params,
        use_cache=use_cache,
        routing=routing,
    )
