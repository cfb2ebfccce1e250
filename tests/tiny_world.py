"""Tiny hand-built networks and stand-ins for the world and KPI tests.

`tiny_network` builds a `RoadNetwork` from a few links (all-pairs tables by a plain Dijkstra);
`greedy_assign` follows the batch contract (`BatchInput` -> `BatchResult`) with best insertion,
so the world and the embedded runner can be tested before the real dispatcher lands.
"""

from __future__ import annotations

import heapq
import importlib
import importlib.machinery
import sys
import types
from dataclasses import dataclass

import numpy as np


def ensure_zones_module() -> None:
    """Install a stand-in `services.zones` if the real one has not landed yet."""
    try:
        importlib.import_module("services.zones")
    except ImportError:
        module = types.ModuleType("services.zones")
        # a spec, so that importlib.util.find_spec("services.zones") elsewhere does not raise
        module.__spec__ = importlib.machinery.ModuleSpec("services.zones", None)
        module.Zoning = TinyZoning  # type: ignore[attr-defined]
        sys.modules["services.zones"] = module


@dataclass(eq=False)
class TinyZoning:
    """The fields of `services.zones.Zoning` that the world, KPIs and repositioners read."""

    zone_of_node: np.ndarray
    centroids: np.ndarray
    centroid_time_s: np.ndarray

    @property
    def zone_count(self) -> int:
        return int(self.centroids.shape[0])

    @property
    def labels(self) -> np.ndarray:
        return np.arange(self.zone_count, dtype=np.int64)

    def nodes_of_zone(self, z: int) -> np.ndarray:
        return np.flatnonzero(self.zone_of_node == z).astype(np.int32)

    def zone_of(self, node: int) -> int:
        return int(self.zone_of_node[node])


ensure_zones_module()

from dispatcher.types import BatchInput, BatchResult  # noqa: E402
from services.domain import Request, ServiceParams  # noqa: E402
from services.ids import NodeId, RequestId, VehicleId  # noqa: E402
from services.network import RoadNetwork  # noqa: E402
from services.schedules import Timing, best_insertion  # noqa: E402


def tiny_network(
    n: int,
    links: list[tuple[int, int, float, float]],
    *,
    access: list[int] | None = None,
    name: str = "tiny",
) -> RoadNetwork:
    """A network of `n` nodes and directed links (from, to, time_s, length_m)."""
    out: list[list[tuple[int, float, float]]] = [[] for _ in range(n)]
    for a, b, t, d in links:
        out[a].append((b, t, d))
    raw = np.full((n, n), np.inf, dtype=np.float64)
    dist = np.full((n, n), np.inf, dtype=np.float64)
    pred = np.full((n, n), -1, dtype=np.int32)
    for s in range(n):
        raw[s, s] = dist[s, s] = 0.0
        heap = [(0.0, s)]
        while heap:
            t, a = heapq.heappop(heap)
            if t > raw[s, a]:
                continue
            for b, tb, db in out[a]:
                if t + tb < raw[s, b]:
                    raw[s, b], dist[s, b], pred[s, b] = t + tb, dist[s, a] + db, a
                    heapq.heappush(heap, (t + tb, b))
    acc = np.zeros(n, dtype=bool)
    acc[list(range(n)) if access is None else access] = True
    return RoadNetwork(
        external_ids=np.arange(n, dtype=np.int64),
        lon=np.arange(n, dtype=np.float64),
        lat=np.zeros(n, dtype=np.float64),
        edge_from=np.array([a for a, _, _, _ in links], dtype=np.int32),
        edge_to=np.array([b for _, b, _, _ in links], dtype=np.int32),
        edge_length_m=np.array([d for _, _, _, d in links], dtype=np.float64),
        edge_time_s=np.array([t for _, _, t, _ in links], dtype=np.float64),
        raw_time_s=raw.astype(np.float32),
        distance_m=dist.astype(np.float32),
        predecessor=pred,
        access=acc,
        name=name,
    )


def line_network(n: int, *, link_s: float = 100.0, link_m: float = 1000.0, **kw) -> RoadNetwork:
    """Nodes 0..n-1 on a line, links both ways of `link_s` seconds and `link_m` metres."""
    links = [(a, a + 1, link_s, link_m) for a in range(n - 1)]
    links += [(a + 1, a, link_s, link_m) for a in range(n - 1)]
    return tiny_network(n, links, **kw)


def one_zone(network: RoadNetwork, zones: int = 1) -> TinyZoning:
    """`zones` zones of consecutive node ids (the first node of each is its centroid)."""
    n = network.node_count
    zone_of = (np.arange(n) * zones // n).astype(np.int64)
    centroids = np.array([int(np.flatnonzero(zone_of == z)[0]) for z in range(zones)])
    times = network.time_s[np.ix_(centroids, centroids)]
    return TinyZoning(zone_of_node=zone_of, centroids=centroids, centroid_time_s=times)


def make_request(
    rid: int, t: float, o: int, d: int, network: RoadNetwork, params: ServiceParams
) -> Request:
    return Request.create(
        RequestId(rid),
        t,
        NodeId(o),
        NodeId(d),
        direct_time_s=network.travel_time_s(NodeId(o), NodeId(d)),
        direct_distance_m=network.path_distance_m(NodeId(o), NodeId(d)),
        params=params,
    )


def greedy_assign(inp: BatchInput, *, timing: Timing, params, config) -> BatchResult:
    """Stand-in dispatcher: each new request (by id) to the vehicle whose best insertion ends
    earliest (ties: lowest id); already-assigned requests stay where they are."""
    schedules = {v.id: v.schedule for v in inp.vehicles}
    plans = {v.id: v for v in inp.vehicles}
    assigned: dict[RequestId, VehicleId] = {}
    rejected: list[RequestId] = []
    changed: set[VehicleId] = set()
    for r in inp.new_requests:
        best = None
        for vid in sorted(plans):
            ins = best_insertion(plans[vid], schedules[vid], r, inp.requests, timing)
            if ins is not None and (best is None or ins.end_s < best[0]):
                best = (ins.end_s, vid, ins.schedule)
        if best is None:
            rejected.append(r.id)
            continue
        _, vid, schedule = best
        schedules[vid] = schedule
        assigned[r.id] = vid
        changed.add(vid)
    return BatchResult(
        schedules={vid: schedules[vid] for vid in sorted(changed)},
        assigned=assigned,
        rejected=tuple(rejected),
    )


def random_repositioner(snapshot, forecast, context, rng):
    """Stand-in repositioner: each idle vehicle, with probability 1/2, to a random access node."""
    from repositioner.base import RepositionOrder

    access = context.network.access_nodes
    orders = []
    for vid in snapshot.idle:
        if rng.random() < 0.5:
            orders.append(RepositionOrder(vid, NodeId(int(rng.choice(access)))))
    return orders
