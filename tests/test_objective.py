"""The distance-and-user-times objective (services.objective) beside eq. 5: units, exact values,
a case where it picks another schedule than eq. 5, and its insertion kernels against brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from dispatcher.bundles import Shareability, vehicle_bundles
from dispatcher.insertion import insert_request
from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.objective import DISTANCE_AND_USER_TIMES, Objective, best_vehicle_cost_kernel
from services.schedule_arrays import ScheduleArrays
from services.schedules import (
    Timing,
    best_insertion,
    check,
    dropoff_stop,
    inserted,
    pickup_stop,
    schedule_value,
    stop_times,
)

WIDE = ServiceParams(max_detour=10.0, max_wait_s=3600.0)
COST = Objective(DISTANCE_AND_USER_TIMES)

# nodes 0 (the vehicle), 1 (a's destination) and 2 (b's): A -> B is short, B -> A long
TT = [[0, 500, 100], [200, 0, 100], [100, 600, 0]]


def timing(tt, objective: Objective | None = None, metres_per_s: float = 10.0) -> Timing:
    n = len(tt)
    flat = [float(x) for row in tt for x in row]
    return Timing(
        tt_flat=flat,
        node_count=n,
        boarding_s=30.0,
        dist_flat=[x * metres_per_s for x in flat],
        objective=objective or Objective(),
    )


def req(rid: int, t: float, o: int, d: int, tm: Timing, params: ServiceParams = WIDE) -> Request:
    return Request.create(
        RequestId(rid),
        t,
        NodeId(o),
        NodeId(d),
        direct_time_s=tm.tt(o, d),
        direct_distance_m=tm.tt(o, d) * 10.0,
        params=params,
    )


def onboard_vehicle(a: Request, vid: int = 1, node: int = 0) -> VehiclePlan:
    return VehiclePlan(
        VehicleId(vid),
        NodeId(node),
        0.0,
        4,
        onboard=(a.id,),
        ride_deadline_s={a.id: 10_000.0},
        schedule=(dropoff_stop(a),),
    )


def test_value_in_cents_of_metres_and_user_seconds():
    tm = timing(TT, COST)
    a, b = req(1, 0.0, 2, 1, tm), req(2, 0.0, 0, 2, tm)
    v = onboard_vehicle(a)
    sched = (pickup_stop(b), dropoff_stop(b), dropoff_stop(a))
    # board b at 0 (30 s), 0 -> 2: arrive 130, b off (30 s), 2 -> 1: arrive 760
    # metres: (100 + 600) * 10; user seconds: b 130 - 0, a 760 - 0
    expected = 0.0694 * 7000.0 + 0.45833 * (130.0 + 760.0)
    assert schedule_value(v, sched, {a.id: a, b.id: b}, tm) == pytest.approx(expected, rel=1e-12)
    # the request time counts, not the pick-up: b asked at -50 s waited 50 s more
    b_early = req(2, -50.0, 0, 2, tm)
    later = schedule_value(v, sched, {a.id: a, b.id: b_early}, tm)
    assert later - expected == pytest.approx(0.45833 * 50.0, rel=1e-9)
    # eq. 5's value is the duration
    assert schedule_value(v, sched, {a.id: a, b.id: b}, timing(TT)) == 790.0


def test_reward_rule_and_bad_weights():
    assert COST.reward_per_request(1.0) == 1e5  # 10 ** ceil(log10(6940 + 3300))
    assert Objective().reward_per_request(123.0) == 123.0
    with pytest.raises(ValueError, match="value_of_time_ct_per_s -1"):
        Objective(DISTANCE_AND_USER_TIMES, value_of_time_ct_per_s=-1.0)
    with pytest.raises(ValueError, match="objective 'fastest' is unknown"):
        Objective.named("fastest")


def test_user_times_pick_another_schedule_than_eq5():
    """Eq. 5 drops the on-board customer first (ends at 690 s); counting the customers' time
    drops the new one first (ends at 790 s, but 300 customer-seconds fewer)."""
    results = {}
    for name, obj in (("eq5", Objective()), ("cost", COST)):
        tm = timing(TT, obj)
        a, b = req(1, 0.0, 2, 1, tm), req(2, 0.0, 0, 2, tm)
        v = onboard_vehicle(a)
        rq = {a.id: a, b.id: b}
        ins = best_insertion(v, v.schedule, b, rq, tm)
        assert ins is not None
        got = insert_request([v], b, rq, tm, WIDE)
        assert got is not None and got[1].schedule == ins.schedule
        vb = vehicle_bundles(
            v,
            [b],
            requests=rq,
            timing=tm,
            params=WIDE,
            shareability=Shareability(tm, capacity_seats=4),
        )
        (bundle,) = [x for x in vb.bundles if x.optional_ids == (b.id,)]
        assert bundle.schedule == ins.schedule
        results[name] = (ins.schedule, ins.end_s, bundle.objective_s)
    a_off = dropoff_stop(req(1, 0.0, 2, 1, timing(TT)))
    assert results["eq5"][0][1] == a_off and results["eq5"][1] == 690.0
    assert results["cost"][0][1].request_id == RequestId(2) and results["cost"][1] == 790.0
    assert results["eq5"][2] == pytest.approx(690.0 - 2 * WIDE.assignment_reward_s)
    expected = 0.0694 * 7000.0 + 0.45833 * (130.0 + 760.0) - 2 * 1e5
    assert results["cost"][2] == pytest.approx(expected, rel=1e-12)


def _random_case(rng: np.random.Generator, n: int = 6):
    pts = rng.uniform(0, 1000, size=(n, 2))
    tt = np.round(np.abs(pts[:, None, :] - pts[None, :, :]).sum(axis=2)).tolist()  # metric
    tm = timing(
        tt, Objective(DISTANCE_AND_USER_TIMES, value_of_time_ct_per_s=float(rng.uniform(0.1, 1)))
    )
    params = ServiceParams(max_detour=float(rng.uniform(0.2, 1.5)), max_wait_s=900.0)
    reqs = []
    for rid in range(4):
        o, d = rng.choice(n, size=2, replace=False)
        reqs.append(req(rid, float(rng.uniform(0, 300)), int(o), int(d), tm, params))
    return tm, params, reqs


def _brute(v: VehiclePlan, sched, r: Request, rq, tm: Timing):
    best = None
    m = len(sched)
    for i, j in itertools.product(range(m + 1), repeat=2):
        if j < i:
            continue
        cand = inserted(sched, r, i, j)
        if check(v, cand, {**rq, r.id: r}, tm) is None:
            value = schedule_value(v, cand, {**rq, r.id: r}, tm)
            if best is None or value < best[0] - 1e-9:
                best = (value, cand)
    return best


@pytest.mark.parametrize("seed", range(40))
def test_cost_insertion_is_the_cheapest_feasible_one(seed):
    rng = np.random.default_rng(seed)
    tm, _, reqs = _random_case(rng)
    rq = {r.id: r for r in reqs}
    v = VehiclePlan(VehicleId(0), NodeId(0), 0.0, 2)
    sched = ()
    for r in reqs:
        got = best_insertion(v, sched, r, rq, tm)
        want = _brute(v, sched, r, rq, tm)
        if want is None:
            assert got is None
            continue
        assert got is not None
        assert got.cost == pytest.approx(want[0], rel=1e-9)
        assert got.cost == pytest.approx(schedule_value(v, got.schedule, rq, tm), rel=1e-12)
        assert got.end_s == stop_times(v, got.schedule, rq, tm)[-1].departure_s
        sched = got.schedule


def _rows(plans, rq, tm, stops: int = 8):
    """The fleet rows of the best-vehicle kernels (as the forward kernel keeps them)."""
    k = len(plans)
    pos_node, pos_time = np.zeros(k, np.int64), np.zeros(k)
    load, cap, end_s, lens = (np.zeros(k, np.int64), np.zeros(k, np.int64), np.zeros(k),
                              np.zeros(k, np.int64))  # fmt: skip
    nodes, pick_of = np.zeros((k, stops), np.int64), np.zeros((k, stops), np.int64)
    floats = np.zeros((k, stops, 4))
    for row, (v, sched) in enumerate(plans):
        arrays = ScheduleArrays.of(v, sched, rq)
        m = len(arrays)
        pos_node[row], pos_time[row] = v.node, v.time_s
        load[row], cap[row], lens[row] = len(v.onboard), v.capacity_seats, m
        end_s[row] = arrays.times(v, tm)[2, -1] if m else v.time_s
        nodes[row, :m], pick_of[row, :m], floats[row, :m] = (arrays.nodes, arrays.pick_of,
                                                              arrays.floats)  # fmt: skip
    return pos_node, pos_time, load, cap, end_s, lens, nodes, pick_of, floats


@pytest.mark.parametrize("seed", range(20))
def test_cost_best_vehicle_raises_the_value_least(seed):
    rng = np.random.default_rng(100 + seed)
    tm, _, reqs = _random_case(rng)
    rq = {r.id: r for r in reqs[:2]}
    fleet = [VehiclePlan(VehicleId(k), NodeId(k), 0.0, 2) for k in range(3)]
    plans = []
    for k, v in enumerate(fleet):  # vehicles 0 and 1 carry one request each, if they can
        ins = best_insertion(v, (), reqs[k], rq, tm) if k < 2 else None
        plans.append((v, ins.schedule if ins else ()))
    rows = _rows(plans, rq, tm)
    r = reqs[3]
    v, i, j = best_vehicle_cost_kernel(
        tm.objective.code, tm.objective.value_of_time_ct_per_s, tm.objective.distance_cost_ct_per_m,
        np.arange(3, dtype=np.int64), *rows, int(r.origin), int(r.destination), r.time_s,
        r.latest_pickup_s, r.max_ride_time_s, tm.tt_array, tm.dist_array, tm.node_count,
        float(tm.boarding_s),
    )  # fmt: skip
    got = None if v < 0 else (v, i, j)
    rises = []
    for k, (v, sched) in enumerate(plans):
        reach = v.time_s + tm.tt(int(v.node), int(r.origin))
        want = _brute(v, sched, r, rq, tm) if reach <= r.latest_pickup_s + 1e-3 else None
        if want is not None:
            rises.append((want[0] - schedule_value(v, sched, rq, tm), k))
    if not rises:
        assert got is None
        return
    assert got is not None
    best = min(rises)
    chosen = [x for x in rises if x[1] == got[0]][0]
    assert chosen[0] == pytest.approx(best[0], rel=1e-9, abs=1e-6)


@pytest.mark.parametrize("objective", ["system-time", "distance-and-user-times"])
def test_forward_simulation_runs_the_objective_and_the_rules(objective):
    """The sampling repositioner's forward simulation under either objective, with FleetPy's
    release and detour rules on the drawn requests."""
    from dataclasses import replace

    from test_properties_forward_sim import DEMAND_IN_B, busy_in_b
    from test_sampling import TWO_ZONES, line_context, plan, snapshot

    from repositioner.forward_sim import draw_requests, simulate_sample
    from repositioner.sampling import build_world

    ctx = line_context(*TWO_ZONES)
    rules = {"release": "floored", "detour_limit": "fleetpy", "objective": objective}
    ctx = replace(ctx, params=replace(ctx.params, **rules))
    vehicle, table = busy_in_b(ctx)
    snap = snapshot([plan(1, 0), vehicle], idle=(1,), requests=table)
    world = build_world(snap, DEMAND_IN_B, ctx, horizon_s=2700.0, step_s=60.0)
    assert world.timing.objective.name == objective
    drawn = draw_requests(world, np.random.default_rng(0), first_id=100)
    assert len(drawn) > 0 and np.all(drawn.time_s % 60.0 == 0.0)
    assert np.allclose(drawn.max_ride_time_s, 1.4 * (drawn.direct_time_s + 30.0) - 30.0)
    outs = [simulate_sample(world, np.random.default_rng(s)) for s in range(4)]
    again = [simulate_sample(world, np.random.default_rng(s)) for s in range(4)]
    assert [o.tours for o in outs] == [o.tours for o in again]
    assert sum(o.requests for o in outs) > 0
    for o in outs:
        assert o.pooled + o.hypothetical <= o.requests
