"""The schedule objective: the paper's eq. 5 (system time) or FleetPy's distance and user times.

  - `system-time` (eq. 5, the default): a schedule's value is its duration, end − start time, in
    seconds; a bundle's is that minus π (`ServiceParams.assignment_reward_s`) per request.
  - `distance-and-user-times`: FleetPy's pooling objective `distance_and_user_times_man`
    (TUM-VT/FleetPy, src/fleetctrl/pooling/objectives.py): distance cost × metres driven from the
    planning position + value of time × Σ over the schedule's requests of (drop-off arrival −
    request time), waiting and riding time counted alike; its units are FleetPy's, cents per metre
    and cents per second (defaults 0.0694 ct/m and 0.45833 ct/s, FleetPy's example and Chicago
    study values). A bundle's value subtracts the assignment reward per request, FleetPy's
    default rule: 10 ** ceil(log10(100 km × distance cost + 2 h × value of time)) cents
    (1e5 ct for the defaults), which makes serving one more request always worth it.

Both are minimised. Constant parts (an on-board request's time already spent) are the same for
every schedule of one vehicle, so they never change a choice. The compiled pieces
(`schedule_cost`, `best_insertion_cost_kernel`, `best_vehicle_cost_kernel`) take the objective as
a code and two weights; the system-time objective keeps the kernels of `services.schedule_kernel`
(the fast path) and this module only adds what the cost objective needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from services.objective_names import (
    DISTANCE_AND_USER_TIMES,
    FLEETPY_DISTANCE_COST_CT_PER_M,
    FLEETPY_MAX_DELAY_S,
    FLEETPY_MAX_DISTANCE_M,
    FLEETPY_VALUE_OF_TIME_CT_PER_S,
    OBJECTIVES,
    SYSTEM_TIME,
)
from services.schedule_kernel import (
    F_DEADLINE,
    F_LATEST,
    F_MAX_RIDE,
    F_RQ_TIME,
    ONBOARD,
    PICKUP,
    TIME_EPS_S,
    stop_times_kernel,
)


@dataclass(frozen=True, slots=True)
class Objective:
    """Which objective rates schedules, and its weights (unused by system-time)."""

    code: int = SYSTEM_TIME
    value_of_time_ct_per_s: float = FLEETPY_VALUE_OF_TIME_CT_PER_S
    distance_cost_ct_per_m: float = FLEETPY_DISTANCE_COST_CT_PER_M

    def __post_init__(self) -> None:
        if self.code not in (SYSTEM_TIME, DISTANCE_AND_USER_TIMES):
            raise ValueError(f"objective code {self.code} is unknown")
        for name in ("value_of_time_ct_per_s", "distance_cost_ct_per_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} {value} must be a number >= 0")
        if self.code == DISTANCE_AND_USER_TIMES and not (
            self.value_of_time_ct_per_s > 0 or self.distance_cost_ct_per_m > 0
        ):
            raise ValueError("distance-and-user-times needs a value of time or distance cost > 0")

    @staticmethod
    def named(name: str, **weights: float) -> Objective:
        if name not in OBJECTIVES:
            raise ValueError(f"objective {name!r} is unknown; choose one of {list(OBJECTIVES)}")
        return Objective(OBJECTIVES.index(name), **weights)

    @property
    def name(self) -> str:
        return OBJECTIVES[self.code]

    @property
    def is_system_time(self) -> bool:
        return self.code == SYSTEM_TIME

    def reward_per_request(self, assignment_reward_s: float) -> float:
        """The assignment reward in this objective's units (π of eq. 5 for system-time)."""
        if self.is_system_time:
            return assignment_reward_s
        worst = (
            FLEETPY_MAX_DISTANCE_M * self.distance_cost_ct_per_m
            + FLEETPY_MAX_DELAY_S * self.value_of_time_ct_per_s
        )
        return float(10.0 ** math.ceil(math.log10(worst)))


SYSTEM_TIME_OBJECTIVE = Objective()


@njit(cache=True)
def schedule_cost(code, vot, dc, node0, t0, times, nodes, pick_of, floats, dist, n):
    """The objective's value of a timed schedule (without the assignment reward).

    `times` is `stop_times_kernel`'s output for (`nodes`, `pick_of`, `floats`) driven from
    `node0` at `t0`; a drop-off's row holds its request time in column F_RQ_TIME
    (`ScheduleArrays.of`)."""
    m = nodes.shape[0]
    if code == SYSTEM_TIME:
        return times[2, m - 1] - t0 if m > 0 else 0.0
    metres = 0.0
    user_s = 0.0
    node = node0
    for k in range(m):
        metres += dist[node * n + nodes[k]]
        node = nodes[k]
        if pick_of[k] != PICKUP:
            user_s += times[0, k] - floats[k, F_RQ_TIME]
    return dc * metres + vot * user_s


@njit(cache=True)
def feasible_kernel(times, load0, cap, pick_of, floats):
    """The feasibility rules of `services.schedules` on a timed schedule (pick_of indexes it)."""
    m = pick_of.shape[0]
    load = load0
    for k in range(m):
        p = pick_of[k]
        if p == PICKUP:
            if times[1, k] > floats[k, F_LATEST] + TIME_EPS_S:
                return False
            load += 1
            if load > cap:
                return False
        else:
            if p == ONBOARD:
                deadline = floats[k, F_DEADLINE]
            else:
                deadline = times[2, p] + floats[k, F_MAX_RIDE]
            if times[0, k] > deadline + TIME_EPS_S:
                return False
            load -= 1
    return True


@njit(cache=True)
def _inserted_arrays(i, j, nodes, pick_of, floats, origin, destination, rq_time, latest, ride):
    """The arrays with the new pick-up before original stop i and drop-off before stop j."""
    m = nodes.shape[0]
    out_nodes = np.empty(m + 2, dtype=np.int64)
    out_pick = np.empty(m + 2, dtype=np.int64)
    out_floats = np.zeros((m + 2, 4), dtype=np.float64)
    q = 0
    for k in range(m + 1):
        if k == i:
            out_nodes[q] = origin
            out_pick[q] = PICKUP
            out_floats[q, F_RQ_TIME] = rq_time
            out_floats[q, F_LATEST] = latest
            q += 1
        if k == j:
            out_nodes[q] = destination
            out_pick[q] = i
            out_floats[q, F_RQ_TIME] = rq_time
            out_floats[q, F_MAX_RIDE] = ride
            q += 1
        if k < m:
            out_nodes[q] = nodes[k]
            p = pick_of[k]
            if p >= 0:
                p += (1 if p >= i else 0) + (1 if p >= j else 0)
            out_pick[q] = p
            for c in range(4):
                out_floats[q, c] = floats[k, c]
            q += 1
    return out_nodes, out_pick, out_floats


@njit(cache=True)
def best_insertion_cost_kernel(
    code,
    vot,
    dc,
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
    dist,
    n,
    boarding_s,
):
    """(i, j, end, cost) of the feasible insertion of least objective `cost`, or
    (-1, -1, inf, inf). Positions as `best_insertion_kernel`'s; ties go to the earliest."""
    m = nodes.shape[0]
    best_cost = np.inf
    best_end = np.inf
    best_i = best_j = -1
    for i in range(m + 1):
        late = False
        for j in range(i, m + 1):
            a_nodes, a_pick, a_floats = _inserted_arrays(
                i,
                j,
                nodes,
                pick_of,
                floats,
                origin,
                destination,
                rq_time,
                latest_pickup_s,
                max_ride_time_s,
            )
            times = stop_times_kernel(node0, t0, a_nodes, a_pick, a_floats, tt, n, boarding_s)
            if times[1, i] > latest_pickup_s + TIME_EPS_S:
                late = True  # later positions reach the origin no earlier
                break
            if times[0, j + 1] > times[2, i] + max_ride_time_s + TIME_EPS_S:
                break  # a later drop-off arrives no earlier
            if not feasible_kernel(times, load0, cap, a_pick, a_floats):
                continue
            cost = schedule_cost(
                code, vot, dc, node0, t0, times, a_nodes, a_pick, a_floats, dist, n
            )
            if cost < best_cost:
                best_cost, best_end, best_i, best_j = cost, times[2, m + 1], i, j
        if late:
            break
    return best_i, best_j, best_end, best_cost


@njit(cache=True)
def best_vehicle_cost_kernel(
    code,
    vot,
    dc,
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
    dist,
    n,
    boarding_s,
):
    """`best_vehicle_kernel` (fleet rows likewise; `end_s` unused) where the best insertion
    raises its vehicle's objective value least; ties go to the earlier candidate."""
    latest = latest_pickup_s + TIME_EPS_S
    best_inc = np.inf
    best_v = best_i = best_j = -1
    for c in range(candidates.shape[0]):
        v = candidates[c]
        if pos_time[v] + tt[pos_node[v] * n + origin] > latest:
            continue
        m = lens[v]
        v_nodes, v_pick, v_floats = nodes[v, :m], pick_of[v, :m], floats[v, :m]
        i, j, _end, cost = best_insertion_cost_kernel(
            code,
            vot,
            dc,
            pos_node[v],
            pos_time[v],
            load[v],
            cap[v],
            v_nodes,
            v_pick,
            v_floats,
            origin,
            destination,
            rq_time,
            latest_pickup_s,
            max_ride_time_s,
            tt,
            dist,
            n,
            boarding_s,
        )
        if i < 0:
            continue
        times = stop_times_kernel(
            pos_node[v], pos_time[v], v_nodes, v_pick, v_floats, tt, n, boarding_s
        )
        now = schedule_cost(
            code, vot, dc, pos_node[v], pos_time[v], times, v_nodes, v_pick, v_floats, dist, n
        )
        inc = cost - now
        if inc < best_inc:
            best_inc, best_v, best_i, best_j = inc, v, i, j
    return best_v, best_i, best_j
