"""All-pairs tables for a RoadNetwork, built from edge arrays, cached on disk.

`NetworkArrays` is what a loader produces (dense node indices, one row per directed edge);
`build_network` turns it into a `RoadNetwork`, reusing cached tables when the inputs match.

Stop-only nodes (FleetPy's `is_stop_only`) may start or end a path but never be passed through.
The tables model this by splitting each stop-only node s into an "in" copy that keeps s's
incoming edges and an "out" copy that keeps its outgoing edges: a path from s starts at the out
copy, a path to s ends at the in copy, and no path can go in and out again.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services import cache
from services.network.core import RoadNetwork, resolve_routing
from services.network.rows import RowSolver, split_stop_only

if TYPE_CHECKING:
    import scipy.sparse as sp

# scipy.sparse (the graph of `routable_part`) is imported where it is used: a warm load reads
# the routable part from the cache (kind "routable") and never needs it.

CACHE_KIND = "network"
TIME_CACHE_KIND = "network-time"
SCC_CACHE_KIND = "routable"
_CHUNK_CELLS = 1 << 23
"""Dijkstra rows are processed in chunks of about this many table cells, to bound memory."""


@dataclass(eq=False)
class NetworkArrays:
    """Nodes and directed edges of a road network, before the all-pairs tables are built."""

    external_ids: np.ndarray  # int64 (n,)
    lon: np.ndarray  # float64 (n,)
    lat: np.ndarray  # float64 (n,)
    edge_from: np.ndarray  # int32 (m,) dense node index
    edge_to: np.ndarray  # int32 (m,)
    edge_length_m: np.ndarray  # float64 (m,)
    edge_time_s: np.ndarray  # float64 (m,)
    access: np.ndarray  # bool (n,)
    stop_only: np.ndarray | None = None  # bool (n,): may not be an intermediate node of a path

    def __post_init__(self) -> None:
        self.external_ids = np.asarray(self.external_ids, dtype=np.int64)
        self.lon = np.asarray(self.lon, dtype=np.float64)
        self.lat = np.asarray(self.lat, dtype=np.float64)
        self.access = np.asarray(self.access, dtype=bool)
        self.edge_from = np.asarray(self.edge_from, dtype=np.int32)
        self.edge_to = np.asarray(self.edge_to, dtype=np.int32)
        self.edge_length_m = np.asarray(self.edge_length_m, dtype=np.float64)
        self.edge_time_s = np.asarray(self.edge_time_s, dtype=np.float64)
        if self.stop_only is not None:
            self.stop_only = np.asarray(self.stop_only, dtype=bool)
        _validate(self)

    @property
    def node_count(self) -> int:
        return int(self.external_ids.shape[0])

    def subset(self, keep: np.ndarray) -> NetworkArrays:
        """The sub-network on the nodes where `keep` is true (edges with both ends kept)."""
        keep = np.asarray(keep, dtype=bool)
        new_index = np.full(self.node_count, -1, dtype=np.int64)
        new_index[keep] = np.arange(int(keep.sum()))
        edges = keep[self.edge_from] & keep[self.edge_to]
        return NetworkArrays(
            external_ids=self.external_ids[keep],
            lon=self.lon[keep],
            lat=self.lat[keep],
            edge_from=new_index[self.edge_from[edges]],
            edge_to=new_index[self.edge_to[edges]],
            edge_length_m=self.edge_length_m[edges],
            edge_time_s=self.edge_time_s[edges],
            access=self.access[keep],
            stop_only=None if self.stop_only is None else self.stop_only[keep],
        )


def _validate(arrays: NetworkArrays) -> None:
    n = arrays.external_ids.shape[0]
    for name in ("lon", "lat", "access", "stop_only"):
        arr = getattr(arrays, name)
        if arr is not None and arr.shape != (n,):
            raise ValueError(f"{name} has shape {arr.shape}, expected ({n},)")
    if np.unique(arrays.external_ids).shape[0] != n:
        raise ValueError("external_ids contains duplicates")
    m = arrays.edge_from.shape[0]
    for name in ("edge_to", "edge_length_m", "edge_time_s"):
        if getattr(arrays, name).shape != (m,):
            raise ValueError(f"{name} has shape {getattr(arrays, name).shape}, expected ({m},)")
    for name in ("edge_from", "edge_to"):
        ends = getattr(arrays, name)
        bad = np.flatnonzero((ends < 0) | (ends >= n))
        if bad.size:
            raise ValueError(f"{name}[{bad[0]}] = {ends[bad[0]]} is not a node index 0..{n - 1}")
    for name in ("edge_length_m", "edge_time_s"):
        values = getattr(arrays, name)
        bad = np.flatnonzero(~np.isfinite(values) | (values < 0))
        if bad.size:
            raise ValueError(f"{name}[{bad[0]}] = {values[bad[0]]} is not a finite value >= 0")


def fastest_parallel_edges(
    edge_from: np.ndarray, edge_to: np.ndarray, time_s: np.ndarray, length_m: np.ndarray
) -> np.ndarray:
    """Indices of the edges to keep: per (from, to) the fastest (then shortest); no self-loops.

    Returned in ascending (from, to) order.
    """
    edge_from = np.asarray(edge_from, dtype=np.int64)
    edge_to = np.asarray(edge_to, dtype=np.int64)
    order = np.lexsort((length_m, time_s, edge_to, edge_from))
    f, t = edge_from[order], edge_to[order]
    first = np.ones(order.shape[0], dtype=bool)
    first[1:] = (f[1:] != f[:-1]) | (t[1:] != t[:-1])
    return order[first & (f != t)]


def _reachable(graph: sp.csr_matrix, start: np.ndarray) -> np.ndarray:
    """Bool mask of the nodes reachable from any node where `start` is true (start included)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order

    size = graph.shape[0]
    starts = np.flatnonzero(start)
    coo = graph.tocoo()
    rows = np.concatenate([coo.row, np.full(starts.shape[0], size)])  # a super-source at `size`
    cols = np.concatenate([coo.col, starts])
    extended = sp.csr_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(size + 1, size + 1))
    order = breadth_first_order(extended, size, directed=True, return_predecessors=False)
    mask = np.zeros(size + 1, dtype=bool)
    mask[order] = True
    return mask[:size]


def routable_part(
    n: int,
    edge_from: np.ndarray,
    edge_to: np.ndarray,
    *,
    stop_only: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(keep, core): bool masks (n,) of the nodes to keep and of the strongly connected core.

    Without stop-only nodes both are the largest strongly connected component. With them,
    routes may not pass through a stop-only node, and the core is the largest component under
    that rule. A stop-only node is kept when an edge enters it from the core and it can reach
    the core; so are the "tail" nodes on its way out: nodes that reach the core but that only
    routes starting at a stop-only node can reach (FleetPy splits edges to insert stops, so the
    far half of a split edge is often one). Tails are reachable from their stops only.
    """
    if n == 0:
        return np.zeros(0, dtype=bool), np.zeros(0, dtype=bool)
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    stops = np.zeros(n, dtype=bool) if stop_only is None else np.asarray(stop_only, dtype=bool)
    size, split_from, sources = split_stop_only(n, edge_from, stops)
    edge_to = np.asarray(edge_to, dtype=np.int64)
    graph = sp.csr_matrix((np.ones(split_from.shape[0]), (split_from, edge_to)), shape=(size, size))
    _, labels = connected_components(graph, directed=True, connection="strong")
    if stops.all():
        return np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    counts = np.bincount(labels[:n][~stops], minlength=int(labels.max()) + 1)
    core = (labels[:n] == int(np.argmax(counts))) & ~stops
    if not stops.any():
        return core, core
    fed = np.zeros(n, dtype=bool)
    fed[edge_to[core[np.asarray(edge_from)]]] = True
    core_split = np.concatenate([core, np.zeros(size - n, dtype=bool)])
    to_core = _reachable(graph.T.tocsr(), core_split)
    kept_stops = stops & fed & to_core[sources]
    tails = _reachable(graph, np.isin(np.arange(size), sources[kept_stops]))[:n]
    tails &= to_core[:n] & ~stops & ~core
    return core | tails | kept_stops, core


def all_pairs_tables(
    n: int,
    edge_from: np.ndarray,
    edge_to: np.ndarray,
    edge_time_s: np.ndarray,
    edge_length_m: np.ndarray,
    *,
    stop_only: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(raw_time_s float32, distance_m float32, predecessor int32), each of shape (n, n).

    Times are fastest-path free-flow times; distance_m is the length of that same path; the
    predecessor is -1 on the diagonal and for unreachable pairs (whose time and distance are inf).
    Parallel edges: the fastest counts.
    """
    solver = row_solver(n, edge_from, edge_to, edge_time_s, edge_length_m, stop_only=stop_only)
    raw_time_s = np.empty((n, n), dtype=np.float32)
    distance_m = np.empty((n, n), dtype=np.float32)
    predecessor = np.empty((n, n), dtype=np.int32)
    chunk = max(1, _CHUNK_CELLS // max(solver.graph_size, 1))
    for start in range(0, n, chunk):
        rows = np.arange(start, min(n, start + chunk))
        raw_time_s[rows], distance_m[rows], predecessor[rows] = solver.rows(rows)
    return raw_time_s, distance_m, predecessor


def row_solver(
    n: int,
    edge_from: np.ndarray,
    edge_to: np.ndarray,
    edge_time_s: np.ndarray,
    edge_length_m: np.ndarray,
    *,
    stop_only: np.ndarray | None = None,
) -> RowSolver:
    """The fastest-path row solver of a network (parallel edges: the fastest counts)."""
    keep = fastest_parallel_edges(edge_from, edge_to, edge_time_s, edge_length_m)
    return RowSolver(
        n,
        np.asarray(edge_from)[keep],
        np.asarray(edge_to)[keep],
        np.asarray(edge_time_s, dtype=np.float64)[keep],
        np.asarray(edge_length_m, dtype=np.float64)[keep],
        stop_only=stop_only,
    )


def _content_digest(arrays: NetworkArrays) -> str:
    """Digest of what the tables depend on, so a changed loader never reuses stale tables."""
    h = hashlib.sha256()
    h.update(f"n={arrays.node_count}".encode())
    for arr in (arrays.edge_from, arrays.edge_to, arrays.edge_time_s, arrays.edge_length_m):
        h.update(np.ascontiguousarray(arr).tobytes())
    if arrays.stop_only is not None:
        h.update(np.ascontiguousarray(arrays.stop_only).tobytes())
    return h.hexdigest()


def _cached_tables(key: str, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    entry = cache.load_arrays(CACHE_KIND, key)
    if entry is None:
        return None
    try:
        tables = (entry["raw_time_s"], entry["distance_m"], entry["predecessor"])
    except KeyError:
        return None
    expected = (np.float32, np.float32, np.int32)
    if any(t.shape != (n, n) or t.dtype != d for t, d in zip(tables, expected, strict=True)):
        return None
    return tables


def calibrated_times(raw_time_s: np.ndarray, factor: float, tables_key: str) -> np.ndarray:
    """`raw_time_s * factor` as float32, cached (kind "network-time") and memory-mapped."""
    key = cache.digest(params={"tables": tables_key, "factor": repr(float(factor))})
    entry = cache.load_arrays(TIME_CACHE_KIND, key)
    n = raw_time_s.shape[0]
    if entry is not None and "time_s" in entry:
        table = entry["time_s"]
        if table.shape == (n, n) and table.dtype == np.float32:
            return table
    table = np.empty((n, n), dtype=np.float32)
    chunk = max(1, _CHUNK_CELLS // max(n, 1))
    for start in range(0, n, chunk):  # row blocks: no float64 temporary of the whole table
        block = raw_time_s[start : start + chunk]
        table[start : start + chunk] = (block * np.float32(factor)).astype(np.float32)
    cache.save_arrays(TIME_CACHE_KIND, key, {"time_s": table})
    entry = cache.load_arrays(TIME_CACHE_KIND, key)
    return entry["time_s"] if entry is not None else table


def build_network(
    arrays: NetworkArrays,
    *,
    name: str = "network",
    source_files: Iterable[Path] = (),
    params: dict[str, Any] | None = None,
    use_cache: bool = True,
    routing: str = "auto",
) -> RoadNetwork:
    """A RoadNetwork with dense tables (read from the cache when the inputs match) or on-demand
    rows, by `routing` ("dense", "on-demand", "auto": by node count, see `resolve_routing`).

    The cache key (kind "network") digests `source_files`, `params` and the edge arrays
    themselves. The network keeps only the fastest of parallel edges and no self-loops.
    """
    keep = fastest_parallel_edges(
        arrays.edge_from, arrays.edge_to, arrays.edge_time_s, arrays.edge_length_m
    )
    n = arrays.node_count
    mode = resolve_routing(routing, n)
    common: dict[str, Any] = {
        "external_ids": arrays.external_ids,
        "lon": arrays.lon,
        "lat": arrays.lat,
        "edge_from": arrays.edge_from[keep],
        "edge_to": arrays.edge_to[keep],
        "edge_length_m": arrays.edge_length_m[keep],
        "edge_time_s": arrays.edge_time_s[keep],
        "access": arrays.access,
        "name": name,
    }
    if mode == "on-demand":
        solver = row_solver(
            n,
            arrays.edge_from,
            arrays.edge_to,
            arrays.edge_time_s,
            arrays.edge_length_m,
            stop_only=arrays.stop_only,
        )
        return RoadNetwork(
            **common, raw_time_s=None, distance_m=None, predecessor=None, solver=solver
        )
    tables = None
    key = ""
    if use_cache:
        key = cache.digest(
            files=source_files,
            params={**(params or {}), "content": _content_digest(arrays)},
        )
        tables = _cached_tables(key, n)
    if tables is None:
        tables = all_pairs_tables(
            n,
            arrays.edge_from,
            arrays.edge_to,
            arrays.edge_time_s,
            arrays.edge_length_m,
            stop_only=arrays.stop_only,
        )
        if use_cache:
            names = ("raw_time_s", "distance_m", "predecessor")
            cache.save_arrays(CACHE_KIND, key, dict(zip(names, tables, strict=True)))
            tables = _cached_tables(key, n) or tables  # memory-mapped, the built copy freed
    raw_time_s, distance_m, predecessor = tables
    return RoadNetwork(
        **common,
        raw_time_s=raw_time_s,
        distance_m=distance_m,
        predecessor=predecessor,
        tables_key=key,
        time_cache=calibrated_times if use_cache else None,
    )


def prune_to_largest_scc(arrays: NetworkArrays, *, use_cache: bool = False) -> NetworkArrays:
    """The network restricted to its largest strongly connected part (see `routable_part`).

    Tail nodes of stop-only nodes are not access nodes: only a route from their stop reaches them.
    With `use_cache`, the part's masks are read from (or written to) the cache (kind
    "routable", keyed by the digest of the node count, edges and stop-only flags).
    """
    keep, core = _routable_masks(arrays, use_cache=use_cache)
    pruned = arrays.subset(keep)
    if arrays.stop_only is not None:
        pruned.access = pruned.access & (core | arrays.stop_only)[keep]
    return pruned


def _routable_masks(arrays: NetworkArrays, *, use_cache: bool) -> tuple[np.ndarray, np.ndarray]:
    """`routable_part` of `arrays` (keep, core), from the cache when `use_cache` and present."""
    n = arrays.node_count
    key = cache.digest(params={"content": _content_digest(arrays)}) if use_cache else ""
    if use_cache:
        entry = cache.load_arrays(SCC_CACHE_KIND, key)
        masks = _scc_masks(entry, n)
        if masks is not None:
            return masks
    keep, core = routable_part(n, arrays.edge_from, arrays.edge_to, stop_only=arrays.stop_only)
    if use_cache:
        cache.save_arrays(SCC_CACHE_KIND, key, {"keep": keep, "core": core})
    return keep, core


def _scc_masks(entry: dict[str, np.ndarray] | None, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    if entry is None or "keep" not in entry or "core" not in entry:
        return None
    keep, core = np.asarray(entry["keep"]), np.asarray(entry["core"])
    if any(m.shape != (n,) or m.dtype != np.bool_ for m in (keep, core)):
        return None
    return keep, core
