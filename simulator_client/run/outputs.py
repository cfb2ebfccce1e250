"""The run-folder files a user opens: requests.parquet, vehicles.parquet, zones.geojson, run.json.

Computed from the event log and the scenario alone (as `kpis`), so an embedded run and a replay
through the services write the same tables. Node numbers are the network's external ids; every
node column `X` has `X_lat`, `X_lon` beside it (WGS84). `docs/OUTPUTS.md` lists the columns.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import json
import os
import platform
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import shapely
from shapely.geometry import mapping

from simulator_client.run.kpis import state_intervals
from simulator_client.world.events import (
    Assigned,
    DroppedOff,
    Event,
    Moved,
    PickedUp,
    Reassigned,
    Rejected,
    RequestReceived,
    VehicleState,
)

VERSIONED = ("ridepool", "numpy", "pandas", "pyarrow", "scipy", "ortools", "shapely", "fastapi")


def _external(network: Any, nodes: Sequence[int] | np.ndarray) -> np.ndarray:
    return np.asarray(network.external_ids, dtype=np.int64)[np.asarray(nodes, dtype=np.int64)]


def _coords(frame: dict[str, Any], name: str, network: Any, nodes: Sequence[int]) -> None:
    """Columns `name` (external id), `name_lat`, `name_lon` of dense `nodes`."""
    index = np.asarray(nodes, dtype=np.int64)
    frame[name] = _external(network, index)
    frame[f"{name}_lat"] = np.asarray(network.lat, dtype=np.float64)[index]
    frame[f"{name}_lon"] = np.asarray(network.lon, dtype=np.float64)[index]


def requests_table(events: Sequence[Event], network: Any) -> pd.DataFrame:
    """One row per request: times, status, wait, ride time, detour, vehicle, places."""
    received = [e for e in events if type(e) is RequestReceived]
    rejected = {e.request_id for e in events if type(e) is Rejected}
    picked = {e.request_id: e for e in events if type(e) is PickedUp}
    dropped = {e.request_id: e for e in events if type(e) is DroppedOff}
    first_assigned: dict[int, float] = {}
    vehicle: dict[int, int] = {}
    for e in events:
        if type(e) is Assigned or type(e) is Reassigned:
            first_assigned.setdefault(e.request_id, e.time_s)
            vehicle[e.request_id] = e.vehicle_id
    nan = float("nan")
    rows: dict[str, Any] = {"request_id": [r.request_id for r in received]}
    rows["request_time_s"] = [r.time_s for r in received]
    rows["status"] = [
        "served"
        if r.request_id in dropped
        else "rejected"
        if r.request_id in rejected
        else "unfinished"
        for r in received
    ]
    ids = rows["request_id"]
    rows["vehicle_id"] = pd.array(
        [picked[i].vehicle_id if i in picked else vehicle.get(i) for i in ids], dtype="Int64"
    )
    rows["assigned_s"] = [first_assigned.get(i, nan) for i in ids]
    rows["pickup_s"] = [picked[i].time_s if i in picked else nan for i in ids]
    rows["dropoff_s"] = [dropped[i].time_s if i in dropped else nan for i in ids]
    rows["wait_s"] = np.array(rows["pickup_s"]) - np.array(rows["request_time_s"])
    ride = [
        dropped[i].arrive_s - picked[i].depart_s if i in dropped and i in picked else nan
        for i in ids
    ]
    rows["ride_time_s"] = ride
    rows["direct_time_s"] = [r.direct_time_s for r in received]
    rows["direct_distance_m"] = [r.direct_distance_m for r in received]
    direct = np.array(rows["direct_time_s"], dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rows["rel_detour"] = np.where(direct > 0, np.array(ride) / direct - 1.0, nan)
    rows["latest_pickup_s"] = [r.latest_pickup_s for r in received]
    rows["max_ride_time_s"] = [r.max_ride_time_s for r in received]
    _coords(rows, "origin", network, [r.origin for r in received])
    _coords(rows, "destination", network, [r.destination for r in received])
    return pd.DataFrame(rows)


def vehicles_table(events: Sequence[Event], network: Any, *, final_s: float) -> pd.DataFrame:
    """One row per vehicle: km by kind, passenger km, occupancy, VRH, idle hours, drop-offs."""
    first = {}
    for e in events:
        if type(e) is VehicleState and e.vehicle_id not in first:
            first[e.vehicle_id] = e
    ids = sorted(first)
    pos = {v: k for k, v in enumerate(ids)}
    km = {leg: np.zeros(len(ids)) for leg in ("empty", "occupied", "repositioning")}
    pkm = np.zeros(len(ids))
    for e in events:
        if type(e) is Moved:
            km[e.leg][pos[e.vehicle_id]] += e.distance_m / 1000.0
            pkm[pos[e.vehicle_id]] += e.onboard * e.distance_m / 1000.0
    occupied_h, idle_h = np.zeros(len(ids)), np.zeros(len(ids))
    for iv in state_intervals(events, final_s=final_s):
        hours = (iv.end_s - iv.start_s) / 3600.0
        if iv.onboard > 0:
            occupied_h[pos[iv.vehicle_id]] += hours
        elif iv.state == "idle":
            idle_h[pos[iv.vehicle_id]] += hours
    drops = np.zeros(len(ids), dtype=np.int64)
    for e in events:
        if type(e) is DroppedOff:
            drops[pos[e.vehicle_id]] += 1
    total = km["empty"] + km["occupied"] + km["repositioning"]
    rows: dict[str, Any] = {"vehicle_id": np.array(ids, dtype=np.int64)}
    _coords(rows, "start_node", network, [first[v].node for v in ids])
    rows.update(
        {
            "km": total,
            "km_empty": km["empty"],
            "km_occupied": km["occupied"],
            "km_repositioning": km["repositioning"],
            "passenger_km": pkm,
            "mean_occupancy": np.divide(pkm, total, out=np.full(len(ids), np.nan), where=total > 0),
            "vrh_h": occupied_h,
            "idle_h": idle_h,
            "dropoffs": drops,
        }
    )
    return pd.DataFrame(rows)


def zones_geojson(zones: pd.DataFrame, zoning: Any, network: Any) -> dict[str, Any]:
    """A FeatureCollection of the zones (convex hull of their nodes) with `zones.csv`'s counts."""
    zone_of = np.asarray(zoning.zone_of_node)
    centroids = np.asarray(zoning.centroids, dtype=np.int64)
    lon, lat = np.asarray(network.lon, dtype=float), np.asarray(network.lat, dtype=float)
    by_zone = zones.set_index("zone")
    features = []
    for z in range(len(centroids)):
        nodes = np.flatnonzero(zone_of == z)
        hull = shapely.MultiPoint(np.column_stack([lon[nodes], lat[nodes]])).convex_hull
        c = int(centroids[z])
        row = by_zone.loc[z] if z in by_zone.index else None
        properties = {
            "zone_id": z,
            "centroid_node": int(network.external_ids[c]),
            "centroid_lat": float(lat[c]),
            "centroid_lon": float(lon[c]),
            "node_count": int(nodes.size),
        }
        for name in ("requests", "served", "unserved", "idle_vehicle_s"):
            value = 0 if row is None else row[name]
            properties[name] = float(value) if name.endswith("_s") else int(value)
        features.append({"type": "Feature", "geometry": mapping(hull), "properties": properties})
    return {"type": "FeatureCollection", "features": features}


def _git_commit(folder: Path) -> tuple[str | None, bool | None]:
    """(commit, uncommitted changes?) of the source checkout, (None, None) if it is none."""
    try:
        head = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None, None
    return head or None, bool(status.strip())


def run_record(
    *, command: str, argv: Sequence[str], arguments: Mapping[str, Any], wall_s: float
) -> dict[str, Any]:
    """run.json: how the run was made (command line, arguments, versions, commit, wall time);
    `ignored_options`: the scenario options given that its scenario does not read (warned about
    when the run started), so that the record does not pass them off as used."""
    from services.cli_options import ignored_scenario_options

    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    commit, dirty = _git_commit(Path(__file__).resolve().parents[1])
    given = argparse.Namespace(**arguments)
    ignored = ignored_scenario_options(given) if hasattr(given, "scenario") else []
    return {
        "command": command,
        "argv": list(argv),
        "cwd": os.getcwd(),
        "arguments": {k: _plain(v) for k, v in sorted(arguments.items()) if k != "func"},
        "ignored_options": ignored,
        "versions": versions,
        "git_commit": commit,
        "git_dirty": dirty,
        "finished_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "wall_s": round(float(wall_s), 3),
    }


def _plain(value: Any) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return str(value)


def write_user_files(
    events: Sequence[Event],
    *,
    scenario: Any,
    zones: pd.DataFrame,
    final_s: float,
    out_dir: Path,
) -> list[Path]:
    """requests.parquet, vehicles.parquet and zones.geojson into `out_dir`."""
    network = scenario.network
    paths = [out_dir / "requests.parquet", out_dir / "vehicles.parquet", out_dir / "zones.geojson"]
    requests_table(events, network).to_parquet(paths[0], index=False)
    vehicles_table(events, network, final_s=final_s).to_parquet(paths[1], index=False)
    geo = zones_geojson(zones, scenario.zoning, network)
    paths[2].write_text(json.dumps(geo, separators=(",", ":")) + "\n")
    return paths
