"""Zones from FleetPy's `node_zone_info.csv`, so both systems can run the same scenario."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from services.network.core import RoadNetwork
from services.zones import Zoning, centroid_times


def read_fleetpy_zones(path: str | Path, network: RoadNetwork) -> Zoning:
    """Zones from FleetPy's `node_zone_info.csv` (`node_index,zone_id,is_centroid`).

    `node_index` is a node's external id in `network` (rows of nodes the network does not have,
    e.g. outside its largest strongly connected part, are skipped); zone_id -1 (or a node
    missing from the file) means no zone. Zone ids become 0..Z-1 in ascending order, the file's
    ids kept in `labels`. A zone with no `is_centroid=1` row (or whose centroid was skipped) gets
    as centroid its node with the smallest maximum travel time to the zone's nodes (ties to the
    lowest node index); two centroids in one zone is an error.
    """
    path = Path(path)
    zone_of_ext: dict[int, int] = {}
    centroid_of: dict[int, int] = {}
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = {"node_index", "zone_id", "is_centroid"} - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path.name}: missing column(s) {sorted(missing)}")
        for line, row in enumerate(reader, start=2):
            try:
                node = network.node_of_external(_int_field(row, "node_index", path, line))
            except KeyError:
                # FleetPy lists every node of its raw network; the loader keeps only the largest
                # strongly connected part, so a node it dropped simply has no zone here.
                continue
            zone = _int_field(row, "zone_id", path, line)
            is_centroid = _flag_field(row, "is_centroid", path, line)
            if node in zone_of_ext:
                raise ValueError(f"{path.name} line {line}: node_index {row['node_index']} repeats")
            zone_of_ext[node] = zone
            if not is_centroid:
                continue
            if zone < 0:
                where = f"{path.name} line {line}"
                raise ValueError(
                    f"{where}: centroid {row['node_index']} has zone_id {zone} (no zone)"
                )
            if zone in centroid_of:
                raise ValueError(f"{path.name} line {line}: zone_id {zone} has a second centroid")
            centroid_of[zone] = node
    labels = np.array(sorted({z for z in zone_of_ext.values() if z >= 0}), dtype=np.int64)
    network.ensure_rows(np.array(sorted(centroid_of.values()), dtype=np.int64))
    dense = {int(label): z for z, label in enumerate(labels)}
    zone_of_node = np.full(network.node_count, -1, dtype=np.int32)
    for member, label in zone_of_ext.items():
        zone_of_node[member] = dense.get(label, -1)
    centroids = np.array(
        [
            centroid_of[int(label)]
            if int(label) in centroid_of
            else _minimax_node(network, np.flatnonzero(zone_of_node == z))
            for z, label in enumerate(labels)
        ],
        dtype=np.int32,
    )
    network.ensure_rows(centroids)
    return Zoning(
        centroids=centroids,
        zone_of_node=zone_of_node,
        centroid_time_s=centroid_times(network.time_s, centroids),
        access=network.access,
        labels=labels,
        solver="file",
        status="READ",
    )


def _int_field(row: dict[str, str], name: str, path: Path, line: int) -> int:
    try:
        return int(row[name])
    except (TypeError, ValueError):
        raise ValueError(
            f"{path.name} line {line}: {name} {row[name]!r} is not an integer"
        ) from None


def _flag_field(row: dict[str, str], name: str, path: Path, line: int) -> bool:
    value = (row[name] or "").strip().lower()
    if value in ("1", "true"):
        return True
    if value in ("0", "false"):
        return False
    raise ValueError(f"{path.name} line {line}: {name} {row[name]!r} is not 0 or 1")


def _minimax_node(network: RoadNetwork, nodes: np.ndarray, chunk: int = 512) -> int:
    """The node of `nodes` minimising its max time_s to `nodes` (lowest on ties)."""
    worst = []
    for i in range(0, nodes.size, chunk):
        network.ensure_rows(nodes[i : i + chunk])
        worst.append(network.time_s[np.ix_(nodes[i : i + chunk], nodes)].max(axis=1))
    return int(nodes[int(np.argmin(np.concatenate(worst)))])
