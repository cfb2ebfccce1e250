"""Forecasts and the comparison repositioners (React, QT, Hor) on tiny hand-built zonings."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from repositioner import zone_lp
from repositioner.base import Context, FleetSnapshot, RepositionOrder
from repositioner.forecasts import (
    HistoricalForecast,
    MyopicForecast,
    PerfectForecast,
    make_forecast,
)
from repositioner.registry import make_repositioner
from repositioner.simple import QT, Hor, NoRepositioning, React
from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.network import RoadNetwork
from services.zones import Zoning

PARAMS = ServiceParams()


def network(time_s: np.ndarray) -> RoadNetwork:
    t = np.asarray(time_s, dtype=np.float32)
    n = t.shape[0]
    no_edges = np.zeros(0, dtype=np.int32)
    return RoadNetwork(
        external_ids=np.arange(n, dtype=np.int64),
        lon=np.zeros(n),
        lat=np.zeros(n),
        edge_from=no_edges,
        edge_to=no_edges,
        edge_length_m=np.zeros(0),
        edge_time_s=np.zeros(0),
        raw_time_s=t,
        distance_m=t * 10,
        predecessor=np.full((n, n), -1, dtype=np.int32),
        access=np.ones(n, dtype=bool),
    )


def zoning(zone_of_node: list[int], centroids: list[int], centroid_time_s) -> Zoning:
    return Zoning(
        centroids=np.array(centroids, dtype=np.int32),
        zone_of_node=np.array(zone_of_node, dtype=np.int32),
        centroid_time_s=np.array(centroid_time_s, dtype=np.float32),
        access=np.ones(len(zone_of_node), dtype=bool),
        labels=np.arange(len(centroids)),
    )


def req(rid: int, t: float, o: int, d: int) -> Request:
    return Request.create(
        RequestId(rid),
        t,
        NodeId(o),
        NodeId(d),
        direct_time_s=60.0,
        direct_distance_m=600.0,
        params=PARAMS,
    )


def snapshot(
    vehicles: dict[int, int], idle: list[int], *, rejected=(), recent=(), now_s: float = 0.0
) -> FleetSnapshot:
    plans = [VehiclePlan(VehicleId(v), NodeId(n), now_s, 4) for v, n in sorted(vehicles.items())]
    return FleetSnapshot(
        now_s=now_s,
        vehicles=plans,
        idle=tuple(VehicleId(v) for v in sorted(idle)),
        repositioning_until={},
        requests={},
        rejected_since_last=tuple(rejected),
        recent_requests=tuple(recent),
    )


@dataclass
class FixedForecast:
    """λ per zone pair over any horizon, spread evenly over the bins asked for."""

    lam: np.ndarray

    def rates(self, now_s, *, horizon_s, bin_s, recent_requests):
        n = int(np.ceil(horizon_s / bin_s))
        return np.repeat(np.asarray(self.lam, dtype=float)[None] / n, n, axis=0)


def orders(*pairs: tuple[int, int]) -> list[RepositionOrder]:
    return [RepositionOrder(VehicleId(v), NodeId(n)) for v, n in pairs]


# ---------------------------------------------------------------- forecasts

# nodes 0, 1 -> zone 0; nodes 2, 3 -> zone 1; node 4 in no zone
FZ = zoning([0, 0, 1, 1, -1], [0, 2], [[0, 100], [100, 0]])
DAY = [
    req(1, 10.0, 0, 2),  # bin 0, z0 -> z1
    req(2, 100.0, 1, 0),  # bin 0, z0 -> z0
    req(3, 500.0, 4, 0),  # no zone: not counted
    req(4, 950.0, 2, 1),  # bin 1, z1 -> z0
    req(5, 1799.0, 0, 3),  # bin 1, z0 -> z1
    req(6, 1800.0, 3, 2),  # bin 2, z1 -> z1
]
BIN0 = np.array([[1.0, 1.0], [0.0, 0.0]])
BIN1 = np.array([[0.0, 1.0], [1.0, 0.0]])
BIN2 = np.array([[0.0, 0.0], [0.0, 1.0]])


def test_perfect_counts_per_aligned_bin_exact():
    f = PerfectForecast(DAY, FZ)
    np.testing.assert_array_equal(f.counts, np.stack([BIN0, BIN1, BIN2]))
    got = f.rates(0.0, horizon_s=2700.0, bin_s=900.0, recent_requests=())
    np.testing.assert_array_equal(got, np.stack([BIN0, BIN1, BIN2]))
    # after the last request: nothing; coarser bins: sums
    assert not f.rates(2700.0, horizon_s=900.0, bin_s=900.0, recent_requests=()).any()
    coarse = f.rates(0.0, horizon_s=1800.0, bin_s=1800.0, recent_requests=())
    np.testing.assert_array_equal(coarse, (BIN0 + BIN1)[None])


def test_perfect_partial_bin_takes_overlapping_fractions():
    f = PerfectForecast(DAY, FZ)
    got = f.rates(450.0, horizon_s=1800.0, bin_s=900.0, recent_requests=())
    assert got.shape == (2, 2, 2)
    np.testing.assert_allclose(got[0], 0.5 * BIN0 + 0.5 * BIN1, atol=1e-12)
    np.testing.assert_allclose(got[1], 0.5 * BIN1 + 0.5 * BIN2, atol=1e-12)
    # horizon not a multiple of the bin: T = ceil(1000 / 900) = 2 full bins
    assert f.rates(0.0, horizon_s=1000.0, bin_s=900.0, recent_requests=()).shape == (2, 2, 2)


def test_myopic_repeats_last_interval_scaled_to_bin():
    recent = DAY[:3]  # two counted requests (BIN0), one outside every zone
    f = MyopicForecast(FZ)
    got = f.rates(900.0, horizon_s=2700.0, bin_s=900.0, recent_requests=recent)
    np.testing.assert_array_equal(got, np.stack([BIN0] * 3))
    half = f.rates(900.0, horizon_s=900.0, bin_s=450.0, recent_requests=recent)
    np.testing.assert_array_equal(half, np.stack([0.5 * BIN0] * 2))
    longer = MyopicForecast(FZ, interval_s=1800.0)
    got = longer.rates(900.0, horizon_s=900.0, bin_s=900.0, recent_requests=recent)
    np.testing.assert_array_equal(got, (0.5 * BIN0)[None])
    assert not f.rates(0.0, horizon_s=900.0, bin_s=900.0, recent_requests=()).any()


def test_historical_by_time_of_day_and_averaged_over_days():
    other = [req(10, 3600.0 + 10, 0, 2), req(11, 86_400.0 + 3600.0 + 5, 0, 2)]  # 01:00 twice
    f = HistoricalForecast(other, FZ)
    expect = np.array([[0.0, 2.0], [0.0, 0.0]])
    np.testing.assert_array_equal(
        f.rates(3600.0, horizon_s=900.0, bin_s=900.0, recent_requests=())[0], expect
    )
    # the same time of day on a later day
    np.testing.assert_array_equal(
        f.rates(2 * 86_400.0 + 3600.0, horizon_s=900.0, bin_s=900.0, recent_requests=())[0],
        expect,
    )
    avg = HistoricalForecast(other, FZ, more_days=[[]])
    np.testing.assert_array_equal(
        avg.rates(3600.0, horizon_s=900.0, bin_s=900.0, recent_requests=())[0], expect / 2
    )


def test_historical_query_across_midnight_wraps():
    other = [req(1, 86_400.0 - 100.0, 0, 2), req(2, 50.0, 2, 1)]
    f = HistoricalForecast(other, FZ)
    got = f.rates(86_400.0 - 450.0, horizon_s=900.0, bin_s=900.0, recent_requests=())
    np.testing.assert_allclose(got[0], [[0.0, 0.5], [0.5, 0.0]], atol=1e-12)


def test_make_forecast_names_and_errors():
    assert isinstance(make_forecast("perfect", zoning=FZ, requests=DAY), PerfectForecast)
    assert isinstance(make_forecast("Myopic", zoning=FZ), MyopicForecast)
    hist = make_forecast("historical", zoning=FZ, other_days=[DAY, DAY])
    assert isinstance(hist, HistoricalForecast) and hist.day_count == 2
    with pytest.raises(ValueError, match="perfect, myopic, historical"):
        make_forecast("oracle", zoning=FZ)
    with pytest.raises(ValueError, match="other_days"):
        make_forecast("historical", zoning=FZ)
    with pytest.raises(ValueError, match="horizon_s"):
        PerfectForecast(DAY, FZ).rates(0.0, horizon_s=0.0, bin_s=900.0, recent_requests=())


# ---------------------------------------------------------------- React

# nodes 0..3, one zone each; vehicles at 0 and 1, rejected origins at 2 and 3
REACT_T = np.array(
    [
        [0, 50, 60, 120],
        [50, 0, 120, 600],
        [60, 120, 0, 70],
        [120, 600, 70, 0],
    ]
)
REACT_Z = zoning([0, 1, 2, 3], [0, 1, 2, 3], REACT_T)
REACT_CTX = Context(network(REACT_T), REACT_Z, PARAMS)


def test_react_min_total_time_beats_greedy_nearest():
    # greedy: vehicle 7 (node 0) takes the nearest origin 2 (60 s), vehicle 3 then drives 600 s
    # to node 3 (total 660 s); the assignment sends 7 -> 3 and 3 -> 2 (120 + 120 = 240 s).
    snap = snapshot({3: 1, 7: 0}, [3, 7], rejected=[req(1, 0.0, 2, 0), req(2, 0.0, 3, 0)])
    got = React()(snap, FixedForecast(np.zeros((4, 4))), REACT_CTX, np.random.default_rng(0))
    assert got == orders((3, 2), (7, 3))


def test_react_more_vehicles_than_origins_and_only_idle():
    rejected = [req(1, 0.0, 2, 0)]
    snap = snapshot({1: 0, 2: 1, 3: 3}, [2, 3], rejected=rejected)  # vehicle 1 is busy
    got = React()(snap, FixedForecast(np.zeros((4, 4))), REACT_CTX, np.random.default_rng(0))
    assert got == orders((3, 2))  # node 3 is 70 s from node 2, node 1 is 120 s
    assert React()(snapshot({1: 0}, [1]), None, REACT_CTX, np.random.default_rng(0)) == []


def test_react_own_zone_only_when_allowed():
    z = zoning([0, 0, 1, 1], [0, 2], [[0, 100], [100, 0]])
    ctx = Context(network(REACT_T), z, PARAMS)
    # vehicle 1 at node 1 shares zone 0 with origin node 0; vehicle 2 at node 3 is in zone 1
    snap = snapshot({1: 1, 2: 3}, [1, 2], rejected=[req(1, 0.0, 0, 2)])
    assert React(allow_same_zone=False)(snap, None, ctx, np.random.default_rng(0)) == orders((2, 0))
    assert React()(snap, None, ctx, np.random.default_rng(0)) == orders((1, 0))


# ---------------------------------------------------------------- QT

# three zones on nodes 0, 1, 2 (node i is the centroid of zone i); 0 -> 2 is direct (250 s)
QT_T = np.array([[0, 100, 250], [100, 0, 200], [250, 200, 0]])
QT_Z = zoning([0, 1, 2], [0, 1, 2], QT_T)
QT_CTX = Context(network(QT_T), QT_Z, PARAMS)


def test_qt_spare_vehicles_without_demand_are_sent_out():
    snap = snapshot({1: 0, 2: 0, 3: 0}, [1, 2, 3])  # Ī = 1: zone 0 has 2 spare
    got = QT()(snap, FixedForecast(np.zeros((3, 3))), QT_CTX, np.random.default_rng(5))
    assert len(got) == 2
    assert sorted(o.target_node for o in got) == [1, 2]
    assert [o.vehicle_id for o in got] == sorted(o.vehicle_id for o in got)


def test_qt_net_source_of_trips_receives_vehicles():
    lam = np.zeros((3, 3))
    lam[0, 1] = 10.0  # zone 0 sends 10 trips to zone 1 within the horizon
    snap = snapshot({1: 0, 2: 1, 3: 2}, [1, 2, 3])  # balanced idle vehicles
    # outflow - inflow: zone 0 = 0.7 * (0 - 10) = -7, zone 1 = +7 -> β_10 = 7; zone 1 has one
    flows = zone_lp.qt_flows(QT_T, np.array([-7.0, 7.0, 0.0]))
    np.testing.assert_allclose(flows, [[0, 0, 0], [7, 0, 0], [0, 0, 0]], atol=1e-9)
    got = QT()(snap, FixedForecast(lam), QT_CTX, np.random.default_rng(0))
    assert got == orders((2, 0))


def test_qt_lp_equals_hand_computed_optimum():
    # sources A=0 (+2), B=1 (+1); sinks C=2 (-2), D=3 (-1); other arcs cost 1000
    c = np.full((4, 4), 1000.0)
    np.fill_diagonal(c, 0.0)
    c[0, 2], c[0, 3], c[1, 2], c[1, 3] = 10.0, 30.0, 20.0, 50.0
    flows = zone_lp.qt_flows(c, np.array([2.0, 1.0, -2.0, -1.0]))
    expect = np.zeros((4, 4))
    expect[0, 2] = expect[0, 3] = expect[1, 2] = 1.0  # cost 60 (A->C twice + B->D costs 70)
    np.testing.assert_allclose(flows, expect, atol=1e-9)


def test_qt_lp_empty_or_infeasible_gives_zero_flows():
    assert not zone_lp.qt_flows(np.zeros((2, 2)), np.zeros(2)).any()
    no_arcs = np.full((2, 2), np.inf)
    assert not zone_lp.qt_flows(no_arcs, np.array([1.0, -1.0])).any()


# ---------------------------------------------------------------- Hor

# zone 0 holds the vehicles; zone 1 at 300 s, zone 2 at 900 s (w = 5/6 and 1/2 for H = 1800 s)
HOR_T = np.array([[0, 300, 900], [300, 0, 600], [900, 600, 0]])
HOR_Z = zoning([0, 1, 2], [0, 1, 2], HOR_T)
HOR_CTX = Context(network(HOR_T), HOR_Z, PARAMS)


def demand_from(lam_d: list[float]) -> np.ndarray:
    """λ_od with all of zone d's demand on the pair d -> d."""
    return np.diag(np.array(lam_d, dtype=float))


def test_hor_nearer_of_two_equal_demand_zones_gets_the_vehicle():
    z = zoning([0, 1, 2], [0, 1, 2], [[0, 300, 600], [300, 0, 600], [600, 600, 0]])
    ctx = Context(network(z.centroid_time_s), z, PARAMS)
    snap = snapshot({4: 0}, [4])
    got = Hor()(snap, FixedForecast(demand_from([0, 10, 10])), ctx, np.random.default_rng(0))
    assert got == orders((4, 1))


def test_hor_weighted_supply_never_exceeds_mu_lambda():
    idle = np.array([5, 0, 0])
    lam_d = np.array([0.0, 20.0, 10.0])
    moves = zone_lp.hor_moves(HOR_T, idle, lam_d, horizon_s=1800.0, mu=0.1, epsilon_per_s=1e-6)
    # cap zone 1: 2.0 -> two vehicles at w = 5/6; cap zone 2: 1.0 -> exactly two at w = 1/2
    expect = np.zeros((3, 3), dtype=int)
    expect[0, 1] = expect[0, 2] = 2
    np.testing.assert_array_equal(moves, expect)
    weight = 1.0 - HOR_T / 1800.0
    assert np.all((weight * moves).sum(axis=0) <= 0.1 * lam_d + 1e-12)
    assert moves.sum(axis=1)[0] <= idle[0]


def test_hor_solution_equals_hand_computed_optimum():
    # zone 0: 2 idle, λ=10 (cap 1); zone 1: 1 idle, λ=30 (cap 3), 360 s away (w = 0.8).
    # Staying in 0 gains 10 for one vehicle; moving to 1 gains 24 each: both move (48 > 34),
    # zone 1's own vehicle stays (weighted supply 1 + 1.6 = 2.6 <= 3).
    c = np.array([[0, 360, 900], [360, 0, 900], [900, 900, 0]])
    moves = zone_lp.hor_moves(
        c,
        np.array([2, 1, 0]),
        np.array([10.0, 30.0, 0.0]),
        horizon_s=1800.0,
        mu=0.1,
        epsilon_per_s=1e-6,
    )
    np.testing.assert_array_equal(moves, [[0, 2, 0], [0, 1, 0], [0, 0, 0]])
    z = zoning([0, 1, 2], [0, 1, 2], c)
    snap = snapshot({1: 0, 2: 0, 3: 1}, [1, 2, 3])
    got = Hor()(
        snap,
        FixedForecast(demand_from([10, 30, 0])),
        Context(network(c), z, PARAMS),
        np.random.default_rng(0),
    )
    assert got == orders((1, 1), (2, 1))


def test_hor_without_demand_or_out_of_horizon_sends_nothing():
    snap = snapshot({1: 0}, [1])
    rng = np.random.default_rng(0)
    assert Hor()(snap, FixedForecast(np.zeros((3, 3))), HOR_CTX, rng) == []
    # demand only in zone 2, 900 s away, with a 600 s horizon: out of reach
    assert Hor(horizon_s=600.0)(snap, FixedForecast(demand_from([0, 0, 50])), HOR_CTX, rng) == []
    assert not zone_lp.hor_moves(
        HOR_T, np.zeros(3, dtype=int), np.ones(3), horizon_s=1800.0, mu=0.1, epsilon_per_s=0.0
    ).any()


# ---------------------------------------------------------------- determinism, registry


@pytest.mark.parametrize("algorithm", [QT(), Hor()])
def test_same_seed_same_orders(algorithm):
    vehicles = {v: 0 for v in range(1, 9)}
    lam = demand_from([0, 40, 30])
    snap = snapshot(vehicles, list(vehicles))
    runs = [algorithm(snap, FixedForecast(lam), HOR_CTX, np.random.default_rng(42)) for _ in "ab"]
    assert runs[0] == runs[1] and runs[0]
    assert all(o.target_node in (1, 2) for o in runs[0])


def test_perfect_forecast_drives_qt_end_to_end():
    requests = [req(i, 60.0 * i, 0, 1) for i in range(1, 11)]  # 10 trips z0 -> z1 in bin 0
    snap = snapshot({1: 0, 2: 1, 3: 2}, [1, 2, 3], now_s=0.0)
    got = QT()(snap, PerfectForecast(requests, QT_Z), QT_CTX, np.random.default_rng(0))
    assert got == orders((2, 0))


def test_registry_builds_by_name_and_rejects_unknown():
    assert isinstance(make_repositioner("none"), NoRepositioning)
    assert isinstance(make_repositioner("react"), React)
    qt = make_repositioner("QT", mu=0.5)
    assert isinstance(qt, QT) and qt.mu == 0.5 and qt.horizon_s == 2700.0
    hor = make_repositioner("hor")
    assert isinstance(hor, Hor) and (hor.mu, hor.horizon_s) == (0.1, 1800.0)
    with pytest.raises(ValueError, match="none, react, qt, hor, sampling"):
        make_repositioner("greedy")
    with pytest.raises(ValueError, match="horizon"):
        make_repositioner("qt", horizon=10)


def test_registry_builds_sampling_lazily():
    from repositioner.sampling import SamplingRepositioner

    built = make_repositioner("sampling", samples=2)
    assert isinstance(built, SamplingRepositioner) and built.samples == 2


def test_hor_repair_drops_farthest_arrival_over_the_cap():
    # 0.5 + 0.5 + 5/6 > cap 1.5 at zone 2: one arrival from zone 0 (900 s, the farthest) goes
    moves = np.array([[0, 0, 2], [0, 0, 1], [0, 0, 0]])
    c = np.array([[0, 300, 900], [300, 0, 300], [900, 300, 0]], dtype=float)
    fixed = zone_lp._within_caps(moves.copy(), c, np.array([0.0, 0.0, 1.5]), 1800.0)
    np.testing.assert_array_equal(fixed, [[0, 0, 1], [0, 0, 1], [0, 0, 0]])
