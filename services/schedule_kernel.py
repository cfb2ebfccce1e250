"""Compiled schedule kernels: stop timing and best insertion on plain arrays (numba).

The one implementation of the timing rules of `services.schedules` (which converts schedules to
the arrays below and back). A schedule of m stops is a struct of arrays (`ScheduleArrays` there):
  - `nodes` int64 (m,): the stop's node;
  - `pick_of` int64 (m,): PICKUP (-2) for a pick-up; for a drop-off the index of its request's
    pick-up in the schedule, or ONBOARD (-1) if the request is on board already;
  - `floats` float64 (m, 4): per stop the request time (pick-ups), latest pick-up (pick-ups),
    max ride time (drop-offs after a pick-up in the schedule), ride deadline (on-board drop-offs).
Travel times `tt` are the flat (n * n) table, float32 (or float64 in tests); every sum is a float64
sum in the same order as the arithmetic the world drives by, so planner and world agree to the bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from services import step_clock

step_clock.install()  # every kernel module imports this one: its compiling is left out of steps

PICKUP = -2
ONBOARD = -1
F_RQ_TIME, F_LATEST, F_MAX_RIDE, F_DEADLINE = 0, 1, 2, 3

TIME_EPS_S = 1e-3
"""Tolerance on deadlines: float32 travel times do not add up exactly along a path."""


@njit(cache=True)
def _step(node, t, arrival, begin, at_stop, stop_node, is_pickup, rq_time, tt, n, boarding_s):
    """Serve one stop after leaving `node` at `t`: (arrival, begin, departure) at the stop.

    A pick-up's service waits for its request time. With `at_stop` (the vehicle is at a stop, not
    at its start position) and the same node, the stop is served together with the previous one:
    same arrival, no extra boarding.
    """
    if at_stop and stop_node == node:
        if is_pickup and begin < rq_time:
            return arrival, rq_time, rq_time + boarding_s
        return arrival, begin, t
    arrival = t + tt[node * n + stop_node]
    if is_pickup and arrival < rq_time:
        begin = rq_time
    else:
        begin = arrival
    return arrival, begin, begin + boarding_s


@njit(cache=True)
def stop_times_kernel(node0, t0, nodes, pick_of, floats, tt, n, boarding_s):
    """(arrival, begin, departure) float64 arrays of every stop, driven from `node0` at `t0`."""
    m = nodes.shape[0]
    out = np.empty((3, m), dtype=np.float64)
    node = node0
    t = arrival = begin = t0
    at_stop = False
    for k in range(m):
        arrival, begin, t = _step(
            node,
            t,
            arrival,
            begin,
            at_stop,
            nodes[k],
            pick_of[k] == PICKUP,
            floats[k, F_RQ_TIME],
            tt,
            n,
            boarding_s,
        )
        node = nodes[k]
        at_stop = True
        out[0, k] = arrival
        out[1, k] = begin
        out[2, k] = t
    return out


@njit(cache=True)
def _serve_original(k, walk, load, cap, dep, nodes, pick_of, floats, tt, n, boarding_s):
    """Serve original stop k from the walk state: (new walk state, load, feasible).

    `dep[p]` must hold this walk's departure from every original pick-up p < k; a pick-up served
    here writes its own."""
    node, t, arrival, begin = walk
    is_pickup = pick_of[k] == PICKUP
    arrival, begin, t = _step(
        node, t, arrival, begin, True, nodes[k], is_pickup, floats[k, F_RQ_TIME], tt, n, boarding_s
    )
    state = (nodes[k], t, arrival, begin)
    if is_pickup:
        if begin > floats[k, F_LATEST] + TIME_EPS_S:
            return state, load, False
        dep[k] = t
        return state, load + 1, load + 1 <= cap
    p = pick_of[k]
    deadline = floats[k, F_DEADLINE] if p == ONBOARD else dep[p] + floats[k, F_MAX_RIDE]
    return state, load - 1, arrival <= deadline + TIME_EPS_S


@njit(cache=True)
def best_insertion_kernel(
    node0,
    t0,
    load0,
    cap,
    nodes,
    pick_of,
    floats,
    origin,
    destination,
    rq_time,
    latest_pickup_s,
    max_ride_time_s,
    tt,
    n,
    boarding_s,
):
    """(i, j, end) of the feasible insertion ending earliest, or (-1, -1, inf) if none.

    The pick-up goes before original stop i, the drop-off before original stop j >= i (after the
    pick-up). Ties go to the earliest positions. The schedule itself must be feasible.
    """
    m = nodes.shape[0]
    orig = stop_times_kernel(node0, t0, nodes, pick_of, floats, tt, n, boarding_s)
    dep = np.empty(m, dtype=np.float64)
    best_end = np.inf
    best_i = best_j = -1
    latest = latest_pickup_s + TIME_EPS_S
    # the prefix: the vehicle served original stops 0..i-1 (their original timing)
    p_node, p_t, p_arr, p_beg, p_load = node0, t0, t0, t0, load0
    for i in range(m + 1):
        if i > 0:
            k = i - 1
            is_pickup = pick_of[k] == PICKUP
            p_arr, p_beg, p_t = _step(
                p_node,
                p_t,
                p_arr,
                p_beg,
                k > 0,
                nodes[k],
                is_pickup,
                floats[k, F_RQ_TIME],
                tt,
                n,
                boarding_s,
            )
            p_node = nodes[k]
            if is_pickup:
                p_load += 1
                dep[k] = p_t
            else:
                p_load -= 1
        if p_load >= cap:
            continue
        w_arr, w_beg, w_t = _step(
            p_node, p_t, p_arr, p_beg, i > 0, origin, True, rq_time, tt, n, boarding_s
        )
        if w_beg > latest:
            break  # later positions reach the origin no earlier (triangle inequality)
        walk = (origin, w_t, w_arr, w_beg)
        w_load = p_load + 1
        pick_dep = w_t
        for j in range(i, m + 1):
            node, t, arrival, begin = walk
            x_arr, x_beg, x_t = _step(
                node, t, arrival, begin, True, destination, False, 0.0, tt, n, boarding_s
            )
            if not x_arr <= pick_dep + max_ride_time_s + TIME_EPS_S:
                break  # a later drop-off arrives no earlier
            if x_t < best_end:
                end = _finish(
                    (destination, x_t, x_arr, x_beg),
                    w_load - 1,
                    cap,
                    j,
                    orig,
                    dep,
                    nodes,
                    pick_of,
                    floats,
                    tt,
                    n,
                    boarding_s,
                )
                if end < best_end:
                    best_end, best_i, best_j = end, i, j
            if j == m:
                break
            walk, w_load, ok = _serve_original(
                j, walk, w_load, cap, dep, nodes, pick_of, floats, tt, n, boarding_s
            )
            if not ok:
                break
    return best_i, best_j, best_end


@njit(cache=True)
def _finish(walk, load, cap, j, orig, dep, nodes, pick_of, floats, tt, n, boarding_s):
    """Serve the original stops j.. after the new drop-off: the end time, inf if infeasible.

    Stops early once the vehicle is back on its original timing: from there on the original,
    feasible schedule is unchanged (pick-ups served later only loosen ride-time deadlines).
    """
    m = nodes.shape[0]
    t = walk[1]
    for k in range(j, m):
        walk, load, ok = _serve_original(
            k, walk, load, cap, dep, nodes, pick_of, floats, tt, n, boarding_s
        )
        if not ok:
            return np.inf
        t, begin = walk[1], walk[3]
        if t == orig[2, k] and begin == orig[1, k]:
            return orig[2, m - 1]
    return t


@njit(cache=True)
def best_vehicle_kernel(
    candidates,
    pos_node,
    pos_time,
    load,
    cap,
    end_s,
    lens,
    nodes,
    pick_of,
    floats,
    origin,
    destination,
    rq_time,
    latest_pickup_s,
    max_ride_time_s,
    tt,
    n,
    boarding_s,
):
    """(vehicle, i, j) of the best insertion over `candidates` (in their order), or (-1, -1, -1).

    A fleet is stored row by row: vehicle v plans from `pos_node[v]` at `pos_time[v]` with
    `load[v]` on board and its schedule in row v of `nodes`, `pick_of`, `floats` (the first
    `lens[v]` entries); it is free at `end_s[v]`. The best insertion lengthens its vehicle's
    schedule least (new end − `end_s`); ties go to the earlier candidate. Vehicles that cannot
    reach the origin by the latest pick-up are skipped.
    """
    latest = latest_pickup_s + TIME_EPS_S
    best_inc = np.inf
    best_v = best_i = best_j = -1
    for c in range(candidates.shape[0]):
        v = candidates[c]
        if pos_time[v] + tt[pos_node[v] * n + origin] > latest:
            continue
        m = lens[v]
        i, j, end = best_insertion_kernel(
            pos_node[v],
            pos_time[v],
            load[v],
            cap[v],
            nodes[v, :m],
            pick_of[v, :m],
            floats[v, :m],
            origin,
            destination,
            rq_time,
            latest_pickup_s,
            max_ride_time_s,
            tt,
            n,
            boarding_s,
        )
        if i < 0:
            continue
        inc = end - end_s[v]
        if inc < best_inc:
            best_inc, best_v, best_i, best_j = inc, v, i, j
    return best_v, best_i, best_j
