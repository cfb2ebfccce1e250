"""Zones: centroid nodes covering every access node within the max wait (paper §5).

`build_zones` solves the paper's set-cover ILP: the fewest centroids (candidates: access nodes)
such that every access node is reached from some centroid within `max_wait_s`, driving
`time_s[centroid, node]`. Every node, access or not, then joins the zone of its nearest centroid.
`read_fleetpy_zones` reads FleetPy's `node_zone_info.csv` instead.

This is the one module in `services/` that imports OR-Tools.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from services import cache
from services.ids import ZoneId

if TYPE_CHECKING:
    from services.network.core import RoadNetwork

ZONES_FORMAT = 1
"""Bump when the cached zone arrays change meaning."""
WINDOW_CENTROIDS = 15
"""Centroids re-optimised together when the ILP stopped early (see `_improve_windows`)."""
WINDOW_PASSES = 3
WINDOW_NODE_LIMIT = 1000

_STATUS_NAMES = "OPTIMAL FEASIBLE INFEASIBLE UNBOUNDED ABNORMAL MODEL_INVALID NOT_SOLVED".split()


@dataclass(frozen=True, eq=False)
class Zoning:
    """Zones of one network: centroids, node membership and centroid-to-centroid times.

    Arrays are stored as read-only copies. `labels[z]` is zone z's id in its source (0..Z-1 for
    built zones); `solver`, `status`, `optimal` and `objective_bound` (a lower bound on the number
    of centroids) say how the zones were found.
    """

    centroids: np.ndarray  # int32 (Z,): centroid node of zone z
    zone_of_node: np.ndarray  # int32 (n,): zone of each node, -1 for none
    centroid_time_s: np.ndarray  # float32 (Z, Z): time_s[centroids[a], centroids[b]], 0 diagonal
    access: np.ndarray  # bool (n,): the network's access mask (defines nodes_of_zone)
    labels: np.ndarray  # int64 (Z,): zone ids in the source
    max_wait_s: float = math.nan  # cover radius; nan for zones read from a file
    solver: str = ""  # "SCIP", "CBC", "reduction" (no ILP left), "file"
    status: str = ""  # "OPTIMAL", "FEASIBLE", ... or "READ"
    optimal: bool = False
    objective_bound: float = math.nan
    _zone_start: np.ndarray = field(init=False, repr=False)
    _zone_nodes: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        arrays = {
            "centroids": np.asarray(self.centroids, dtype=np.int32),
            "zone_of_node": np.asarray(self.zone_of_node, dtype=np.int32),
            "centroid_time_s": np.asarray(self.centroid_time_s, dtype=np.float32),
            "access": np.asarray(self.access, dtype=bool),
            "labels": np.asarray(self.labels, dtype=np.int64),
        }
        zones = arrays["centroids"].shape[0]
        n = arrays["zone_of_node"].shape[0]
        if arrays["centroid_time_s"].shape != (zones, zones) or arrays["labels"].shape != (zones,):
            raise ValueError(f"centroid_time_s and labels must have {zones} zones")
        if arrays["access"].shape != (n,):
            raise ValueError(f"access must have {n} nodes, not {arrays['access'].shape}")
        zone = arrays["zone_of_node"]
        if zone.size and (zone.min() < -1 or zone.max() >= zones):
            raise ValueError(f"zone_of_node must lie in -1..{zones - 1}")
        # Access nodes grouped by zone, ascending inside each zone (CSR layout).
        members = np.flatnonzero(arrays["access"] & (zone >= 0))
        members = members[np.argsort(zone[members], kind="stable")].astype(np.int32)
        start = np.searchsorted(zone[members], np.arange(zones + 1)).astype(np.int64)
        arrays["_zone_nodes"], arrays["_zone_start"] = members, start
        for name, array in arrays.items():
            array = array.copy()
            array.flags.writeable = False
            object.__setattr__(self, name, array)

    @property
    def zone_count(self) -> int:
        return int(self.centroids.shape[0])

    def nodes_of_zone(self, zone: int) -> np.ndarray:
        """Access nodes of `zone`, ascending (a read-only view)."""
        if not 0 <= zone < self.zone_count:
            raise KeyError(f"zone {zone} is not in 0..{self.zone_count - 1}")
        return self._zone_nodes[self._zone_start[zone] : self._zone_start[zone + 1]]

    def zone_of(self, node: int) -> ZoneId:
        """Zone of `node`, -1 (as in `zone_of_node`) if it is in no zone."""
        return ZoneId(int(self.zone_of_node[node]))


def build_zones(
    network: RoadNetwork,
    *,
    max_wait_s: float = 360.0,
    node_limit: int = 1,
    time_limit_s: float = 300.0,
    network_key: str | None = None,
    use_cache: bool = True,
) -> Zoning:
    """Zones from the set-cover ILP (fewest centroids covering every access node).

    A node covers itself and every node within `max_wait_s` (inclusive) of it. Zones are ordered by
    centroid node; a node joins the zone of its nearest centroid by `time_s[centroid, node]` (ties
    to the lowest zone), -1 if no centroid reaches it; each centroid is in its own zone.

    The ILP (after exact reductions, hinted with a greedy cover) runs single-threaded and
    deterministically: `node_limit` caps SCIP's branch-and-bound nodes (default: the root only;
    on Chicago 20 minutes of branching lift the bound from 92.5 to 93.8 only), and
    `time_limit_s` (SCIP: CPU seconds per ILP call) is a safety net. Stopped early, the cover is
    improved by exact re-optimisation of small windows (`_improve_windows`); the result is then
    valid but maybe not minimal: `optimal=False`, `objective_bound` a lower bound.
    Cached under kind "zones"; `network_key` names the network's calibrated times and access mask
    (default: a digest of their bytes).
    """
    if not (math.isfinite(max_wait_s) and max_wait_s >= 0):
        raise ValueError(f"max_wait_s must be a finite number >= 0, not {max_wait_s!r}")
    if node_limit < 1:
        raise ValueError(f"node_limit must be >= 1, not {node_limit!r}")
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0, not {time_limit_s!r}")
    if network_key is None:
        h = hashlib.sha256(network.key.encode())
        if not network.key:  # not from the cache: the times themselves
            h.update(np.ascontiguousarray(network.time_s).tobytes())
        h.update(np.ascontiguousarray(network.access).tobytes())
        network_key = h.hexdigest()
    key = cache.digest(
        params={
            "zones_format": ZONES_FORMAT,
            "network": network_key,
            "max_wait_s": float(max_wait_s),
            "node_limit": int(node_limit),
            "time_limit_s": float(time_limit_s),
        }
    )
    if use_cache:
        cached = cache.load_arrays("zones", key)
        zoning = _from_arrays(cached) if cached is not None else None
        if zoning is not None and np.array_equal(zoning.access, network.access):
            return zoning
    zoning = _solve_zones(network, max_wait_s, node_limit, time_limit_s)
    if use_cache:
        cache.save_arrays("zones", key, _to_arrays(zoning))
    return zoning


def _solve_zones(
    network: RoadNetwork, max_wait_s: float, node_limit: int, time_limit_s: float
) -> Zoning:
    access_nodes = network.access_nodes
    network.ensure_rows(access_nodes)  # on-demand routing: the set cover needs every access row
    times = network.time_s[np.ix_(access_nodes, access_nodes)]
    covers = times <= np.float32(max_wait_s)
    np.fill_diagonal(covers, True)  # a centroid serves its own node
    near = np.minimum(times, times.T)
    chosen, solver, status, bound = _min_cover(covers, near, node_limit, time_limit_s)
    centroids = access_nodes[chosen]
    optimal = status == "OPTIMAL" or math.ceil(bound - 1e-6) >= centroids.size
    network.ensure_rows(centroids)
    return Zoning(
        centroids=centroids,
        zone_of_node=_nearest_centroid(network.time_s, centroids),
        centroid_time_s=centroid_times(network.time_s, centroids),
        access=network.access,
        labels=np.arange(centroids.size),
        max_wait_s=float(max_wait_s),
        solver=solver,
        status=status,
        optimal=bool(optimal),
        objective_bound=float(bound),
    )


def _min_cover(
    covers: np.ndarray, near: np.ndarray, node_limit: int, time_limit_s: float
) -> tuple[np.ndarray, str, str, float]:
    """Columns (ascending) of a minimum cover of `covers[column, row]`; solver, status, bound.

    `near[a, b]` orders columns by proximity (for the window re-optimisation).
    """
    fixed, rows, cols = _reduce(covers)
    if rows.size == 0:  # the reductions solved it
        return np.sort(fixed), "reduction", "OPTIMAL", float(fixed.size)
    sub = covers[np.ix_(cols, rows)]
    greedy = _drop_redundant(sub, _greedy_cover(sub))
    picked, solver, status, bound = _solve_ilp(sub, greedy, node_limit, time_limit_s)
    if picked is None:  # no incumbent: the greedy cover is still a valid answer
        picked = greedy
    picked = _drop_redundant(sub, picked)
    if math.ceil(bound - 1e-6) < picked.size:
        near_sub = near[np.ix_(cols, cols)]
        picked = _improve_windows(sub, picked, near_sub, time_limit_s)
    chosen = np.sort(np.concatenate([fixed, cols[picked]]))
    return chosen, solver, status, bound + fixed.size


def _reduce(covers: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Essential columns, dominated rows and dominated columns, repeated to a fixed point.

    Returns the forced columns and the rows and columns left. Each step keeps the optimum: a row
    whose coverers include another row's is implied by it; a column covering a subset of another's
    rows can be swapped for it (equal sets: the lower index stays).
    """
    rows = np.arange(covers.shape[1])
    cols = np.arange(covers.shape[0])
    fixed: list[np.ndarray] = []
    sub = covers.T  # sub[row, column]
    while rows.size:
        count = sub.sum(axis=1)
        single = count == 1
        if single.any():
            essential = np.unique(np.argmax(sub[single], axis=1))
            fixed.append(cols[essential])
            left = ~sub[:, essential].any(axis=1)
            keep = np.ones(cols.size, dtype=bool)
            keep[essential] = False
            sub, rows, cols = sub[left][:, keep], rows[left], cols[keep]
            continue
        row_drop = _dominated(sub, superset_drops=True)
        col_drop = _dominated(sub.T[:, ~row_drop], superset_drops=False)
        if not (row_drop.any() or col_drop.any()):
            break
        sub, rows, cols = sub[~row_drop][:, ~col_drop], rows[~row_drop], cols[~col_drop]
    forced = np.concatenate(fixed) if fixed else np.zeros(0, dtype=np.int64)
    return forced.astype(np.int64), rows, cols


def _dominated(sets: np.ndarray, *, superset_drops: bool) -> np.ndarray:
    """Which rows of the bool matrix `sets` to drop: supersets of another row or subsets of one.

    Among equal rows the lowest index is kept; an empty row counts as a subset of every row.
    """
    import scipy.sparse as sp  # here: zones usually come from the cache

    m = sp.csr_matrix(sets.astype(np.float32))
    size = np.asarray(sets.sum(axis=1)).ravel()
    inter = (m @ m.T).tocoo()
    i, j, common = inter.row, inter.col, inter.data
    off = i != j
    i, j, common = i[off], j[off], common[off]
    # pair (i, j): i is dropped if j's set relates to it and j is strictly smaller (larger) or equal
    # with a lower index. Dropping all such i at once is safe: a minimal (maximal) row survives.
    if superset_drops:
        related = common == size[j]  # set j is a subset of set i
        smaller = size[j] < size[i]
    else:
        related = common == size[i]  # set i is a subset of set j
        smaller = size[i] < size[j]
    drop = related & (smaller | (j < i))
    out = np.zeros(sets.shape[0], dtype=bool)
    out[i[drop]] = True
    if not superset_drops:
        out |= size == 0
    return out


def _greedy_cover(sub: np.ndarray) -> np.ndarray:
    """A greedy cover of `sub[column, row]`: most uncovered rows first, lowest column on ties."""
    counts_of = sub.astype(np.float32)
    uncovered = np.ones(sub.shape[1], dtype=np.float32)
    picked: list[int] = []
    while uncovered.any():
        best = int(np.argmax(counts_of @ uncovered))
        picked.append(best)
        uncovered[sub[best]] = 0.0
    return np.array(picked, dtype=np.int64)


def _drop_redundant(sub: np.ndarray, picked: np.ndarray) -> np.ndarray:
    """`picked` without columns whose rows the others cover (highest index tried first)."""
    keep = sorted(int(c) for c in picked)
    times = sub[keep].sum(axis=0, dtype=np.int64)
    for c in sorted(keep, reverse=True):
        if (times[sub[c]] >= 2).all():
            times -= sub[c].astype(np.int64)
            keep.remove(c)
    return np.array(keep, dtype=np.int64)


def _improve_windows(
    sub: np.ndarray, picked: np.ndarray, near: np.ndarray, time_limit_s: float
) -> np.ndarray:
    """Re-solve exactly, for each centroid, the rows only it and its nearest centroids cover.

    A window is a centroid and its WINDOW_CENTROIDS - 1 nearest (by `near`); its rows go to a
    small ILP over every column; a smaller cover replaces the window. Passes repeat (at most
    WINDOW_PASSES) while one improves. On Chicago this takes SCIP's root cover from 100 to 98 zones
    in 10 s, as good as 20 minutes of branch and bound.
    """
    sol = sorted(picked.tolist())
    for _ in range(WINDOW_PASSES):
        improved = False
        for centre in list(sol):
            if centre not in sol:
                continue
            current = np.array(sol)
            window = current[np.argsort(near[centre, current], kind="stable")[:WINDOW_CENTROIDS]]
            rest = np.setdiff1d(current, window)
            rows = np.flatnonzero(~sub[rest].any(axis=0))
            cols = np.flatnonzero(sub[:, rows].any(axis=1))
            hint = np.flatnonzero(np.isin(cols, window))
            window_ilp = sub[np.ix_(cols, rows)]
            found, _, _, _ = _solve_ilp(window_ilp, hint, WINDOW_NODE_LIMIT, time_limit_s)
            if found is not None and found.size < window.size:
                sol = sorted(set(rest.tolist()) | set(cols[found].tolist()))
                improved = True
        if not improved:
            break
    return _drop_redundant(sub, np.array(sol, dtype=np.int64))


def _solve_ilp(
    sub: np.ndarray, hint: np.ndarray, node_limit: int, time_limit_s: float
) -> tuple[np.ndarray | None, str, str, float]:
    """The set-cover ILP on `sub[column, row]`: picked columns (None if none found), bound."""
    from ortools.linear_solver import pywraplp  # here: zones usually come from the cache

    solver = pywraplp.Solver.CreateSolver("SCIP")
    name = "SCIP"
    if solver is None:
        solver, name = pywraplp.Solver.CreateSolver("CBC"), "CBC"
    if solver is None:
        raise RuntimeError("OR-Tools has neither SCIP nor CBC")
    solver.SetNumThreads(1)
    solver.SetTimeLimit(int(math.ceil(time_limit_s * 1000)))
    if name == "SCIP":
        # CPU clock: the time limit (a safety net) then does not fire early on a busy machine.
        solver.SetSolverSpecificParametersAsString(
            f"limits/nodes = {node_limit}\ntiming/clocktype = 1\n"
        )
    x = [solver.BoolVar(f"x{c}") for c in range(sub.shape[0])]
    for row in range(sub.shape[1]):
        constraint = solver.RowConstraint(1.0, solver.infinity(), "")
        for c in np.flatnonzero(sub[:, row]):
            constraint.SetCoefficient(x[c], 1.0)
    objective = solver.Objective()
    for var in x:
        objective.SetCoefficient(var, 1.0)
    objective.SetMinimization()
    hinted = set(hint.tolist())
    solver.SetHint(x, [1.0 if c in hinted else 0.0 for c in range(len(x))])
    params = pywraplp.MPSolverParameters()
    params.SetDoubleParam(params.RELATIVE_MIP_GAP, 0.0)
    code = solver.Solve(params)
    status = {getattr(pywraplp.Solver, name): name for name in _STATUS_NAMES}.get(code, str(code))
    if code not in (pywraplp.Solver.OPTIMAL, pywraplp.Solver.FEASIBLE):
        return None, name, status, 0.0
    picked = np.array([c for c, var in enumerate(x) if var.solution_value() > 0.5], dtype=np.int64)
    bound = float(objective.BestBound()) if code == pywraplp.Solver.FEASIBLE else float(len(picked))
    return picked, name, status, bound


def _nearest_centroid(time_s: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Zone of every node: nearest centroid by time_s[centroid, node], ties to the lowest zone."""
    n = time_s.shape[0]
    if centroids.size == 0:
        return np.full(n, -1, dtype=np.int32)
    times = time_s[centroids]
    zone = np.argmin(times, axis=0).astype(np.int32)  # argmin takes the first of equal minima
    zone[~np.isfinite(times[zone, np.arange(n)])] = -1
    zone[centroids] = np.arange(centroids.size, dtype=np.int32)  # even on a zero-time tie
    return zone


def centroid_times(time_s: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    times = np.array(time_s[np.ix_(centroids, centroids)], dtype=np.float32)
    np.fill_diagonal(times, 0.0)
    return times


_META = ("max_wait_s", "solver", "status", "optimal", "objective_bound")
_ARRAYS = ("centroids", "zone_of_node", "centroid_time_s", "access", "labels")


def _to_arrays(zoning: Zoning) -> dict[str, np.ndarray]:
    out = {name: getattr(zoning, name) for name in _ARRAYS}
    out.update({name: np.asarray(getattr(zoning, name)) for name in _META})
    return out


def _from_arrays(arrays: dict[str, np.ndarray]) -> Zoning | None:
    """A Zoning from cached arrays; None when an entry is missing or inconsistent."""
    try:
        return Zoning(
            **{name: arrays[name] for name in _ARRAYS},
            max_wait_s=float(arrays["max_wait_s"]),
            solver=str(arrays["solver"]),
            status=str(arrays["status"]),
            optimal=bool(arrays["optimal"]),
            objective_bound=float(arrays["objective_bound"]),
        )
    except (KeyError, ValueError, TypeError):
        return None
