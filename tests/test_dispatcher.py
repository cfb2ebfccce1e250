"""Batch assignment on tiny hand-built graphs: V2RB enumeration, the ILP, the insertion heuristic.

Line graphs: node i at i * 100 s from node 0; boarding 30 s; default service parameters
(max wait 360 s, max ride = 1.4 × direct, π = 100,000 s).
"""

from __future__ import annotations

import random

import pytest

from dispatcher.batch import assign_batch
from dispatcher.bundles import Shareability, candidate_requests, shareable, vehicle_bundles
from dispatcher.insertion import insert_request
from dispatcher.types import AssignmentConfig, BatchInput, BatchResult
from services.domain import Request, ServiceParams, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import Timing, check, dropoff_stop, pickup_stop

P = ServiceParams()
PI = P.assignment_reward_s
V2RB = AssignmentConfig(reassign_unpicked=False)  # --lock-assigned
INSERTION = AssignmentConfig(method="insertion")
REASSIGN = AssignmentConfig(reassign_unpicked=True)


def reassign_cap(cap: int) -> AssignmentConfig:
    return AssignmentConfig(reassign_unpicked=True, max_bundles_per_vehicle=cap)


def line(n: int, link_s: float = 100.0) -> Timing:
    return Timing([abs(a - b) * link_s for a in range(n) for b in range(n)], n, 30.0)


def grid(side: int, link_s: float = 60.0) -> Timing:
    def xy(a: int) -> tuple[int, int]:
        return divmod(a, side)

    n = side * side
    tt = [
        link_s * (abs(xy(a)[0] - xy(b)[0]) + abs(xy(a)[1] - xy(b)[1]))
        for a in range(n)
        for b in range(n)
    ]
    return Timing(tt, n, 30.0)


def req(rid: int, t: float, o: int, d: int, tm: Timing) -> Request:
    direct = tm.tt(o, d)
    return Request.create(
        RequestId(rid), t, NodeId(o), NodeId(d),
        direct_time_s=direct, direct_distance_m=10.0 * direct, params=P,
    )  # fmt: skip


def veh(vid: int, node: int, t: float = 0.0, cap: int = 4, **kw) -> VehiclePlan:
    return VehiclePlan(VehicleId(vid), NodeId(node), t, cap, **kw)


def batch(vehicles, new, tm, config=V2RB, old=(), now=0.0) -> BatchResult:
    rq = {r.id: r for r in (*old, *new)}
    return assign_batch(BatchInput(now, vehicles, new, rq), timing=tm, params=P, config=config)


def kinds(schedule) -> list[tuple[int, str]]:
    return [(s.request_id, "P" if s.kind is StopKind.PICKUP else "D") for s in schedule]


def trip(r: Request):
    return (pickup_stop(r), dropoff_stop(r))


# --- pooling, reach, mandatory requests --------------------------------------------------------


def test_shareable_requests_are_pooled_when_better():
    tm = line(10)
    a, b = veh(1, 0), veh(2, 4)
    r1, r2 = req(1, 0.0, 1, 5, tm), req(2, 0.0, 2, 4, tm)
    res = batch([a, b], [r1, r2], tm)
    # A: 0->1 100 (+30) ->2 230 (+30) ->4 460 (+30) ->5 590 (+30) = 620, the best of all splits
    # (A r1 + B r2: 560 + 460; B pooled: 820)
    assert kinds(res.schedules[VehicleId(1)]) == [(1, "P"), (2, "P"), (2, "D"), (1, "D")]
    assert res.schedules.keys() == {1}
    assert res.assigned == {1: 1, 2: 1} and res.rejected == ()
    assert res.stats.ilp_objective_s == 620.0 - 2 * PI
    assert res.stats.ilp_status == "OPTIMAL" and not res.stats.ilp_hit_time_limit


def test_requests_go_to_separate_vehicles_when_pooling_is_worse():
    tm = line(10)
    a, b = veh(1, 0), veh(2, 9)
    r1, r2 = req(1, 0.0, 1, 0, tm), req(2, 0.0, 8, 9, tm)
    res = batch([a, b], [r1, r2], tm)
    assert res.assigned == {1: 1, 2: 2}
    assert res.stats.ilp_objective_s == (100 + 30 + 100 + 30) * 2 - 2 * PI


def test_request_out_of_every_vehicles_reach_is_rejected():
    tm = line(10)
    far = req(1, 0.0, 9, 8, tm)  # 900 s from node 0, max wait 360 s
    for config in (V2RB, INSERTION, REASSIGN):
        res = batch([veh(1, 0), veh(2, 1)], [far], tm, config)
        assert res.rejected == (1,) and res.assigned == {} and res.schedules == {}


# Eq. 9 (an assigned request is served exactly once): tests/test_properties_assignment.py.


def test_onboard_request_is_kept_and_bundles_build_on_it():
    tm = line(10)
    r0 = req(0, -100.0, 0, 4, tm)
    a = veh(
        1, 1, 0.0, onboard=(r0.id,), ride_deadline_s={r0.id: 540.0}, schedule=(dropoff_stop(r0),)
    )
    r1 = req(1, 0.0, 2, 3, tm)
    res = batch([a], [r1], tm, old=[r0])
    assert kinds(res.schedules[VehicleId(1)]) == [(1, "P"), (1, "D"), (0, "D")]
    assert res.assigned == {1: 1}


# --- ILP against greedy insertion --------------------------------------------------------------


def test_ilp_finds_the_global_optimum_greedy_insertion_misses():
    tm = line(21)
    a, b = veh(1, 5), veh(2, 8)
    r1 = req(1, 0.0, 6, 7, tm)  # A reaches it in 100 s, B in 200 s
    r2 = req(2, 0.0, 2, 1, tm)  # only A reaches it (300 s); A cannot serve both
    greedy = batch([a, b], [r1, r2], tm, INSERTION)
    assert greedy.assigned == {1: 1} and greedy.rejected == (2,)
    assert kinds(greedy.schedules[VehicleId(1)]) == [(1, "P"), (1, "D")]
    best = batch([a, b], [r1, r2], tm)
    assert best.assigned == {1: 2, 2: 1} and best.rejected == ()
    assert best.schedules == {1: trip(r2), 2: trip(r1)}
    assert best.stats.ilp_objective_s == (300 + 30 + 100 + 30) + (200 + 30 + 100 + 30) - 2 * PI


def test_reassignment_moves_an_unpicked_request_to_free_a_vehicle():
    tm = line(10)
    r0 = req(0, 0.0, 2, 3, tm)  # assigned to A; B can reach it too
    r1 = req(1, 0.0, 0, 5, tm)  # only A reaches it, and A (1 seat) cannot serve both
    a, b = veh(1, 0, cap=1, schedule=trip(r0)), veh(2, 5, cap=1)
    fixed = batch([a, b], [r1], tm, V2RB, old=[r0])
    assert fixed.rejected == (1,) and fixed.schedules == {} and fixed.reassigned == {}
    moved = batch([a, b], [r1], tm, REASSIGN, old=[r0])
    assert moved.assigned == {1: 1} and moved.reassigned == {0: 2}
    assert moved.schedules == {1: trip(r1), 2: trip(r0)}


# --- the current bundle ------------------------------------------------------------------------


def test_current_bundle_is_kept_when_no_new_request_fits_even_with_float_slop():
    tm = line(10)
    r0 = req(0, -100.0, 0, 3, tm)
    # arrives at node 3 at 300 s, 0.01 s after its deadline: re-evaluation fails by slop
    a = veh(
        1, 1, 100.0, onboard=(r0.id,), ride_deadline_s={r0.id: 299.99}, schedule=(dropoff_stop(r0),)
    )
    assert check(a, a.schedule, {r0.id: r0}, tm) is not None
    far = req(1, 100.0, 9, 8, tm)
    for config in (V2RB, REASSIGN, INSERTION):
        res = batch([a], [far], tm, config, old=[r0], now=100.0)
        assert res.schedules == {} and res.rejected == (1,)
    vb = vehicle_bundles(
        a,
        [],
        requests={r0.id: r0},
        timing=tm,
        params=P,
        shareability=Shareability(tm, capacity_seats=4),
    )
    assert len(vb.bundles) == 1 and vb.bundles[0].is_current
    assert vb.bundles[0].schedule == a.schedule and vb.mandatory_ids == (0,)
    assert vb.bundles[0].objective_s == (330.0 - 100.0) - PI


def test_bundle_enumeration_grades_and_shareability():
    tm = line(10)
    r1, r2, r3 = req(1, 0.0, 1, 0, tm), req(2, 0.0, 2, 0, tm), req(3, 0.0, 5, 6, tm)
    assert shareable(r1, r2, tm, capacity_seats=4)
    assert not shareable(r1, r3, tm, capacity_seats=4)
    assert not shareable(r2, r3, tm, capacity_seats=4)
    v = veh(1, 3)
    rq = {r.id: r for r in (r1, r2, r3)}
    share = Shareability(tm, capacity_seats=4)
    vb = vehicle_bundles(v, [r1, r2, r3], requests=rq, timing=tm, params=P, shareability=share)
    assert [b.optional_ids for b in vb.bundles] == [(), (1,), (2,), (3,), (1, 2)]
    assert vb.bundles[0].is_current and not any(b.is_current for b in vb.bundles[1:])
    pooled = vb.bundles[-1]
    # 3->2 100 (+30) ->1 230 (+30) ->0 360 (+30, both alight together) = 390
    assert kinds(pooled.schedule) == [(2, "P"), (1, "P"), (1, "D"), (2, "D")]
    assert pooled.end_s == 390.0 and pooled.objective_s == 390.0 - 2 * PI
    assert share.shareable_pairs == 1


# --- caps --------------------------------------------------------------------------------------


def test_candidate_cap_keeps_the_nearest_ties_by_id():
    tm = line(10)
    rs = [
        req(4, 0.0, 3, 4, tm),
        req(2, 0.0, 2, 0, tm),
        req(3, 0.0, 1, 0, tm),
        req(1, 0.0, 2, 4, tm),
    ]
    got = candidate_requests(veh(1, 0), rs, tm, limit=2)
    assert [r.id for r in got] == [1, 3]  # node 1 (100 s), then node 2 (200 s): ids 1 < 2
    assert [r.id for r in candidate_requests(veh(1, 0), rs, tm, limit=0)] == []
    res = batch([veh(1, 0)], rs, tm, AssignmentConfig(max_candidate_requests=1))
    assert res.assigned == {3: 1}


def test_bundle_and_schedule_caps_are_respected():
    tm = line(10)
    rs = [req(i, 0.0, 1 + i % 2, 6, tm) for i in range(1, 5)]  # four mutually shareable trips
    res = batch([veh(1, 0)], rs, tm, AssignmentConfig(max_bundles_per_vehicle=3))
    assert res.stats.bundles == 3 and res.stats.bundle_cap_hits == 1
    assert len(res.assigned) == 1  # grade 1 only: the current bundle plus two single requests
    full = batch([veh(1, 0)], rs, tm)
    assert full.stats.bundle_cap_hits == 0 and full.assigned == {1: 1, 2: 1, 3: 1, 4: 1}
    busy = veh(2, 0, schedule=trip(rs[0]))  # with reassignment: current + on-board-only bundles
    for cap in (1, 2, 5):
        res = batch([busy], rs[1:], tm, reassign_cap(cap), old=rs[:1])
        assert res.stats.bundles == cap and res.assigned.keys() <= {2, 3, 4}
    rq = {r.id: r for r in rs}
    for k in (1, 3):
        vb = vehicle_bundles(
            veh(1, 0), rs, requests=rq, timing=tm, params=P,
            shareability=Shareability(tm, capacity_seats=4), max_schedules=k,
        )  # fmt: skip
        assert max(len(b.schedules) for b in vb.bundles) == k


# --- insertion heuristic -----------------------------------------------------------------------


def test_insertion_method_inserts_in_id_order_where_the_objective_rises_least():
    tm = line(10)
    a, b = veh(1, 0), veh(2, 4)
    r1, r2 = req(1, 0.0, 1, 5, tm), req(2, 0.0, 2, 4, tm)
    res = batch([b, a], [r2, r1], tm, INSERTION)
    # r1 -> A (560 vs B's 760); r2 -> A as pooled (+60) rather than B (+460)
    assert res.assigned == {1: 1, 2: 1}
    assert kinds(res.schedules[VehicleId(1)]) == [(1, "P"), (2, "P"), (2, "D"), (1, "D")]
    assert res.stats.bundles == 0


def test_insert_request_breaks_ties_by_vehicle_id():
    tm = line(10)
    r = req(1, 0.0, 2, 3, tm)
    got = insert_request([veh(7, 1), veh(3, 1), veh(5, 9)], r, {}, tm, P)
    assert got is not None
    vid, ins = got
    assert vid == 3 and ins.schedule == trip(r) and ins.end_s == 100 + 30 + 100 + 30
    assert insert_request([veh(5, 9)], r, {}, tm, P) is None


# --- determinism, fallbacks, input errors ------------------------------------------------------


def _city():
    tm = grid(5)
    rng = random.Random(7)
    old = [req(i, 0.0, rng.randrange(25), rng.randrange(25), tm) for i in range(8)]
    fleet = [veh(i, rng.randrange(25)) for i in range(6)]
    first = batch(fleet, old, tm)
    fleet = [
        VehiclePlan(v.id, v.node, 0.0, v.capacity_seats, schedule=first.schedules.get(v.id, ()))
        for v in fleet
    ]
    new = [req(i, 50.0, rng.randrange(25), rng.randrange(25), tm) for i in range(8, 20)]
    return tm, fleet, [r for r in old if r.id in first.assigned], new


@pytest.mark.parametrize("config", [V2RB, REASSIGN, INSERTION], ids=["v2rb", "reassign", "ins"])
def test_same_input_same_result_whatever_the_order(config):
    tm, fleet, old, new = _city()
    ref = batch(fleet, new, tm, config, old=old, now=60.0)
    assert ref.assigned  # the case is not trivial
    again = batch(fleet, new, tm, config, old=old, now=60.0)
    rng = random.Random(1)
    fleet2, new2, old2 = fleet[:], new[:], old[:]
    rng.shuffle(fleet2), rng.shuffle(new2), rng.shuffle(old2)
    shuffled = batch(fleet2, new2, tm, config, old=old2, now=60.0)
    for other in (again, shuffled):
        assert other == ref
        assert list(other.schedules.items()) == list(ref.schedules.items())
        assert list(other.assigned.items()) == list(ref.assigned.items())


def test_empty_batch_keeps_every_current_bundle():
    tm, fleet, old, _ = _city()
    for config in (V2RB, REASSIGN, INSERTION):
        res = batch(fleet, [], tm, config, old=old, now=60.0)
        assert res.schedules == {} and res.assigned == {} and res.rejected == ()
    assert batch(fleet, [], tm, V2RB, old=old).stats.ilp_status == "SKIPPED"
    assert batch([], [], tm).schedules == {}


def test_ilp_time_limit_falls_back_to_current_bundles_and_is_flagged():
    tm, fleet, old, new = _city()
    res = batch(fleet, new, tm, AssignmentConfig(ilp_time_limit_s=0.0), old=old, now=60.0)
    assert res.stats.ilp_hit_time_limit and res.stats.ilp_status.startswith("FALLBACK")
    assert res.schedules == {} and res.assigned == {}
    assert res.rejected == tuple(r.id for r in new)


def test_ilp_budget_is_deterministic_time_with_a_wider_wall_net():
    # The budget must be CP-SAT's work count, not the wall clock: on a loaded machine a wall
    # limit binds earlier, and the same batch would get another answer (non-deterministic KPIs).
    from ortools.sat.python import cp_model

    from dispatcher.ilp import WALL_LIMIT_FACTOR, _solve

    _, solver = _solve(cp_model.CpModel(), 7.0, seed=0)
    assert solver.parameters.max_deterministic_time == 7.0
    assert solver.parameters.max_time_in_seconds == 7.0 * WALL_LIMIT_FACTOR > 7.0
    assert not solver.parameters.catch_sigint_signal


def test_bad_input_names_the_field():
    tm = line(5)
    r = req(1, 0.0, 1, 2, tm)
    with pytest.raises(ValueError, match="vehicle id 1"):
        batch([veh(1, 0), veh(1, 2)], [r], tm)
    with pytest.raises(ValueError, match="already held by vehicle 1"):
        batch([veh(1, 0, schedule=trip(r))], [r], tm)
    with pytest.raises(KeyError, match="requests"):
        assign_batch(
            BatchInput(0.0, [veh(1, 0, schedule=trip(r))], [], {}), timing=tm, params=P, config=V2RB
        )
    with pytest.raises(ValueError, match="max_bundles_per_vehicle"):
        batch([veh(1, 0)], [r], tm, AssignmentConfig(max_bundles_per_vehicle=0))
