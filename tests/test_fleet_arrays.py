"""The compiled kernels against plain enumeration: on-board requests, float32 tables, fleets."""

from __future__ import annotations

import numpy as np
import pytest
from test_schedules import brute_force, req

from services.domain import ServiceParams, VehiclePlan
from services.fleet_arrays import FleetArrays
from services.ids import NodeId, VehicleId
from services.schedule_arrays import ScheduleArrays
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
    rows = FleetArrays(len(fleet), stops=2)  # schedules longer than 2 stops grow the rows
    rq = {}
    for k, (v, sched, vrq) in enumerate(fleet):
        rq.update(vrq)
        rows.set_position(k, v, end_time_s(v, sched, vrq, tm))
        rows.set_schedule(k, ScheduleArrays.of(v, sched, vrq))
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
        got = rows.best_vehicle(np.arange(len(fleet)), new, tm)
        if expected is None:
            assert got is None
            continue
        assert got is not None
        k, i, j = got
        sched = fleet[k][1]
        merged = sched[:i] + (pickup_stop(new),) + sched[i:j] + (dropoff_stop(new),) + sched[j:]
        assert (k, merged) == expected
        assert k != 6  # the copy of row 2 never wins
