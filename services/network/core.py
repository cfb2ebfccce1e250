"""RoadNetwork: nodes, edges and all-pairs travel-time / distance tables with path reconstruction.

Node indices are dense (0 .. n-1); `external_ids` keeps the source's own node numbers.
Tables are float32 numpy arrays of shape (n, n):
  - `raw_time_s[a, b]`: free-flow fastest-path time (uncalibrated),
  - `distance_m[a, b]`: length of that fastest path (not the shortest-distance path),
  - `predecessor[a, b]`: node before b on the fastest path from a (-1 if none / a == b).
Planning uses `time_s = raw_time_s * time_factor` (the calibration of the paper's §5); scaling
every edge by one factor leaves fastest paths unchanged, so the predecessor table stays valid.

Hot loops read `tt_flat[a * n + b]` / `dist_flat[a * n + b]`: a memoryview of the float32 table,
whose items are Python floats (about 4x faster than indexing the numpy array).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.ids import NodeId


@dataclass(eq=False)
class RoadNetwork:
    external_ids: np.ndarray  # int64 (n,)
    lon: np.ndarray  # float64 (n,) WGS84 (or projected x for networks without a CRS)
    lat: np.ndarray  # float64 (n,)
    edge_from: np.ndarray  # int32 (m,)
    edge_to: np.ndarray  # int32 (m,)
    edge_length_m: np.ndarray  # float64 (m,)
    edge_time_s: np.ndarray  # float64 (m,) free-flow, uncalibrated
    raw_time_s: np.ndarray  # float32 (n, n)
    distance_m: np.ndarray  # float32 (n, n)
    predecessor: np.ndarray  # int32 (n, n)
    access: np.ndarray  # bool (n,): nodes where customers may board or alight
    time_factor: float = 1.0
    name: str = "network"
    geographic: bool = True
    """`lon`/`lat` are WGS84 degrees; False: projected x/y kept as they were (no CRS known)."""
    time_s: np.ndarray = field(init=False, repr=False)
    tt_flat: memoryview = field(init=False, repr=False)
    dist_flat: memoryview = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._apply_factor()

    def _apply_factor(self) -> None:
        self.time_s = (self.raw_time_s * np.float32(self.time_factor)).astype(np.float32)
        self.tt_flat = memoryview(np.ascontiguousarray(self.time_s)).cast("B").cast("f")
        self.dist_flat = memoryview(np.ascontiguousarray(self.distance_m)).cast("B").cast("f")
        self._index_of = {int(x): i for i, x in enumerate(self.external_ids)}

    @property
    def routing(self) -> str:
        """How travel times are looked up (kpis.json records it): "dense", all-pairs tables."""
        return "dense"

    @property
    def node_count(self) -> int:
        return int(self.external_ids.shape[0])

    @property
    def edge_count(self) -> int:
        return int(self.edge_from.shape[0])

    def with_time_factor(self, factor: float) -> RoadNetwork:
        """The same network with travel times scaled by `factor` (tables shared, not copied)."""
        return RoadNetwork(
            external_ids=self.external_ids,
            lon=self.lon,
            lat=self.lat,
            edge_from=self.edge_from,
            edge_to=self.edge_to,
            edge_length_m=self.edge_length_m,
            edge_time_s=self.edge_time_s,
            raw_time_s=self.raw_time_s,
            distance_m=self.distance_m,
            predecessor=self.predecessor,
            access=self.access,
            time_factor=float(factor),
            name=self.name,
            geographic=self.geographic,
        )

    def travel_time_s(self, a: NodeId, b: NodeId) -> float:
        return self.tt_flat[a * self.node_count + b]

    def path_distance_m(self, a: NodeId, b: NodeId) -> float:
        return self.dist_flat[a * self.node_count + b]

    def node_of_external(self, external_id: int) -> NodeId:
        """Dense index of a source node number; KeyError names the unknown id."""
        try:
            return NodeId(self._index_of[int(external_id)])
        except KeyError:
            raise KeyError(f"node {external_id} is not in network {self.name!r}") from None

    def path(self, a: NodeId, b: NodeId) -> list[NodeId]:
        """Nodes of the fastest path from a to b, both included ([a] when a == b)."""
        if a == b:
            return [a]
        row = self.predecessor[a]
        nodes = [b]
        node = int(b)
        while node != a:
            node = int(row[node])
            if node < 0:
                raise ValueError(f"no path from node {a} to node {b}")
            nodes.append(NodeId(node))
        nodes.reverse()
        return nodes

    @property
    def access_nodes(self) -> np.ndarray:
        """Dense indices of the access nodes, ascending."""
        return np.flatnonzero(self.access).astype(np.int32)
