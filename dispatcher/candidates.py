"""Grade-1 candidates of every vehicle at once: which pool requests it reaches in time (numpy).

For each vehicle, the requests of the pool whose pick-up it can begin by their latest pick-up
(driving straight from its planning position, `bundles.reach_s`), the `limit` nearest by that
time (ties by id), plus the vehicle's `always` requests; sorted by id. One (vehicles × pool)
table per batch instead of a Python loop over every pair.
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
    origin = np.array([r.origin for r in pool], dtype=np.int64)
    time_s = np.array([r.time_s for r in pool], dtype=np.float64)
    latest_s = np.array([r.latest_pickup_s for r in pool], dtype=np.float64) + TIME_EPS_S
    ids = np.array([r.id for r in pool], dtype=np.int64)
    v_node = np.array([v.node for v in vehicles], dtype=np.int64)
    v_time = np.array([v.time_s for v in vehicles], dtype=np.float64)
    tt = timing.tt_array[v_node[:, None] * timing.node_count + origin[None, :]]
    arrival = v_time[:, None] + tt.astype(np.float64)  # float64 sums, as `reach_s`
    reach = np.where(arrival >= time_s[None, :], arrival, time_s[None, :])
    ok = reach <= latest_s[None, :]
    counts = ok.sum(axis=1)
    out: list[tuple[Request, ...]] = []
    bound: list[bool] = []
    for k, extra in enumerate(always):
        keep = {r.id: r for r in extra}
        room = max(0, limit - len(keep))
        left_out = False
        if counts[k]:
            idx = np.flatnonzero(ok[k])
            if keep:
                idx = idx[~np.isin(ids[idx], list(keep))]
            left_out = len(idx) > room
            if room:
                order = idx[np.lexsort((ids[idx], reach[k, idx]))][:room]
                for i in order.tolist():
                    keep[pool[i].id] = pool[i]
        out.append(tuple(keep[rid] for rid in sorted(keep)))
        bound.append(left_out)
    return out, bound
