"""RoadNetwork: nodes, edges and fastest-path travel times / distances / paths between nodes.

Node indices are dense (0 .. n-1); `external_ids` keeps the source's own node numbers.
Two ways to look travel times up (`routing`), behind the same arrays:
  - "dense": all-pairs float32 tables of shape (n, n), memory-mapped from the cache:
    `raw_time_s[a, b]` free-flow fastest-path time (uncalibrated), `distance_m[a, b]` the length
    of that fastest path (not the shortest-distance path), `predecessor[a, b]` the node before b
    on it (-1 if none / a == b);
  - "on-demand": the same (n, n) arrays, but only the rows in play hold values: a `RowCache`
    (services.network.rows) computes row a by one Dijkstra when `ensure_rows([a, ...])` asks for
    it and drops the least recently used rows past its capacity. The values are those of the
    dense tables to the bit. Call `ensure_rows` for every row you are about to read (no-op when
    dense); `travel_time_s`, `path_distance_m` and `path` do it themselves.
Planning uses `time_s = raw_time_s * time_factor` (the calibration of the paper's §5); scaling
every edge by one factor leaves fastest paths unchanged, so the predecessor table stays valid.

Hot loops read `tt_flat[a * n + b]` / `dist_flat[a * n + b]`: a memoryview of the float32 table,
whose items are Python floats (about 4x faster than indexing the numpy array).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from services.ids import NodeId
from services.network.rows import ROW_BYTES_PER_NODE, RowCache, RowSolver

ROUTING_MODES = ("dense", "on-demand", "auto")
DENSE_MAX_NODES = 16_000
"""`auto` routing: dense tables up to this many nodes (12 bytes a cell: 3.1 GB of cache)."""
ROW_CACHE_MB = 1024.0
"""Memory for the rows of on-demand routing (1,700 rows on a 50,000-node network)."""

TimeCache = Callable[[np.ndarray, float, str], np.ndarray]
"""(raw_time_s, factor, tables key) -> calibrated float32 table, e.g. memory-mapped from disk."""


def parse_routing(value: str) -> str:
    """A routing mode of ROUTING_MODES; anything else is a ValueError naming the value."""
    if value not in ROUTING_MODES:
        raise ValueError(f"routing must be one of {', '.join(ROUTING_MODES)}, got {value!r}")
    return value


def resolve_routing(routing: str, node_count: int) -> str:
    """ "dense" or "on-demand": `auto` picks dense up to DENSE_MAX_NODES nodes."""
    parse_routing(routing)
    if routing == "auto":
        return "dense" if node_count <= DENSE_MAX_NODES else "on-demand"
    return routing


def row_capacity(node_count: int, budget_mb: float = ROW_CACHE_MB) -> int:
    """How many rows of on-demand routing fit in `budget_mb` (at least 64)."""
    per_row = ROW_BYTES_PER_NODE * max(node_count, 1)
    return max(64, int(budget_mb * 1e6 // per_row))


@dataclass(eq=False)
class RoadNetwork:
    external_ids: np.ndarray  # int64 (n,)
    lon: np.ndarray  # float64 (n,) WGS84 (or projected x for networks without a CRS)
    lat: np.ndarray  # float64 (n,)
    edge_from: np.ndarray  # int32 (m,)
    edge_to: np.ndarray  # int32 (m,)
    edge_length_m: np.ndarray  # float64 (m,)
    edge_time_s: np.ndarray  # float64 (m,) free-flow, uncalibrated
    raw_time_s: np.ndarray | None  # float32 (n, n); None with on-demand routing
    distance_m: np.ndarray | None  # float32 (n, n); with on-demand routing set from the row cache
    predecessor: np.ndarray | None  # int32 (n, n); idem
    access: np.ndarray  # bool (n,): nodes where customers may board or alight
    time_factor: float = 1.0
    name: str = "network"
    geographic: bool = True
    """`lon`/`lat` are WGS84 degrees; False: projected x/y kept as they were (no CRS known)."""
    solver: RowSolver | None = None
    """On-demand routing: computes rows (distance_m and predecessor are then ignored)."""
    row_capacity: int = 0
    """On-demand routing: rows kept (0: `row_capacity(node_count)`)."""
    tables_key: str = ""
    """Cache key of the dense tables ("" when not cached); names the network's times."""
    time_cache: TimeCache | None = field(default=None, repr=False)
    time_s: np.ndarray = field(init=False, repr=False)
    tt_flat: memoryview[float] = field(init=False, repr=False)
    dist_flat: memoryview[float] = field(init=False, repr=False)
    rows: RowCache | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._apply_factor()

    def _apply_factor(self) -> None:
        if self.solver is not None:
            capacity = self.row_capacity or row_capacity(self.node_count)
            self.rows = RowCache(self.solver, time_factor=self.time_factor, capacity=capacity)
            self.time_s = self.rows.time_s
            self.distance_m = self.rows.distance_m
            self.predecessor = self.rows.predecessor
        else:
            self.rows = None
            assert self.raw_time_s is not None, "dense routing needs raw_time_s"
            if self.time_factor == 1.0 and self.raw_time_s.dtype == np.float32:
                self.time_s = self.raw_time_s  # shared, not copied (memory-mapped from cache)
            elif self.time_cache is not None and self.tables_key:
                self.time_s = self.time_cache(self.raw_time_s, self.time_factor, self.tables_key)
            else:
                self.time_s = (self.raw_time_s * np.float32(self.time_factor)).astype(np.float32)
        self.tt_flat = np.ascontiguousarray(self.time_s).data.cast("B").cast("f")
        self.dist_flat = np.ascontiguousarray(self.distance_m).data.cast("B").cast("f")
        self._index_of = {int(x): i for i, x in enumerate(self.external_ids)}

    @property
    def routing(self) -> str:
        """How travel times are looked up (kpis.json records it): "dense" or "on-demand"."""
        return "dense" if self.rows is None else "on-demand"

    @property
    def key(self) -> str:
        """A name of this network's calibrated times for other caches ("" if there is none)."""
        if self.tables_key:
            return f"{self.tables_key}:{self.time_factor!r}"
        if self.solver is not None:
            return f"{self.solver.digest}:{self.time_factor!r}"
        return ""

    @property
    def node_count(self) -> int:
        return int(self.external_ids.shape[0])

    @property
    def edge_count(self) -> int:
        return int(self.edge_from.shape[0])

    def ensure_rows(self, nodes: Iterable[int] | np.ndarray) -> None:
        """Make rows `nodes` of time_s / distance_m / predecessor readable (no-op when dense)."""
        if self.rows is not None:
            self.rows.ensure(nodes)

    def raw_times_s(self, origins: np.ndarray, destinations: np.ndarray) -> np.ndarray:
        """Free-flow (uncalibrated) float32 times of the pairs (origins[k], destinations[k])."""
        origins = np.asarray(origins, dtype=np.int64)
        destinations = np.asarray(destinations, dtype=np.int64)
        if self.raw_time_s is not None:
            return self.raw_time_s[origins, destinations]
        assert self.solver is not None
        out = np.empty(origins.shape[0], dtype=np.float32)
        sources, inverse = np.unique(origins, return_inverse=True)
        chunk = 256
        for start in range(0, sources.size, chunk):
            raw, _, _ = self.solver.rows(sources[start : start + chunk])
            sel = (inverse >= start) & (inverse < start + chunk)
            out[sel] = raw[inverse[sel] - start, destinations[sel]]
        return out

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
            solver=self.solver,
            row_capacity=self.row_capacity,
            tables_key=self.tables_key,
            time_cache=self.time_cache,
        )

    def travel_time_s(self, a: NodeId, b: NodeId) -> float:
        if self.rows is not None:
            self.rows.ensure_one(int(a))
        return self.tt_flat[a * self.node_count + b]

    def path_distance_m(self, a: NodeId, b: NodeId) -> float:
        if self.rows is not None:
            self.rows.ensure_one(int(a))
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
        if self.rows is not None:
            self.rows.ensure_one(int(a))
        # a memoryview's items are Python ints; indexing a memory-mapped row item by item goes
        # through np.memmap.__getitem__ (Python code) for every step of the path
        predecessor = self.predecessor
        assert predecessor is not None  # dense, or the on-demand rows' table (set in __post_init__)
        row = np.asarray(predecessor[a]).data
        nodes = [b]
        node = int(b)
        while node != a:
            node = row[node]
            if node < 0:
                raise ValueError(f"no path from node {a} to node {b}")
            nodes.append(NodeId(node))
        nodes.reverse()
        return nodes

    @property
    def access_nodes(self) -> np.ndarray:
        """Dense indices of the access nodes, ascending."""
        return np.flatnonzero(self.access).astype(np.int32)
