"""Grade-1 candidates of every vehicle at once: which pool requests it reaches in time (numpy).

For each vehicle, the requests of the pool whose pick-up it can begin by their latest pick-up
(driving straight from its planning position, `bundles.reach_s`), the `limit` nearest by that
time (ties by id), plus the vehicle's `always` requests; sorted by id. One (vehicles × pool)
table per batch instead of a Python loop over every pair, and the nearest ones of every vehicle
picked with one sort of that table (a vehicle's rank of each request; no loop over vehicles but
for building the lists).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.domain import Request, VehiclePlan
from services.schedules import TIME_EPS_S, Timing


def candidate_lists(
    vehicles: Sequence[VehiclePlan],
    pool: Sequence[Request],
    timing: Timing,
    *,
    limit: int,
    always: Sequence[Sequence[Request]] | None = None,
) -> list[tuple[Request, ...]]:
    """The candidates of each vehicle (see the module docstring), in the order of `vehicles`."""
    return capped_candidate_lists(vehicles, pool, timing, limit=limit, always=always)[0]


def capped_candidate_lists(
    vehicles: Sequence[VehiclePlan],
    pool: Sequence[Request],
    timing: Timing,
    *,
    limit: int,
    always: Sequence[Sequence[Request]] | None = None,
) -> tuple[list[tuple[Request, ...]], list[bool]]:
    """`candidate_lists`, and per vehicle whether the cap left a reachable request out."""
    if always is None:
        always = [()] * len(vehicles)
    if not pool or not vehicles:
        return [tuple(sorted(a, key=lambda r: r.id)) for a in always], [False] * len(always)
    n_v, n_p = len(vehicles), len(pool)
    by_id = sorted(range(n_p), key=lambda i: pool[i].id)  # columns in id order (stable)
    pool = [pool[i] for i in by_id]
    origin = np.array([r.origin for r in pool], dtype=np.int64)
    time_s = np.array([r.time_s for r in pool], dtype=np.float64)
    latest_s = np.array([r.latest_pickup_s for r in pool], dtype=np.float64) + TIME_EPS_S
    v_node = np.array([v.node for v in vehicles], dtype=np.int64)
    v_time = np.array([v.time_s for v in vehicles], dtype=np.float64)
    timing.need(v_node)
    tt = timing.tt_array[v_node[:, None] * timing.node_count + origin[None, :]]
    arrival = v_time[:, None] + tt.astype(np.float64)  # float64 sums, as `reach_s`
    reach = np.where(arrival >= time_s[None, :], arrival, time_s[None, :])
    ok = reach <= latest_s[None, :]
    # a vehicle's `always` requests are kept anyway: they take room, not a nearest place
    keeps = [{r.id: r for r in extra} for extra in always]
    room = np.array([max(0, limit - len(keep)) for keep in keeps], dtype=np.int64)
    if any(keeps):
        column = {r.id: j for j, r in enumerate(pool)}
        at = [(k, column[rid]) for k, keep in enumerate(keeps) for rid in keep if rid in column]
        if at:
            rows_cols = np.array(at, dtype=np.int64)
            ok[rows_cols[:, 0], rows_cols[:, 1]] = False
    left_out = ok.sum(axis=1) > room
    # each vehicle's reachable requests ranked by arrival, ties by id (the column order): the
    # first `room` are kept
    order = np.argsort(np.where(ok, reach, np.inf), axis=1, kind="stable")
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.broadcast_to(np.arange(n_p), (n_v, n_p)), axis=1)
    rows, cols = np.nonzero(ok & (rank < room[:, None]))  # row by row, each in id order
    picked = [pool[i] for i in cols.tolist()]
    ends = np.searchsorted(rows, np.arange(1, n_v + 1)).tolist()
    out: list[tuple[Request, ...]] = []
    lo = 0
    for k, keep in enumerate(keeps):
        hi = ends[k]
        if keep:
            keep.update((r.id, r) for r in picked[lo:hi])
            out.append(tuple(keep[rid] for rid in sorted(keep)))
        else:
            out.append(tuple(picked[lo:hi]))
        lo = hi
    return out, left_out.tolist()
