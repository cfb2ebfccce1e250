"""Sampling repositioning (paper §4.3) on tiny hand-built line graphs, with exact expectations."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from repositioner.base import Context, FleetSnapshot, RepositionOrder
from repositioner.forward_sim import simulate_sample
from repositioner.sampling import SamplingRepositioner, build_world, run_samples
from repositioner.sampling_ilp import IlpInput, solve_sampling_ilp
from repositioner.sub_tours import SubTour, cut_points, latest_start, sub_tours
from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.network import RoadNetwork
from services.schedules import (
    Timing,
    best_insertion,
    check,
    dropoff_stop,
    pickup_stop,
    stop_times,
)
from services.zones import Zoning

PARAMS = ServiceParams()
PI = PARAMS.assignment_reward_s
NOW = 3600.0


@dataclass(frozen=True)
class FixedForecast:
    array: np.ndarray

    def rates(self, now_s, *, horizon_s, bin_s, recent_requests):
        return self.array


def line_context(x: list[float], zone_of_node: list[int], centroids: list[int]) -> Context:
    """Nodes on a line at positions `x` (seconds), both directions, every node an access node."""
    n = len(x)
    pos = np.asarray(x, dtype=np.float64)
    tt = np.abs(pos[:, None] - pos[None, :]).astype(np.float32)
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    pred = np.where(b > a, b - 1, np.where(b < a, b + 1, -1)).astype(np.int32)
    edges = np.arange(n - 1)
    net = RoadNetwork(
        external_ids=np.arange(n, dtype=np.int64),
        lon=pos,
        lat=np.zeros(n),
        edge_from=np.concatenate([edges, edges + 1]).astype(np.int32),
        edge_to=np.concatenate([edges + 1, edges]).astype(np.int32),
        edge_length_m=np.tile(np.diff(pos) * 10.0, 2),
        edge_time_s=np.tile(np.diff(pos), 2),
        raw_time_s=tt,
        distance_m=tt * 10.0,
        predecessor=pred,
        access=np.ones(n, dtype=bool),
    )
    cents = np.asarray(centroids, dtype=np.int32)
    zoning = Zoning(
        centroids=cents,
        zone_of_node=np.asarray(zone_of_node, dtype=np.int32),
        centroid_time_s=tt[np.ix_(cents, cents)],
        access=np.ones(n, dtype=bool),
        labels=np.arange(len(cents)),
    )
    return Context(network=net, zoning=zoning, params=PARAMS)


def timing_of(ctx: Context) -> Timing:
    net = ctx.network
    return Timing(tt_flat=net.tt_flat, node_count=net.node_count, boarding_s=PARAMS.boarding_s)


def request(ctx: Context, rid: int, t: float, o: int, d: int) -> Request:
    direct = ctx.network.travel_time_s(NodeId(o), NodeId(d))
    return Request.create(
        RequestId(rid),
        t,
        NodeId(o),
        NodeId(d),
        direct_time_s=direct,
        direct_distance_m=direct * 10.0,
        params=PARAMS,
    )


def plan(vid: int, node: int, t: float = NOW, **kw) -> VehiclePlan:
    return VehiclePlan(VehicleId(vid), NodeId(node), t, PARAMS.capacity_seats, **kw)


def snapshot(vehicles, *, idle=(), legs=None, requests=None) -> FleetSnapshot:
    return FleetSnapshot(
        now_s=NOW,
        vehicles=tuple(sorted(vehicles, key=lambda v: v.id)),
        idle=tuple(sorted(VehicleId(i) for i in idle)),
        repositioning_until=legs or {},
        requests=requests or {},
        rejected_since_last=(),
        recent_requests=(),
    )


def rates(zones: int, pairs: dict[tuple[int, int], float], bins: int = 3) -> FixedForecast:
    arr = np.zeros((bins, zones, zones))
    for (o, d), lam in pairs.items():
        arr[:, o, d] = lam
    return FixedForecast(arr)


# Zones A = nodes 0-2 (centroid 1), B = nodes 3-5 (centroid 4), 600 s apart.
TWO_ZONES = ([0, 100, 200, 600, 700, 800], [0, 0, 0, 1, 1, 1], [1, 4])


def test_idle_vehicles_go_where_the_sampled_demand_is():
    ctx = line_context(*TWO_ZONES)
    snap = snapshot([plan(1, 0), plan(2, 2)], idle=(1, 2))
    result = SamplingRepositioner().plan(
        snap, rates(2, {(1, 1): 20.0}), ctx, np.random.default_rng(7)
    )
    assert result.orders == [
        RepositionOrder(VehicleId(1), NodeId(4)),
        RepositionOrder(VehicleId(2), NodeId(4)),
    ]
    assert result.ilp.moves == {(0, 1): 2}
    assert all(t.start_zone == 1 for s in result.samples for t in s.tours)


def test_zone_out_of_reach_gets_nothing():
    # A (0-2), C (3-5) 600 s from A, B (6-8) 6000 s from A: beyond the horizon plus the max wait.
    ctx = line_context(
        [0, 100, 200, 600, 700, 800, 6000, 6100, 6200], [0, 0, 0, 1, 1, 1, 2, 2, 2], [1, 4, 7]
    )
    snap = snapshot([plan(1, 0), plan(2, 1), plan(3, 2)], idle=(1, 2, 3))
    forecast = rates(3, {(1, 1): 20.0, (2, 2): 20.0})
    result = SamplingRepositioner().plan(snap, forecast, ctx, np.random.default_rng(3))
    assert any(t.start_zone == 2 for s in result.samples for t in s.tours)  # B needs vehicles
    # two hypothetical vehicles per sample in C: the two idle vehicles nearest C's centroid go
    assert [s.hypothetical for s in result.samples] == [4, 4, 4]
    assert result.orders == [RepositionOrder(VehicleId(v), NodeId(4)) for v in (2, 3)]
    assert all(d != 2 for _, d in result.ilp.moves)


def test_en_route_vehicles_pool_the_samples_so_nothing_moves():
    ctx = line_context(*TWO_ZONES)
    tm = timing_of(ctx)
    onboard = request(ctx, 1, NOW - 200.0, 3, 5)
    busy = plan(
        11,
        3,
        onboard=(onboard.id,),
        ride_deadline_s={onboard.id: NOW + 500.0},
        schedule=(dropoff_stop(onboard),),
    )
    assert check(busy, busy.schedule, {onboard.id: onboard}, tm) is None
    snap = snapshot(
        [plan(1, 0), plan(2, 2), plan(10, 1), busy],
        idle=(1, 2),
        legs={VehicleId(10): (NodeId(4), NOW + 60.0)},
        requests={onboard.id: onboard},
    )
    result = SamplingRepositioner().plan(
        snap, rates(2, {(1, 1): 0.5}), ctx, np.random.default_rng(1)
    )
    assert sum(s.requests for s in result.samples) >= 2
    assert [(s.hypothetical, s.pooled) for s in result.samples] == [
        (0, s.requests) for s in result.samples
    ]
    assert result.orders == []
    assert result.ilp.status == "EMPTY"


def test_en_route_vehicles_become_idle_where_and_when_their_schedules_end():
    ctx = line_context(*TWO_ZONES)
    later = request(ctx, 2, NOW + 700.0, 3, 0)
    busy = plan(11, 5, schedule=(pickup_stop(later), dropoff_stop(later)))
    snap = snapshot(
        [plan(10, 1), busy],
        legs={VehicleId(10): (NodeId(4), NOW + 100.0)},
        requests={later.id: later},
    )
    world = build_world(snap, rates(2, {}), ctx, horizon_s=2700.0, step_s=60.0)
    out = simulate_sample(world, np.random.default_rng(0))
    # vehicle 10 arrives in B at +100 (bin 0); vehicle 11 picks up at +700, leaves node 0 at +1360
    assert out.idle_gain.tolist() == [[0, 1], [1, 0], [0, 0]]
    assert (out.requests, out.hypothetical, out.tours) == (0, 0, ())


def _cut_example():
    # Line of 10 nodes 100 s apart; A = 0-4 (centroid 2), B = 5-9 (centroid 7).
    ctx = line_context([100.0 * i for i in range(10)], [0] * 5 + [1] * 5, [2, 7])
    r1, r2, r3 = (
        request(ctx, 1, 0.0, 1, 3),
        request(ctx, 2, 500.0, 6, 8),
        request(ctx, 3, 520.0, 7, 9),
    )
    sched = (
        pickup_stop(r1),
        dropoff_stop(r1),
        pickup_stop(r2),
        pickup_stop(r3),
        dropoff_stop(r2),
        dropoff_stop(r3),
    )
    return ctx, {r.id: r for r in (r1, r2, r3)}, sched


def test_sub_tours_cut_at_zero_occupancy_with_exact_values():
    ctx, rq, sched = _cut_example()
    assert cut_points(sched) == [0, 2]
    tours = sub_tours(
        sched,
        rq,
        vehicle=5,
        timing=timing_of(ctx),
        zone_of_node=ctx.zoning.zone_of_node,
        centroids=ctx.zoning.centroids,
        now_s=0.0,
        bin_s=900.0,
        capacity_seats=4,
        reward_s=PI,
    )
    # k=0 from node 2: r3's window (520 + 360 at node 7, 790 s of driving and boarding) binds:
    # leave at 90, end 1170. k=1 from node 7: leave at 650, end 1170.
    assert tours == [
        SubTour(
            vehicle=5,
            k=0,
            start_zone=0,
            latest_start_s=90.0,
            value_s=1080.0 - 3 * PI,
            end_zone=1,
            end_bin=1,
            served=3,
        ),
        SubTour(
            vehicle=5,
            k=1,
            start_zone=1,
            latest_start_s=650.0,
            value_s=520.0 - 2 * PI,
            end_zone=1,
            end_bin=1,
            served=2,
        ),
    ]


@pytest.mark.parametrize("seed", range(25))
def test_latest_start_is_the_last_feasible_start(seed):
    rng = np.random.default_rng(seed)
    ctx = line_context(sorted(rng.uniform(0, 1500, 12).round()), [0] * 12, [int(rng.integers(12))])
    tm = timing_of(ctx)
    veh = plan(1, int(ctx.zoning.centroids[0]), 0.0)
    rq, sched = {}, ()
    for rid in range(4):
        o, d = rng.choice(12, size=2, replace=False)
        r = request(ctx, rid, float(rng.integers(0, 600)), int(o), int(d))
        ins = best_insertion(veh, sched, r, rq, tm)
        if ins is not None:
            rq[r.id], sched = r, ins.schedule
    if not sched:
        return
    tau, _ = latest_start(sched, rq, veh.node, tm, 4)
    start = plan(1, veh.node, tau)
    assert check(start, sched, rq, tm) is None
    assert check(plan(1, veh.node, tau + 0.01), sched, rq, tm) is not None


# --- disagreeing samples and parallel workers ------------------------------------------------


def _three_zone_case():
    ctx = line_context(
        [0, 100, 200, 500, 600, 700, 1000, 1100, 1200], [0, 0, 0, 1, 1, 1, 2, 2, 2], [1, 4, 7]
    )
    onboard = request(ctx, 1, NOW - 100.0, 0, 8)
    busy = plan(
        20,
        2,
        onboard=(onboard.id,),
        ride_deadline_s={onboard.id: NOW + 2000.0},
        schedule=(dropoff_stop(onboard),),
    )
    idle = [plan(i, i % 3) for i in range(1, 9)]
    snap = snapshot([*idle, busy], idle=range(1, 9), requests={onboard.id: onboard})
    forecast = rates(3, {(1, 1): 6.0, (2, 2): 3.0, (1, 2): 2.0, (2, 0): 1.0})
    return ctx, snap, forecast


def test_first_stage_moves_into_a_zone_are_at_most_the_largest_per_sample_need():
    ctx, snap, forecast = _three_zone_case()
    res = SamplingRepositioner(samples=4).plan(snap, forecast, ctx, np.random.default_rng(11))
    c = ctx.zoning.centroid_time_s
    inflow = {}
    for (_, d), n in res.ilp.moves.items():
        inflow[d] = inflow.get(d, 0) + n
    assert inflow  # the case does move vehicles
    for d, n in inflow.items():
        need = [
            len(
                {
                    t.vehicle
                    for t in s.tours
                    if t.start_zone == d and NOW + c[0, d] <= t.latest_start_s
                }
            )
            for s in res.samples
        ]
        assert n <= max(need)


def test_results_do_not_depend_on_the_number_of_workers():
    ctx, snap, forecast = _three_zone_case()
    one = SamplingRepositioner(workers=1).plan(snap, forecast, ctx, np.random.default_rng(5))
    two = SamplingRepositioner(workers=2).plan(snap, forecast, ctx, np.random.default_rng(5))
    assert one.orders == two.orders and one.orders
    assert one.ilp.served == two.ilp.served
    for a, b in zip(one.samples, two.samples, strict=True):
        assert a.tours == b.tours and a.idle_gain.tolist() == b.idle_gain.tolist()
    world = build_world(snap, forecast, ctx, horizon_s=2700.0, step_s=60.0)
    three = run_samples(world, seed=9, samples=3, workers=3)
    assert [o.tours for o in three] == [o.tours for o in run_samples(world, seed=9, samples=3)]


def test_bad_options_are_rejected_by_name():
    with pytest.raises(ValueError, match="gamma"):
        SamplingRepositioner(gamma=1.5)
    with pytest.raises(ValueError, match="samples"):
        SamplingRepositioner(samples=0)
    ctx = line_context(*TWO_ZONES)
    with pytest.raises(ValueError, match="shape"):
        SamplingRepositioner()(
            snapshot([]), FixedForecast(np.zeros((1, 2, 2))), ctx, np.random.default_rng(0)
        )


def test_lp_and_cp_sat_reach_the_same_optimum():
    ctx, snap, forecast = _three_zone_case()
    res = SamplingRepositioner().plan(snap, forecast, ctx, np.random.default_rng(5))
    inp = IlpInput(
        now_s=NOW,
        bin_s=900.0,
        bins=3,
        gamma=0.5,
        zone_time_s=np.asarray(ctx.zoning.centroid_time_s, dtype=np.float64),
        idle_now=res.idle_now,
        samples=res.samples,
    )
    auto, cp = solve_sampling_ilp(inp), solve_sampling_ilp(inp, method="cp-sat")
    assert auto.status == cp.status == "OPTIMAL"
    assert auto.objective_s == cp.objective_s < 0
    assert len(auto.served) == len(cp.served) > 0


def _latest_start_by_check(sched, rq, node, tm, capacity):
    """The definition: τ from a no-wait pass (`stop_times`), then `check` from τ."""
    no_wait = {rid: replace(r, time_s=-math.inf) for rid, r in rq.items()}
    times = stop_times(_empty(node, 0.0, capacity), sched, no_wait, tm)
    slack = [rq[s.request_id].latest_pickup_s - st.begin_s
             for s, st in zip(sched, times, strict=True) if s.is_pickup]  # fmt: skip
    if not slack:
        return None
    start = _empty(node, min(slack), capacity)
    if check(start, sched, rq, tm) is not None:
        return None
    return min(slack), stop_times(start, sched, rq, tm)[-1].departure_s


def _empty(node, t, capacity):
    return VehiclePlan(VehicleId(-1), NodeId(node), t, capacity)


@pytest.mark.parametrize("seed", range(40))
def test_latest_start_agrees_with_check_including_capacity_and_ride_times(seed):
    rng = np.random.default_rng(seed)
    ctx = line_context(sorted(rng.uniform(0, 1500, 10).round()), [0] * 10, [int(rng.integers(10))])
    tm = timing_of(ctx)
    rq = {}
    for rid in range(3):
        o, d = rng.choice(10, size=2, replace=False)
        rq[rid] = request(ctx, rid, float(rng.integers(0, 900)), int(o), int(d))
    # any order with each pick-up before its drop-off: ride times and windows may break
    order = list(rng.permutation([*rq, *rq]))
    seen: set = set()
    sched = []
    for rid in order:
        sched.append(dropoff_stop(rq[rid]) if rid in seen else pickup_stop(rq[rid]))
        seen.add(rid)
    sched = tuple(sched)
    node = NodeId(int(rng.integers(10)))  # any start node: a far one can break the windows
    for capacity in (1, 2, 4):  # below the schedule's peak load: infeasible from any start
        assert latest_start(sched, rq, node, tm, capacity) == _latest_start_by_check(
            sched, rq, node, tm, capacity
        )


def test_latest_start_is_none_when_a_ride_time_breaks_from_any_start():
    ctx = line_context([0, 100, 1400, 1500], [0] * 4, [0])
    tm = timing_of(ctx)
    a, b = request(ctx, 0, 0.0, 0, 1), request(ctx, 1, 1400.0, 2, 3)  # both windows hold
    sched = (pickup_stop(a), pickup_stop(b), dropoff_stop(b), dropoff_stop(a))  # a rides 3000 m
    assert latest_start(sched, {0: a, 1: b}, NodeId(0), tm, 4) is None
    assert _latest_start_by_check(sched, {0: a, 1: b}, NodeId(0), tm, 4) is None
