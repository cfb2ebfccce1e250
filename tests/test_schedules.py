"""Schedules on tiny hand-built graphs: exact timing, feasibility and best insertion."""

from __future__ import annotations

import numpy as np
import pytest

from services.domain import Request, ServiceParams, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import (
    Timing,
    best_insertion,
    check,
    dropoff_stop,
    end_time_s,
    objective_s,
    pickup_stop,
    stop_times,
)

PARAMS = ServiceParams()


def line_timing(n: int, link_s: float = 100.0, boarding_s: float = 30.0) -> Timing:
    """Nodes 0..n-1 on a line, |a - b| * link_s apart in both directions."""
    tt = [abs(a - b) * link_s for a in range(n) for b in range(n)]
    return Timing(tt_flat=tt, node_count=n, boarding_s=boarding_s)


def req(rid: int, t: float, o: int, d: int, timing: Timing, params: ServiceParams = PARAMS):
    direct = timing.tt(o, d)
    return Request.create(
        RequestId(rid),
        t,
        NodeId(o),
        NodeId(d),
        direct_time_s=direct,
        direct_distance_m=direct * 10.0,
        params=params,
    )


def vehicle(node: int, t: float, **kw) -> VehiclePlan:
    return VehiclePlan(VehicleId(1), NodeId(node), t, kw.pop("capacity_seats", 4), **kw)


def test_stop_times_exact_with_boarding_and_merged_stops():
    tm = line_timing(6)
    a = req(1, 0.0, 1, 4, tm)
    b = req(2, 0.0, 1, 5, tm)
    rq = {a.id: a, b.id: b}
    sched = (pickup_stop(a), pickup_stop(b), dropoff_stop(a), dropoff_stop(b))
    times = stop_times(vehicle(0, 10.0), sched, rq, tm)
    # 0 -> 1: arrive 110, both board together (one 30 s stop), leave 140
    assert [(s.arrival_s, s.begin_s, s.departure_s) for s in times] == [
        (110.0, 110.0, 140.0),
        (110.0, 110.0, 140.0),
        (440.0, 440.0, 470.0),
        (570.0, 570.0, 600.0),
    ]
    assert check(vehicle(0, 10.0), sched, rq, tm) is None
    assert end_time_s(vehicle(0, 10.0), sched, rq, tm) == 600.0


def test_pickup_waits_for_request_time():
    tm = line_timing(3)
    a = req(1, 500.0, 1, 2, tm)
    times = stop_times(vehicle(0, 0.0), (pickup_stop(a), dropoff_stop(a)), {a.id: a}, tm)
    assert times[0].arrival_s == 100.0 and times[0].begin_s == 500.0
    assert times[1].arrival_s == 630.0


def test_check_names_each_broken_rule():
    tm = line_timing(10)
    far = req(1, 0.0, 9, 8, tm)  # 900 s away, max wait 360 s
    rq = {far.id: far}
    assert "latest pick-up" in check(vehicle(0, 0.0), (pickup_stop(far), dropoff_stop(far)), rq, tm)
    near = req(2, 0.0, 1, 2, tm)
    rq = {near.id: near}
    assert "before it is picked up" in check(
        vehicle(0, 0.0), (dropoff_stop(near), pickup_stop(near)), rq, tm
    )
    assert "never dropped off" in check(vehicle(0, 0.0), (pickup_stop(near),), rq, tm)
    # detour: direct 1->2 is 100 s, max ride 140 s; a detour via 4 takes 100+30+... > 140
    other = req(3, 0.0, 1, 4, tm)
    rq = {near.id: near, other.id: other}
    sched = (pickup_stop(near), pickup_stop(other), dropoff_stop(other), dropoff_stop(near))
    assert "max ride time" in check(vehicle(1, 0.0), sched, rq, tm)


def test_capacity_is_enforced():
    tm = line_timing(4)
    rs = [req(i, 0.0, 1, 3, tm) for i in range(3)]
    rq = {r.id: r for r in rs}
    sched = tuple(pickup_stop(r) for r in rs) + tuple(dropoff_stop(r) for r in rs)
    assert check(vehicle(0, 0.0, capacity_seats=3), sched, rq, tm) is None
    assert "capacity 2" in check(vehicle(0, 0.0, capacity_seats=2), sched, rq, tm)


def test_onboard_request_uses_its_ride_deadline():
    tm = line_timing(5)
    a = req(1, 0.0, 0, 3, tm)
    v = vehicle(1, 100.0, onboard=(a.id,), ride_deadline_s={a.id: 320.0})
    assert check(v, (dropoff_stop(a),), {a.id: a}, tm) is None  # arrives 300
    v_late = vehicle(1, 100.0, onboard=(a.id,), ride_deadline_s={a.id: 250.0})
    assert "max ride time" in check(v_late, (dropoff_stop(a),), {a.id: a}, tm)


def test_best_insertion_pools_on_the_way():
    tm = line_timing(6)
    a = req(1, 0.0, 1, 5, tm)
    b = req(2, 0.0, 2, 4, tm)
    rq = {a.id: a, b.id: b}
    v = vehicle(0, 0.0)
    base = (pickup_stop(a), dropoff_stop(a))
    ins = best_insertion(v, base, b, rq, tm)
    assert ins is not None
    assert [(s.request_id, s.kind) for s in ins.schedule] == [
        (1, StopKind.PICKUP),
        (2, StopKind.PICKUP),
        (2, StopKind.DROPOFF),
        (1, StopKind.DROPOFF),
    ]
    # 0->1 100, +30, ->2 230, +30, ->4 460, +30, ->5 590, +30 = 620
    assert ins.end_s == 620.0 == end_time_s(v, ins.schedule, rq, tm)


def test_best_insertion_none_when_origin_out_of_reach():
    tm = line_timing(10)
    far = req(1, 0.0, 9, 8, tm)
    assert best_insertion(vehicle(0, 0.0), (), far, {}, tm) is None


def test_objective_rewards_requests():
    assert objective_s(duration_s=600.0, served=2, reward_s=1000.0) == -1400.0


def brute_force(v, sched, r, rq, tm):
    best = None
    m = len(sched)
    p, q = pickup_stop(r), dropoff_stop(r)
    all_rq = dict(rq)
    all_rq[r.id] = r
    for i in range(m + 1):
        for j in range(i, m + 1):
            new = sched[:i] + (p,) + sched[i:j] + (q,) + sched[j:]
            if check(v, new, all_rq, tm) is None:
                end = end_time_s(v, new, all_rq, tm)
                if best is None or end < best[1]:
                    best = (new, end)
    return best


@pytest.mark.parametrize("seed", range(40))
def test_best_insertion_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 12
    coords = rng.integers(0, 8, size=(n, 2))
    tt = [float(60 * np.abs(coords[a] - coords[b]).sum()) for a in range(n) for b in range(n)]
    tm = Timing(tt_flat=tt, node_count=n, boarding_s=30.0)
    params = ServiceParams(max_wait_s=600.0, max_detour=0.8)
    reqs = []
    for k in range(4):
        o, d = rng.choice(n, size=2, replace=False)
        reqs.append(req(k, float(rng.integers(0, 120)), int(o), int(d), tm, params))
    v = vehicle(int(rng.integers(n)), 120.0, capacity_seats=int(rng.integers(2, 5)))
    rq = {}
    sched = ()
    for r in reqs[:-1]:  # build a feasible base schedule greedily
        ins = best_insertion(v, sched, r, rq, tm)
        if ins is not None:
            sched = ins.schedule
            rq[r.id] = r
    new = reqs[-1]
    expected = brute_force(v, sched, new, rq, tm)
    got = best_insertion(v, sched, new, rq, tm)
    if expected is None:
        assert got is None
    else:
        assert got is not None
        assert got.end_s == expected[1]
        assert got.schedule == expected[0]


def test_insertion_into_empty_schedule():
    tm = line_timing(3)
    a = req(1, 0.0, 0, 2, tm)
    ins = best_insertion(vehicle(0, 0.0), (), a, {}, tm)
    assert ins is not None and len(ins.schedule) == 2
    assert ins.end_s == 30.0 + 200.0 + 30.0
