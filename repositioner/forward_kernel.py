"""The forward simulation's loop, compiled (numba): the fleet as rows of arrays, advanced in place.

`repositioner.forward_sim` states the rules (its module docstring) and builds the inputs; this
module runs Algorithm 1's loop over one sample's requests without leaving compiled code. A row
per vehicle (real ones first, then the hypothetical ones in the order they are opened):
  - `nodes`, `pick_of`, `floats` (see `services.schedule_kernel`) and `rids` (request id per stop)
    of its remaining schedule, `lens` stops long;
  - `times` (3, stop): arrival, begin, departure of every remaining stop, as timed from the plan
    (`plan_node` at `plan_time`) the schedule was last planned from; dropping begun stops keeps
    the others' times;
  - `pos_node`, `pos_time`: the planning position at step `stamp`; `load`, `cap`, `free_s` (when
    the schedule last became empty), `end_s` (departure from the last stop, else `pos_time`).
Every stop dropped from a row is logged (row, node, request id, pick-up?) in order, so the
hypothetical vehicles' whole schedules can be rebuilt. Insertion and the best vehicle are
`services.schedule_kernel`'s (the one implementation of the timing and of eq. 5), or under the
distance-and-user-times objective `services.objective`'s.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from services.objective import SYSTEM_TIME, best_vehicle_cost_kernel
from services.schedule_kernel import (
    F_DEADLINE,
    F_LATEST,
    F_MAX_RIDE,
    F_RQ_TIME,
    ONBOARD,
    PICKUP,
    TIME_EPS_S,
    best_insertion_kernel,
    best_vehicle_kernel,
    stop_times_kernel,
)


@njit(cache=True)
def _widen(arr, stops):
    """A (rows, stops) copy of a 2-D int array, zero-padded."""
    out = np.zeros((arr.shape[0], stops), dtype=arr.dtype)
    out[:, : arr.shape[1]] = arr
    return out


@njit(cache=True)
def _widen_floats(arr, stops):
    out = np.zeros((arr.shape[0], stops, arr.shape[2]), dtype=arr.dtype)
    out[:, : arr.shape[1]] = arr
    return out


@njit(cache=True)
def _widen_times(arr, stops):
    out = np.zeros((arr.shape[0], arr.shape[1], stops), dtype=arr.dtype)
    out[:, :, : arr.shape[2]] = arr
    return out


@njit(cache=True)
def _retime(v, nodes, pick_of, floats, times, lens, tt, n, boarding_s, plan_node, plan_time):
    m = lens[v]
    times[v, :, :m] = stop_times_kernel(
        plan_node[v], plan_time[v], nodes[v, :m], pick_of[v, :m], floats[v, :m], tt, n, boarding_s
    )


@njit(cache=True)
def _drop_begun(v, t, st, log, n_log):
    """Drop the groups of same-node stops of row v whose service began by t; log them."""
    nodes, pick_of, floats, rids, times, lens, plan_node, plan_time, load, free_s = st
    m = lens[v]
    i = 0
    while i < m and times[v, 1, i] <= t:
        g = i + 1
        while g < m and nodes[v, g] == nodes[v, i]:
            g += 1
        i = g
    if i == 0:
        return n_log
    log_row, log_node, log_rid, log_pick = log
    for k in range(i):
        log_row[n_log] = v
        log_node[n_log] = nodes[v, k]
        log_rid[n_log] = rids[v, k]
        log_pick[n_log] = pick_of[v, k] == PICKUP
        n_log += 1
        load[v] += 1 if pick_of[v, k] == PICKUP else -1
    for k in range(i, m):  # a dropped pick-up's request is on board, with its deadline
        p = pick_of[v, k]
        if p >= 0 and p < i:
            floats[v, k, F_DEADLINE] = times[v, 2, p] + floats[v, k, F_MAX_RIDE]
            floats[v, k, F_MAX_RIDE] = 0.0
            pick_of[v, k] = ONBOARD
        elif p >= i:
            pick_of[v, k] = p - i
    plan_node[v] = nodes[v, i - 1]
    plan_time[v] = times[v, 2, i - 1]
    rest = m - i
    nodes[v, :rest] = nodes[v, i:m].copy()
    pick_of[v, :rest] = pick_of[v, i:m].copy()
    floats[v, :rest] = floats[v, i:m].copy()
    rids[v, :rest] = rids[v, i:m].copy()
    times[v, :, :rest] = times[v, :, i:m].copy()
    lens[v] = rest
    if rest == 0:
        free_s[v] = plan_time[v]
    return n_log


@njit(cache=True)
def _advance(v, t, st, pos_node, pos_time, end_s, stamp, log, n_log, tt, n, predecessor):
    """Drop the stops begun by t and set row v's planning position at t."""
    if stamp[v] == t:
        return n_log
    stamp[v] = t
    n_log = _drop_begun(v, t, st, log, n_log)
    nodes, pick_of, floats, rids, times, lens, plan_node, plan_time, load, free_s = st
    a = plan_node[v]
    if lens[v] == 0 or plan_time[v] >= t:
        pos_node[v] = a
        pos_time[v] = plan_time[v] if plan_time[v] >= t else t
    elif times[v, 0, 0] <= t:  # waiting at the next stop for its request time
        pos_node[v] = nodes[v, 0]
        pos_time[v] = t
    else:  # driving: the first node on the fastest path it reaches at or after t
        b = nodes[v, 0]
        count = 1
        node = b
        while node != a:
            node = predecessor[a, node]
            if node < 0:
                raise ValueError("no path between a vehicle's position and its next stop")
            count += 1
        path = np.empty(count, np.int64)  # a -> b
        node = b
        for q in range(count - 1, -1, -1):
            path[q] = node
            node = predecessor[a, node] if q > 0 else node
        for q in range(count):
            arrive = plan_time[v] + np.float64(tt[a * n + path[q]])
            if arrive >= t:
                pos_node[v] = path[q]
                pos_time[v] = arrive
                break
    end_s[v] = times[v, 2, lens[v] - 1] if lens[v] > 0 else pos_time[v]
    return n_log


@njit(cache=True)
def _insert(v, i, j, r, rq, st):
    """Row v's schedule with request r's pick-up before stop i and drop-off before stop j."""
    nodes, pick_of, floats, rids, times, lens, plan_node, plan_time, load, free_s = st
    q_id, q_time, q_origin, q_dest, q_latest, q_max_ride = rq
    m = lens[v]
    for k in range(m - 1, -1, -1):  # move the original stops to their new places
        to = k + (1 if k >= i else 0) + (1 if k >= j else 0)
        p = pick_of[v, k]
        if p >= 0:
            p = p + (1 if p >= i else 0) + (1 if p >= j else 0)
        nodes[v, to] = nodes[v, k]
        pick_of[v, to] = p
        floats[v, to] = floats[v, k]
        rids[v, to] = rids[v, k]
    nodes[v, i] = q_origin[r]
    pick_of[v, i] = PICKUP
    rids[v, i] = q_id[r]
    floats[v, i, F_RQ_TIME] = q_time[r]
    floats[v, i, F_LATEST] = q_latest[r]
    floats[v, i, F_MAX_RIDE] = 0.0
    floats[v, i, F_DEADLINE] = 0.0
    nodes[v, j + 1] = q_dest[r]
    pick_of[v, j + 1] = i
    rids[v, j + 1] = q_id[r]
    floats[v, j + 1, F_RQ_TIME] = q_time[r]  # the objective's user time (timing ignores it)
    floats[v, j + 1, F_LATEST] = 0.0
    floats[v, j + 1, F_MAX_RIDE] = q_max_ride[r]
    floats[v, j + 1, F_DEADLINE] = 0.0
    lens[v] = m + 2


@njit(cache=True)
def run_sample_kernel(
    st,
    pos_node,
    pos_time,
    cap,
    end_s,
    real,
    rq,
    step_t,
    centroid_of_node,
    capacity_seats,
    tt,
    n,
    boarding_s,
    predecessor,
    log_size,
    objective,
    dist,
):
    """Algorithm 1's loop over the sampled requests `rq` (in order), starting from `real` rows.

    `objective` is (code, value of time, distance cost) of `services.objective` with `dist` its
    distance table: the best vehicle under eq. 5 is `best_vehicle_kernel`'s, else
    `best_vehicle_cost_kernel`'s. Returns (state, rows used, pooled count, the stop log and its
    length)."""
    obj_code, vot, dc = objective
    nodes, pick_of, floats, rids, times, lens, plan_node, plan_time, load, free_s = st
    q_id, q_time, q_origin, q_dest, q_latest, q_max_ride = rq
    stamp = np.full(pos_node.shape[0], -np.inf)
    log = (
        np.empty(log_size, np.int64),
        np.empty(log_size, np.int64),
        np.empty(log_size, np.int64),
        np.empty(log_size, np.bool_),
    )
    n_log = 0
    rows = real
    pooled = 0
    cand = np.empty(pos_node.shape[0], np.int64)
    empty_i = np.empty(0, np.int64)
    empty_f = np.empty((0, 4), np.float64)
    for r in range(q_id.shape[0]):
        t = step_t[r]
        latest = q_latest[r] + TIME_EPS_S
        origin = q_origin[r]
        c = 0
        for v in range(rows):  # reachability pre-filter on the positions as they stand
            if pos_time[v] + np.float64(tt[pos_node[v] * n + origin]) <= latest:
                cand[c] = v
                c += 1
        for k in range(c):
            n_log = _advance(
                cand[k], t, st, pos_node, pos_time, end_s, stamp, log, n_log, tt, n, predecessor
            )
        if obj_code == SYSTEM_TIME:
            best, bi, bj = best_vehicle_kernel(
                cand[:c], pos_node, pos_time, load, cap, end_s, lens, nodes, pick_of, floats,
                origin, q_dest[r], q_time[r], q_latest[r], q_max_ride[r], tt, n, boarding_s,
            )  # fmt: skip
        else:
            best, bi, bj = best_vehicle_cost_kernel(
                obj_code, vot, dc, cand[:c], pos_node, pos_time, load, cap, end_s, lens, nodes,
                pick_of, floats, origin, q_dest[r], q_time[r], q_latest[r], q_max_ride[r], tt,
                dist, n, boarding_s,
            )  # fmt: skip
        if best >= 0:
            if lens[best] + 2 > nodes.shape[1]:
                wide = 2 * nodes.shape[1]
                nodes, pick_of = _widen(nodes, wide), _widen(pick_of, wide)
                floats, rids = _widen_floats(floats, wide), _widen(rids, wide)
                times = _widen_times(times, wide)
                st = (nodes, pick_of, floats, rids, times, lens, plan_node, plan_time, load, free_s)
            plan_node[best] = pos_node[best]
            plan_time[best] = pos_time[best]
            _insert(best, bi, bj, r, rq, st)
            _retime(best, nodes, pick_of, floats, times, lens, tt, n, boarding_s, plan_node,
                    plan_time)  # fmt: skip
            end_s[best] = times[best, 2, lens[best] - 1]
            if best < real:
                pooled += 1
            continue
        u = rows  # a new hypothetical vehicle at the centroid of the origin's zone
        rows += 1
        start = centroid_of_node[origin]
        for attempt in range(2):
            i, j, _ = best_insertion_kernel(
                start, q_time[r], 0, capacity_seats, empty_i, empty_i, empty_f, origin,
                q_dest[r], q_time[r], q_latest[r], q_max_ride[r], tt, n, boarding_s,
            )  # fmt: skip
            if i >= 0 or attempt == 1:
                break
            start = origin
        plan_node[u], plan_time[u], pos_node[u], pos_time[u] = start, q_time[r], start, q_time[r]
        load[u], cap[u], free_s[u], stamp[u], lens[u] = 0, capacity_seats, q_time[r], t, 0
        end_s[u] = q_time[r]
        if i >= 0:
            _insert(u, 0, 0, r, rq, st)
            _retime(u, nodes, pick_of, floats, times, lens, tt, n, boarding_s, plan_node,
                    plan_time)  # fmt: skip
            end_s[u] = times[u, 2, 1]
    return st, rows, pooled, log, n_log
