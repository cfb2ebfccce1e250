"""Properties of the comparison algorithms (ALGORITHMS.md "QT", "Hor") and of the myopic window.

- Hor: the weighted supply cap Σ_o w_od β_od ≤ μ λ_d (eq. 25) holds over *all* origins of a
  destination, the program's optimum is found (checked against brute force on small cases,
  solved to a zero gap), and ties in w λ go to the shorter move (the ε term).
- QT: flows are rounded half up (0.5 -> 1, 1.5 -> 2, 2.5 -> 3), not down and not to even.
- The myopic forecast sees the requests of [now - interval, now), in the embedded run and in the
  snapshot the services' worker reads from the store.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from test_repositioning_simple import FixedForecast, network, snapshot, zoning
from tiny_world import greedy_assign, line_network, make_request, one_zone

from dispatcher.types import AssignmentConfig
from repositioner import zone_lp
from repositioner.base import Context
from repositioner.forecasts import MyopicForecast
from repositioner.simple import QT
from repositioner.store_snapshot import snapshot_from_store
from services.domain import ServiceParams
from services.scenario import Scenario
from services.schedules import Timing
from services.state.memory import MemoryFleetStore
from services.state.records import RequestRecord
from simulator_client.run.embedded import run_embedded

PARAMS = ServiceParams()
H = 1800.0
EPS = 1e-6


# --- Hor ---------------------------------------------------------------------------------------


def hor(cost, idle, lam, mu):
    return zone_lp.hor_moves(
        np.asarray(cost, dtype=float),
        np.asarray(idle),
        np.asarray(lam, dtype=float),
        horizon_s=H,
        mu=mu,
        epsilon_per_s=EPS,
        mip_gap=0.0,  # the program's own optimum (the default stops at a stated 1 % gap)
    )


def hor_value(moves, cost, lam) -> float:
    c = np.array(cost, dtype=float)
    np.fill_diagonal(c, 0.0)
    w = 1.0 - c / H
    return float((moves * (w * np.asarray(lam)[None, :] - EPS * c)).sum())


def hor_cap_excess(moves, cost, lam, mu) -> float:
    """Largest amount by which a destination's weighted supply exceeds μ λ_d."""
    c = np.array(cost, dtype=float)
    np.fill_diagonal(c, 0.0)
    supply = ((1.0 - c / H) * moves).sum(axis=0)
    return float((supply - mu * np.asarray(lam)).max())


def hor_brute_force(cost, idle, lam, mu) -> float:
    """Best objective over every integer β within the supply and the caps."""
    z = len(idle)
    c = np.array(cost, dtype=float)
    np.fill_diagonal(c, 0.0)
    per_origin = []
    for o in range(z):
        dests = [d for d in range(z) if c[o, d] <= H]
        rows = []
        for counts in itertools.product(range(idle[o] + 1), repeat=len(dests)):
            if sum(counts) <= idle[o]:
                row = np.zeros(z, dtype=np.int64)
                row[dests] = counts
                rows.append(row)
        per_origin.append(rows)
    best = 0.0
    for rows in itertools.product(*per_origin):
        moves = np.array(rows)
        if hor_cap_excess(moves, cost, lam, mu) <= 1e-9:
            best = max(best, hor_value(moves, cost, lam))
    return best


def test_hor_caps_a_destinations_supply_over_all_its_origins():
    # Zones 0 and 1 hold one idle vehicle each; zone 2 (λ = 3, cap μλ = 1.5) is 180 s from 0
    # (w = 0.9) and 360 s from 1 (w = 0.8); zone 3 (λ = 1, cap 0.5) is 900 s from 1 (w = 0.5).
    # Both vehicles into zone 2 would weigh 1.7 > 1.5: the vehicle of zone 1 goes to zone 3.
    cost = [
        [0, 2000, 180, 2000],
        [2000, 0, 360, 900],
        [180, 360, 0, 2000],
        [2000, 900, 2000, 0],
    ]
    lam = [0.0, 0.0, 3.0, 1.0]
    moves = hor(cost, [1, 1, 0, 0], lam, mu=0.5)
    expect = np.zeros((4, 4), dtype=np.int64)
    expect[0, 2] = expect[1, 3] = 1
    np.testing.assert_array_equal(moves, expect)
    assert hor_cap_excess(moves, cost, lam, 0.5) <= 1e-9


def random_hor(seed: int):
    rng = np.random.default_rng(seed)
    z = 3 if seed % 2 else 4
    cost = rng.uniform(60.0, 2400.0, (z, z)).round()
    cost = np.minimum(cost, cost.T)
    np.fill_diagonal(cost, 0.0)
    idle = rng.integers(0, 3, z)
    lam = np.where(rng.random(z) < 0.8, rng.uniform(0.0, 20.0, z).round(1), 0.0)
    return cost, idle, lam, float(rng.choice([0.05, 0.1, 0.2]))


@pytest.mark.parametrize("seed", range(25))
def test_hor_finds_the_optimum_within_every_cap(seed):
    cost, idle, lam, mu = random_hor(seed)
    moves = hor(cost, idle, lam, mu)
    assert (moves >= 0).all() and (moves.sum(axis=1) <= idle).all()
    assert hor_cap_excess(moves, cost, lam, mu) <= 1e-9
    best = hor_brute_force(cost, idle.tolist(), lam, mu)
    assert hor_value(moves, cost, lam) >= best - 1e-9 - 1e-4 * abs(best)


def test_hor_brute_force_cases_bind_the_caps():
    # The check above means something only where a cap binds on a destination that several
    # origins could supply: its weighted supply is within the smallest weight of its cap.
    binding = 0
    for seed in range(25):
        cost, idle, lam, mu = random_hor(seed)
        moves = hor(cost, idle, lam, mu)
        w = 1.0 - np.where(np.eye(len(idle), dtype=bool), 0.0, cost) / H
        supply = (w * moves).sum(axis=0)
        could = ((w > 0) & (idle[:, None] > 0)).sum(axis=0)
        binding += bool(((could >= 2) & (mu * lam - supply < w.clip(0).max(axis=0))).any())
    assert binding >= 5


def test_hor_ties_in_weighted_demand_go_to_the_shorter_move():
    # From zone 0: zone 1 at 450 s (w = 0.75, λ = 2) and zone 2 at 900 s (w = 0.5, λ = 3) give
    # the same w λ = 1.5; only ε c separates them, in favour of the shorter move.
    cost = [[0, 450, 900], [450, 0, 450], [900, 450, 0]]
    moves = hor(cost, [1, 0, 0], [0.0, 2.0, 3.0], mu=1.0)
    assert moves[0].tolist() == [0, 1, 0]


# --- QT ----------------------------------------------------------------------------------------

QT_T = np.array([[0.0, 100.0], [100.0, 0.0]])
QT_CTX = Context(network(QT_T), zoning([0, 1], [0, 1], QT_T), PARAMS)


@pytest.mark.parametrize(
    ("idle_in_0", "lam_10", "flow", "sent"),
    [(1, 0.0, 0.5, 1), (3, 0.0, 1.5, 2), (5, 0.0, 2.5, 3), (2, 1.0, 1.4, 1), (3, 1.0, 1.9, 2)],
)
def test_qt_rounds_flows_half_up(idle_in_0, lam_10, flow, sent):
    # zone 0 holds every idle vehicle: outflow = idle_0 - Ī + μ λ_10 (μ = 0.4)
    lam = np.array([[0.0, 0.0], [lam_10, 0.0]])
    net = idle_in_0 - idle_in_0 / 2 + 0.4 * lam_10
    assert math.isclose(net, flow)
    np.testing.assert_allclose(zone_lp.qt_flows(QT_T, np.array([net, -net])), [[0, flow], [0, 0]])
    vehicles = {v: 0 for v in range(1, idle_in_0 + 1)}
    snap = snapshot(vehicles, list(vehicles))
    got = QT(mu=0.4)(snap, FixedForecast(lam), QT_CTX, np.random.default_rng(0))
    assert len(got) == sent and all(o.target_node == 1 for o in got)


# --- the myopic window -------------------------------------------------------------------------


class Recorder:
    """A repositioner that sends nobody and keeps what it saw."""

    def __init__(self) -> None:
        self.seen: list[tuple[float, tuple[int, ...], np.ndarray]] = []

    def __call__(self, snap, forecast, context, rng):
        rates = forecast.rates(
            snap.now_s, horizon_s=900.0, bin_s=900.0, recent_requests=snap.recent_requests
        )
        self.seen.append((snap.now_s, tuple(r.id for r in snap.recent_requests), rates))
        return []


def test_the_embedded_myopic_forecast_sees_the_last_interval_only():
    net = line_network(6)
    zoning_ = one_zone(net)
    times = [0.0, 100.0, 299.0, 300.0, 450.0, 599.0, 600.0, 700.0, 899.0, 1000.0, 1300.0]
    requests = [make_request(i, t, i % 3, 5, net, PARAMS) for i, t in enumerate(times)]
    sc = Scenario(name="line", network=net, zoning=zoning_, requests=tuple(requests), params=PARAMS)
    rec = Recorder()
    interval = 300.0
    run_embedded(
        sc, fleet_size=2, repositioner=rec, forecast=MyopicForecast(zoning_, interval_s=interval),
        assignment_config=AssignmentConfig(), assign=greedy_assign, start_s=0.0, end_s=1500.0,
        seed=1, repositioning_interval_s=interval, progress=False,
    )  # fmt: skip
    assert [now for now, _, _ in rec.seen] == [0.0, 300.0, 600.0, 900.0, 1200.0]
    for now, ids, rates in rec.seen:
        # the snapshot carries the last hour (the learned forecast reads it all) ...
        assert ids == tuple(i for i, t in enumerate(times) if now - 3600.0 <= t < now), f"at {now}"
        # ... and the myopic forecast its last interval: that many requests per interval,
        # 900 / 300 = 3 intervals per bin
        want = [i for i, t in enumerate(times) if now - interval <= t < now]
        assert rates.sum() == pytest.approx(3.0 * len(want)), f"at {now}"


def test_the_store_snapshot_sees_the_last_hour_only():
    net = line_network(6)
    timing = Timing(tt_flat=net.tt_flat, node_count=net.node_count, boarding_s=PARAMS.boarding_s)
    store = MemoryFleetStore()
    times = [100.0, 299.0, 300.0, 450.0, 599.0, 600.0, 601.0, 3999.0, 4000.0, 4100.0]
    for i, t in enumerate(times):
        request = make_request(i, t, 0, 5, net, PARAMS)
        store.add_request(RequestRecord.new(request, client_request_id=f"c{i}", at_s=t))
    snap = snapshot_from_store(
        store, now_s=4000.0, previous_tick_s=3700.0, interval_s=300.0, timing=timing
    )
    assert [r.id for r in snap.recent_requests] == [3, 4, 5, 6, 7]  # [4000 - 3600, 4000)
