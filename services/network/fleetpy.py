"""Load a FleetPy network folder (`nodes.csv`, `edges.csv`, `crs.info`) as a RoadNetwork.

`nodes.csv`: node_index,is_stop_only,pos_x,pos_y; `edges.csv`: from_node,to_node,distance (m),
travel_time (s) (other columns ignored). Positions are in the CRS that `crs.info` names:
EPSG:326zz / 327zz (WGS84 UTM zone zz, north / south) are converted to lon/lat here, EPSG:4326 is
taken as is; without `crs.info` the projected x/y are kept in `lon`/`lat`.

`is_stop_only` follows FleetPy's router (`Router.dijkstraStepForwards`): such a node is never
expanded unless it is the start, so routes may start or end there but never pass through. The
tables honour this (see `services.network.tables`). External ids are FleetPy's node_index, so a
demand file's start/end map through `RoadNetwork.node_of_external`. Every node is an access node.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from services.network.core import RoadNetwork
from services.network.tables import NetworkArrays, build_network, prune_to_largest_scc

_WGS84_A = 6_378_137.0
_WGS84_F = 1 / 298.257223563
_UTM_K0 = 0.9996
_UTM_FALSE_EASTING = 500_000.0
_UTM_FALSE_NORTHING_SOUTH = 10_000_000.0
_TRUE = {"true", "1", "yes"}
_FALSE = {"false", "0", "no"}


def utm_to_lonlat(
    easting_m: np.ndarray, northing_m: np.ndarray, *, zone: int, northern: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 (lon, lat) in degrees of UTM coordinates, by Krüger's series to third order in n.

    Accurate to a few millimetres within a zone (Karney 2011, "Transverse Mercator with an
    accuracy of a few nanometers", eqs. 11-15, truncated).
    """
    if not 1 <= zone <= 60:
        raise ValueError(f"UTM zone {zone} is not in 1..60")
    n = _WGS84_F / (2 - _WGS84_F)
    big_a = _WGS84_A / (1 + n) * (1 + n**2 / 4 + n**4 / 64)
    beta = (n / 2 - 2 * n**2 / 3 + 37 * n**3 / 96, n**2 / 48 + n**3 / 15, 17 * n**3 / 480)
    delta = (2 * n - 2 * n**2 / 3 - 2 * n**3, 7 * n**2 / 3 - 8 * n**3 / 5, 56 * n**3 / 15)
    north0 = 0.0 if northern else _UTM_FALSE_NORTHING_SOUTH
    xi = (np.asarray(northing_m, dtype=np.float64) - north0) / (_UTM_K0 * big_a)
    eta = (np.asarray(easting_m, dtype=np.float64) - _UTM_FALSE_EASTING) / (_UTM_K0 * big_a)
    xi_p, eta_p = xi.copy(), eta.copy()
    for j, b in enumerate(beta, start=1):
        xi_p -= b * np.sin(2 * j * xi) * np.cosh(2 * j * eta)
        eta_p -= b * np.cos(2 * j * xi) * np.sinh(2 * j * eta)
    chi = np.arcsin(np.sin(xi_p) / np.cosh(eta_p))
    lat = chi.copy()
    for j, d in enumerate(delta, start=1):
        lat += d * np.sin(2 * j * chi)
    lon0 = math.radians(zone * 6 - 183)
    lon = lon0 + np.arctan2(np.sinh(eta_p), np.cos(xi_p))
    return np.degrees(lon), np.degrees(lat)


def read_crs(folder: Path) -> int | None:
    """EPSG code named by `crs.info` (e.g. "EPSG:32632"), None when the file is absent."""
    path = folder / "crs.info"
    if not path.exists():
        return None
    text = path.read_text(encoding="utf-8").strip()
    match = re.fullmatch(r"(?:epsg:)?(\d+)", text, flags=re.IGNORECASE)
    if not match:
        raise ValueError(f"{path}: expected 'EPSG:<code>', got {text[:40]!r}")
    return int(match.group(1))


def _to_lonlat(
    x: np.ndarray, y: np.ndarray, epsg: int | None, folder: Path
) -> tuple[np.ndarray, np.ndarray]:
    if epsg is None or epsg == 4326:
        return x, y
    if 32601 <= epsg <= 32660:
        return utm_to_lonlat(x, y, zone=epsg - 32600, northern=True)
    if 32701 <= epsg <= 32760:
        return utm_to_lonlat(x, y, zone=epsg - 32700, northern=False)
    raise ValueError(f"{folder / 'crs.info'}: EPSG:{epsg} is not supported (WGS84 UTM or 4326)")


def _rows(path: Path, columns: tuple[str, ...]) -> Iterator[tuple[int, list[str]]]:
    """(line number, values of `columns`) for each data row of a CSV file."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        missing = [c for c in columns if c not in header]
        if missing:
            raise ValueError(f"{path}:1: missing column(s) {missing}; header is {header}")
        cols = [header.index(c) for c in columns]
        for row in reader:
            if not any(field.strip() for field in row):
                continue
            if len(row) < len(header):
                raise ValueError(f"{path}:{reader.line_num}: expected {len(header)} fields: {row}")
            yield reader.line_num, [row[c].strip() for c in cols]


def _read_nodes(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    ids, stop_only, xs, ys = [], [], [], []
    for line, (index, stop, x, y) in _rows(path, ("node_index", "is_stop_only", "pos_x", "pos_y")):
        try:
            ids.append(int(index))
            xs.append(float(x))
            ys.append(float(y))
        except ValueError:
            msg = f"node_index/pos_x/pos_y are not numbers: {index!r}, {x!r}, {y!r}"
            raise ValueError(f"{path}:{line}: {msg}") from None
        if not (math.isfinite(xs[-1]) and math.isfinite(ys[-1])):
            raise ValueError(f"{path}:{line}: position ({x}, {y}) is not finite")
        if stop.lower() not in _TRUE | _FALSE:
            raise ValueError(f"{path}:{line}: is_stop_only is {stop!r}, expected True or False")
        stop_only.append(stop.lower() in _TRUE)
    node_ids = np.array(ids, dtype=np.int64)
    uniq, counts = np.unique(node_ids, return_counts=True)
    if (counts > 1).any():
        raise ValueError(f"{path}: node_index {uniq[counts > 1][0]} appears more than once")
    return node_ids, np.array(stop_only, dtype=bool), np.array(xs), np.array(ys)


def stop_only_ids(folder: str | Path) -> np.ndarray:
    """The node_index of every stop-only node of a FleetPy network folder, ascending."""
    node_ids, stop_only, _xs, _ys = _read_nodes(Path(folder) / "nodes.csv")
    return np.sort(node_ids[stop_only])


def _read_edges(path: Path, index_of: dict[int, int]) -> np.ndarray:
    """(m, 4) float array: dense from, dense to, distance m, travel time s."""
    rows = []
    for line, fields in _rows(path, ("from_node", "to_node", "distance", "travel_time")):
        try:
            a, b, dist, time = int(fields[0]), int(fields[1]), float(fields[2]), float(fields[3])
        except ValueError:
            msg = f"expected integer from/to and numeric distance/travel_time, got {fields}"
            raise ValueError(f"{path}:{line}: {msg}") from None
        for node in (a, b):
            if node not in index_of:
                raise ValueError(f"{path}:{line}: node {node} is not in nodes.csv")
        if not (math.isfinite(dist) and math.isfinite(time) and dist >= 0 and time >= 0):
            raise ValueError(f"{path}:{line}: distance {dist} / travel_time {time} not >= 0")
        rows.append((index_of[a], index_of[b], dist, time))
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def _default_name(folder: Path) -> str:
    folder = folder.resolve()
    return folder.parent.name if folder.name == "network" else folder.name


def load_fleetpy_network(
    folder: Path | str,
    *,
    name: str | None = None,
    largest_scc: bool = True,
    use_cache: bool = True,
    routing: str = "auto",
) -> RoadNetwork:
    """A RoadNetwork from a FleetPy network folder (largest strongly connected part by default).

    Strong connectivity counts only routes that do not pass through stop-only nodes; a stop-only
    node is kept when it can be reached from and can reach that part.
    """
    folder = Path(folder)
    node_ids, stop_only, xs, ys = _read_nodes(folder / "nodes.csv")
    order = np.argsort(node_ids)
    node_ids, stop_only, xs, ys = node_ids[order], stop_only[order], xs[order], ys[order]
    epsg = read_crs(folder)
    lon, lat = _to_lonlat(xs, ys, epsg, folder)
    index_of = {int(x): i for i, x in enumerate(node_ids)}
    edges = _read_edges(folder / "edges.csv", index_of)
    arrays = NetworkArrays(
        external_ids=node_ids,
        lon=lon,
        lat=lat,
        edge_from=edges[:, 0].astype(np.int32),
        edge_to=edges[:, 1].astype(np.int32),
        edge_length_m=edges[:, 2],
        edge_time_s=edges[:, 3],
        access=np.ones(node_ids.shape[0], dtype=bool),
        stop_only=stop_only,
    )
    if largest_scc:
        arrays = prune_to_largest_scc(arrays, use_cache=use_cache)
    sources = [folder / "nodes.csv", folder / "edges.csv"]
    sources += [folder / "crs.info"] if epsg is not None else []
    network = build_network(
        arrays,
        name=name or _default_name(folder),
        source_files=sources,
        params={"loader": "fleetpy", "scc": largest_scc},
        use_cache=use_cache,
        routing=routing,
    )
    network.geographic = epsg is not None  # without crs.info, lon/lat hold projected x/y
    return network
