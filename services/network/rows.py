"""Fastest-path rows: one Dijkstra per source node, and a bounded cache of rows on demand.

`RowSolver` is the one place that computes travel-time, distance and predecessor rows; the dense
all-pairs tables are its rows for every source (`services.network.tables.all_pairs_tables`), and
on-demand routing asks it for the rows in play. A row depends only on its source (scipy runs one
Dijkstra per index), so a row computed alone equals the dense table's row to the bit: same times,
same tie-breaking, same paths.

`RowCache` keeps rows in three (n, n) tables laid out like the dense ones, so the compiled
kernels index `tt[a * n + b]` unchanged. The tables are an anonymous memory map reserved but not
committed: only the pages of the rows computed take memory. At most `capacity` rows are kept;
past that, the least recently requested rows are dropped (their pages returned to the system)
when new rows are requested. A caller must request (`ensure`) every row it is about to read;
rows requested in one call are never dropped by that call.
"""

from __future__ import annotations

import hashlib
import mmap
import sys
from collections import OrderedDict
from collections.abc import Iterable

import numpy as np

_MAP_NORESERVE = getattr(mmap, "MAP_NORESERVE", 0x4000 if sys.platform == "linux" else 0)
ROW_BYTES_PER_NODE = 12
"""float32 time + float32 distance + int32 predecessor per (source, target) cell."""


def split_stop_only(
    n: int, edge_from: np.ndarray, stop_only: np.ndarray | None
) -> tuple[int, np.ndarray, np.ndarray]:
    """(node count of the split graph, edge sources in it, the split graph's node of each source).

    A stop-only node keeps its index for its incoming edges; its outgoing edges leave from a new
    node n + j, which is also where Dijkstra starts for paths from it.
    """
    sources = np.arange(n, dtype=np.int64)
    if stop_only is None or not stop_only.any():
        return n, np.asarray(edge_from, dtype=np.int64), sources
    stops = np.flatnonzero(stop_only)
    out_copy = np.full(n, -1, dtype=np.int64)
    out_copy[stops] = n + np.arange(stops.shape[0])
    split_from = np.where(stop_only[edge_from], out_copy[edge_from], edge_from)
    sources[stops] = out_copy[stops]
    return n + int(stops.shape[0]), split_from, sources


def _incoming(
    n: int, e_from: np.ndarray, e_to: np.ndarray, e_len: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(source, length) of each node's incoming edges, padded to (max in-degree, n) with -1 / 0."""
    order = np.argsort(e_to, kind="stable")
    to_sorted = e_to[order]
    in_degree = np.bincount(e_to, minlength=n)
    rank = np.arange(order.shape[0]) - np.repeat(np.cumsum(in_degree) - in_degree, in_degree)
    width = int(in_degree.max()) if order.shape[0] else 0
    src = np.full((width, n), -1, dtype=np.int32)
    length = np.zeros((width, n), dtype=np.float64)
    src[rank, to_sorted] = e_from[order]
    length[rank, to_sorted] = e_len[order]
    return src, length


def _path_lengths(pred: np.ndarray, in_src: np.ndarray, in_len: np.ndarray) -> np.ndarray:
    """Length of the tree path to every column, by pointer doubling over each predecessor row.

    Invariant: `dist[b]` is the length from `jump[b]` to b along the row's tree; each round
    doubles the jump, so rounds = log2(depth of the tree). Roots and unreachable nodes point to
    themselves with length 0. Rows are looped over (each vectorised): a row fits in cache, which
    makes the gathers several times faster than one gather over the whole block.
    """
    dist = np.zeros(pred.shape, dtype=np.float64)
    for src, length in zip(in_src, in_len, strict=True):  # one pass per in-degree slot
        cols = np.flatnonzero(src >= 0)  # the columns with an edge in this slot
        if 2 * cols.shape[0] > pred.shape[1]:
            # src broadcasts along the rows; a padding slot (-1, length 0) only meets roots.
            np.copyto(dist, length, where=pred == src)
        else:
            block = dist[:, cols]
            np.copyto(block, length[cols], where=pred[:, cols] == src[cols])
            dist[:, cols] = block
    jumps = np.where(pred >= 0, pred, np.arange(pred.shape[1], dtype=pred.dtype))
    for jump, row in zip(jumps, dist, strict=True):
        while True:
            next_jump = jump[jump]
            if np.array_equal(next_jump, jump):
                break
            row += row[jump]
            jump = next_jump
    return dist


class RowSolver:
    """Fastest-path rows of one network (edges already reduced to the fastest of parallels)."""

    def __init__(
        self,
        n: int,
        edge_from: np.ndarray,
        edge_to: np.ndarray,
        edge_time_s: np.ndarray,
        edge_length_m: np.ndarray,
        *,
        stop_only: np.ndarray | None = None,
    ) -> None:
        e_from = np.asarray(edge_from, dtype=np.int64)
        e_to = np.asarray(edge_to, dtype=np.int64)
        self.n = int(n)
        self._in_src, self._in_len = _incoming(
            self.n, e_from, e_to, np.asarray(edge_length_m, dtype=np.float64)
        )
        stop_only = None if stop_only is None else np.asarray(stop_only, dtype=bool)
        size, split_from, self._sources = split_stop_only(self.n, e_from, stop_only)
        self._split = size > self.n
        self._stops = np.zeros(0, np.int64) if stop_only is None else np.flatnonzero(stop_only)
        e_time = np.asarray(edge_time_s, dtype=np.float64)
        h = hashlib.sha256(f"rows n={self.n}".encode())
        for arr in (e_from, e_to, e_time, np.asarray(edge_length_m, dtype=np.float64)):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(self._stops.tobytes())
        self.digest = h.hexdigest()[:20]
        """Names the rows this solver computes (a digest of its inputs)."""
        import scipy.sparse as sp  # here: dense runs never build a row solver

        self._graph = sp.csr_matrix((e_time, (split_from, e_to)), shape=(size, size))

    @property
    def graph_size(self) -> int:
        return int(self._graph.shape[0])

    def rows(self, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(raw_time_s float32, distance_m float32, predecessor int32), each (len(sources), n).

        Unreachable targets: time and distance inf, predecessor -1 (also on the diagonal).
        """
        rows = np.asarray(sources, dtype=np.int64)
        n = self.n
        if rows.size == 0:
            empty = np.zeros((0, n), dtype=np.float32)
            return empty, empty.copy(), np.zeros((0, n), dtype=np.int32)
        from scipy.sparse.csgraph import dijkstra

        time, pred = dijkstra(
            self._graph, directed=True, indices=self._sources[rows], return_predecessors=True
        )
        time, pred = time[:, :n], pred[:, :n]
        pred[pred < 0] = -1
        if self._split:  # an out copy n + j stands for stop-only node j's own index
            out_copy = pred >= n
            pred[out_copy] = self._stops[pred[out_copy] - n]
            local = np.arange(rows.shape[0])
            time[local, rows] = 0.0  # the shortest cycle through s is not the time from s to s
            pred[local, rows] = -1
        dist = _path_lengths(pred, self._in_src, self._in_len)
        dist[~np.isfinite(time)] = np.inf
        return time.astype(np.float32), dist.astype(np.float32), pred.astype(np.int32)


def _lazy_table(n: int, dtype: type) -> tuple[mmap.mmap, np.ndarray]:
    """An (n, n) zero table whose pages are committed only when written."""
    size = max(1, n * n * np.dtype(dtype).itemsize)
    flags = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | _MAP_NORESERVE
    buf = mmap.mmap(-1, size, flags=flags, prot=mmap.PROT_READ | mmap.PROT_WRITE)
    table: np.ndarray = np.frombuffer(buf, dtype=dtype, count=n * n).reshape(n, n)
    return buf, table


class RowCache:
    """The rows in play of the calibrated time, distance and predecessor tables (module doc)."""

    def __init__(self, solver: RowSolver, *, time_factor: float, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"row cache capacity must be >= 1, not {capacity}")
        self.solver = solver
        self.capacity = int(capacity)
        self.factor = np.float32(time_factor)
        n = solver.n
        self._maps = []
        tables = []
        for dtype in (np.float32, np.float32, np.int32):
            buf, table = _lazy_table(n, dtype)
            self._maps.append(buf)
            tables.append(table)
        self.time_s, self.distance_m, self.predecessor = tables
        self._present = np.zeros(n, dtype=bool)
        self._lru: OrderedDict[int, None] = OrderedDict()
        self.computed = 0
        """Rows computed so far (a row dropped and requested again counts twice)."""

    def __len__(self) -> int:
        return len(self._lru)

    @property
    def present(self) -> np.ndarray:
        """Bool (n,): rows held now (a read-only view)."""
        view = self._present.view()
        view.flags.writeable = False
        return view

    def ensure_one(self, node: int) -> None:
        """`ensure((node,))`, fast when the row is held."""
        if 0 <= node < self._present.shape[0] and self._present[node]:
            self._lru.move_to_end(node)
        else:
            self.ensure((node,))

    def ensure(self, nodes: Iterable[int] | np.ndarray) -> None:
        """Make the rows of `nodes` readable; they become the most recently used."""
        nodes = np.unique(np.asarray(nodes, dtype=np.int64).reshape(-1))
        if nodes.size == 0:
            return
        if nodes[0] < 0 or nodes[-1] >= self.solver.n:
            bad = nodes[0] if nodes[0] < 0 else nodes[-1]
            raise ValueError(f"node {bad} is not a node index 0..{self.solver.n - 1}")
        held = self._present[nodes]
        missing = nodes[~held]
        lru = self._lru
        for node in nodes[held].tolist():
            lru.move_to_end(node)
        if missing.size == 0:
            return
        # the rows of this call already held are the most recent: never among those dropped
        keep = int(held.sum())
        self._drop(min(len(lru) + missing.size - self.capacity, len(lru) - keep))
        chunk = max(1, (1 << 22) // max(self.solver.graph_size, 1))
        for start in range(0, missing.size, chunk):
            rows = missing[start : start + chunk]
            raw, dist, pred = self.solver.rows(rows)
            self.time_s[rows] = (raw * self.factor).astype(np.float32)
            self.distance_m[rows] = dist
            self.predecessor[rows] = pred
        self._present[missing] = True
        self.computed += int(missing.size)
        for node in missing.tolist():
            lru[node] = None

    def _drop(self, count: int) -> None:
        """Drop the `count` least recently used rows and release their memory."""
        if count <= 0:
            return
        victims = []
        for _ in range(min(count, len(self._lru))):
            node, _ = self._lru.popitem(last=False)
            victims.append(node)
        self._present[victims] = False
        for node in victims:
            tables = (self.time_s, self.distance_m, self.predecessor)
            for buf, table in zip(self._maps, tables, strict=True):
                self._release(buf, table.itemsize, node)

    def _release(self, buf: mmap.mmap, itemsize: int, node: int) -> None:
        """Return the pages of row `node` that hold no row still present."""
        n = self.solver.n
        row_bytes = n * itemsize
        page = mmap.PAGESIZE
        first = node * row_bytes // page
        last = ((node + 1) * row_bytes - 1) // page  # inclusive
        lo, hi = first, last
        if self._page_in_use(first, row_bytes):
            lo += 1
        if hi >= lo and self._page_in_use(last, row_bytes):
            hi -= 1
        start = lo * page
        end = min((hi + 1) * page, len(buf))
        if end > start:
            buf.madvise(mmap.MADV_DONTNEED, start, end - start)

    def _page_in_use(self, page_index: int, row_bytes: int) -> bool:
        page = mmap.PAGESIZE
        lo = page_index * page // row_bytes
        hi = min(((page_index + 1) * page - 1) // row_bytes, self.solver.n - 1)
        return bool(self._present[lo : hi + 1].any())
