"""The compiled kernels against plain enumeration: on-board requests, float32 tables, fleets."""

from __future__ import annotations

import numpy as np
import pytest
from test_schedules import brute_force, req

from services.domain import ServiceParams, VehiclePlan
from services.ids import NodeId, VehicleId
from services.schedule_arrays import ScheduleArrays
from services.schedule_kernel import best_vehicle_kernel
from services.schedules import Timing, best_insertion, dropoff_stop, end_time_s, pickup_stop

PARAMS = ServiceParams(max_wait_s=600.0, max_detour=0.8)


def grid_timing(rng: np.random.Generator, n: int = 12) -> Timing:
    """Manhattan distances on a small grid, as a float32 table behind a memoryview (as real)."""
    xy = rng.integers(0, 8, size=(n, 2))
    tt = (61.3 * np.abs(xy[:, None, :] - xy[None, :, :]).sum(axis=2)).astype(np.float32)
    return Timing(memoryview(tt.reshape(-1)), n, 30.0)


def loaded_vehicle(rng: np.random.Generator, tm: Timing, vid: int, *, stops: int):
    """A vehicle with an on-board request and a feasible schedule grown by best insertion."""
    n = tm.node_count
    on = req(100 + vid, 0.0, 0, int(rng.integers(1, n)), tm, PARAMS)
    node = int(rng.integers(n))
    t0 = 120.0 + float(rng.integers(0, 60))
    slack_s = float(rng.integers(0, 400))  # tight enough that the deadline binds
    deadline = t0 + tm.tt(node, int(on.destination)) + slack_s
    v = VehiclePlan(
        VehicleId(vid),
        NodeId(node),
        t0,
        int(rng.integers(2, 5)),
        onboard=(on.id,),
        ride_deadline_s={on.id: deadline},
    )
    rq = {on.id: on}
    sched = (dropoff_stop(on),)
    k = 0
    while len(sched) < stops and k < 40:
        o, d = rng.choice(n, size=2, replace=False)
        r = req(1000 * vid + k, float(rng.integers(0, 200)), int(o), int(d), tm, PARAMS)
        k += 1
        ins = best_insertion(v, sched, r, rq, tm)
        if ins is not None:
            sched, rq[r.id] = ins.schedule, r
    return v, sched, rq


@pytest.mark.parametrize("seed", range(60))
def test_insertion_with_on_board_requests_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    tm = grid_timing(rng)
    v, sched, rq = loaded_vehicle(rng, tm, 1, stops=7)
    o, d = rng.choice(tm.node_count, size=2, replace=False)
    new = req(1, float(rng.integers(100, 200)), int(o), int(d), tm, PARAMS)
    expected = brute_force(v, sched, new, rq, tm)
    got = best_insertion(v, sched, new, rq, tm)
    assert (got is None) == (expected is None)
    if got is not None:
        assert (got.schedule, got.end_s) == expected
        assert got.end_s == end_time_s(v, got.schedule, {**rq, new.id: new}, tm)


@pytest.mark.parametrize("seed", range(20))
def test_best_vehicle_is_the_least_lengthened_vehicle_ties_to_the_first(seed):
    rng = np.random.default_rng(seed)
    tm = grid_timing(rng)
    fleet = [loaded_vehicle(rng, tm, vid, stops=int(rng.integers(1, 12))) for vid in range(6)]
    fleet.append(fleet[2])  # an exact copy: a tie that must go to row 2
    rows = _rows(fleet, tm)
    for trial in range(10):
        o, d = rng.choice(tm.node_count, size=2, replace=False)
        new = req(7 + trial, float(rng.integers(100, 300)), int(o), int(d), tm, PARAMS)
        expected, best_inc = None, np.inf
        for k, (v, sched, vrq) in enumerate(fleet):
            ins = best_insertion(v, sched, new, vrq, tm)
            if ins is None:
                continue
            inc = ins.end_s - end_time_s(v, sched, vrq, tm)
            if inc < best_inc:
                best_inc, expected = inc, (k, ins.schedule)
        k, i, j = best_vehicle_kernel(
            np.arange(len(fleet)), *rows, int(new.origin), int(new.destination), new.time_s,
            new.latest_pickup_s, new.max_ride_time_s, tm.tt_array, tm.node_count, tm.boarding_s,
        )  # fmt: skip
        if expected is None:
            assert k == -1
            continue
        sched = fleet[k][1]
        merged = sched[:i] + (pickup_stop(new),) + sched[i:j] + (dropoff_stop(new),) + sched[j:]
        assert (k, merged) == expected
        assert k != 6  # the copy of row 2 never wins


def _rows(fleet, tm: Timing) -> tuple[np.ndarray, ...]:
    """The fleet as the kernel's rows: positions, loads, capacities, end times, schedules."""
    arrays = [ScheduleArrays.of(v, sched, vrq) for v, sched, vrq in fleet]
    width = max(len(a) for a in arrays)
    nodes = np.zeros((len(fleet), width), np.int64)
    pick_of = np.zeros((len(fleet), width), np.int64)
    floats = np.zeros((len(fleet), width, 4), np.float64)
    for k, a in enumerate(arrays):
        nodes[k, : len(a)], pick_of[k, : len(a)], floats[k, : len(a)] = a.nodes, a.pick_of, a.floats
    return (
        np.array([v.node for v, _, _ in fleet], np.int64),
        np.array([v.time_s for v, _, _ in fleet], np.float64),
        np.array([len(v.onboard) for v, _, _ in fleet], np.int64),
        np.array([v.capacity_seats for v, _, _ in fleet], np.int64),
        np.array([end_time_s(v, s, vrq, tm) for v, s, vrq in fleet], np.float64),
        np.array([len(a) for a in arrays], np.int64),
        nodes,
        pick_of,
        floats,
    )
