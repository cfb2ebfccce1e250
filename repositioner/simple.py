"""The comparison algorithms of the paper's §4.4: no repositioning, React, QT and Hor.

Each is a `Repositioner`: (snapshot, forecast, context, rng) → orders for idle vehicles, sorted by
vehicle id. A vehicle's zone is the zone of its planning node; only `snapshot.idle` vehicles are
sent, never into their own zone. QT and Hor send vehicles to the destination zone's centroid and
ignore idle vehicles whose node lies in no zone (zone -1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from repositioner import zone_lp
from repositioner.base import Context, FleetSnapshot, Forecast, RepositionOrder
from services.ids import NodeId, VehicleId

if TYPE_CHECKING:
    from services.zones import Zoning


@dataclass(frozen=True, slots=True)
class NoRepositioning:
    """Never sends a vehicle."""

    def __call__(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> list[RepositionOrder]:
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class React:
    """Idle vehicles to the origins of requests rejected since the last call (Alonso-Mora 2017).

    Min-total-time rectangular assignment, each vehicle and each rejected request at most once
    (two rejected requests at one node are two origins). A vehicle is not matched to an origin in
    its own zone (unless `allow_same_zone`) nor to its own node; among the allowed pairs the
    assignment first matches as many as possible, then minimises the total time. Rows are
    vehicles by id and columns requests by id, so ties resolve the same way on every run.
    By default a vehicle may go to an origin in its own zone: React targets nodes, and a zone is
    up to 12 minutes across; `allow_same_zone=False` forbids it.
    """

    allow_same_zone: bool = True

    def __call__(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> list[RepositionOrder]:
        rejected = sorted(snapshot.rejected_since_last, key=lambda r: r.id)
        if not snapshot.idle or not rejected:
            return []
        plans = {v.id: v for v in snapshot.vehicles}
        vehicle_ids = sorted(snapshot.idle)
        vehicle_nodes = np.array([plans[v].node for v in vehicle_ids], dtype=np.int64)
        origin_nodes = np.array([r.origin for r in rejected], dtype=np.int64)
        context.network.ensure_rows(vehicle_nodes)
        cost = context.network.time_s[np.ix_(vehicle_nodes, origin_nodes)].astype(np.float64)
        allowed = np.isfinite(cost) & (vehicle_nodes[:, None] != origin_nodes[None, :])
        if not self.allow_same_zone:
            zone_of_node = np.asarray(context.zoning.zone_of_node)
            zv = zone_of_node[vehicle_nodes][:, None]
            zr = zone_of_node[origin_nodes][None, :]
            allowed &= ~((zv == zr) & (zv >= 0))
        if not allowed.any():
            return []
        # A forbidden pair costs more than every allowed pair together, so the optimum uses as
        # few of them as possible (= as many allowed pairs as possible); they are dropped after.
        forbidden_s = float(cost[allowed].sum()) + 1.0
        from scipy.optimize import linear_sum_assignment  # here: scipy.optimize is slow to import

        rows, cols = linear_sum_assignment(np.where(allowed, cost, forbidden_s))
        orders = [
            RepositionOrder(vehicle_ids[i], NodeId(int(origin_nodes[j])))
            for i, j in zip(rows, cols, strict=True)
            if allowed[i, j]
        ]
        return sorted(orders, key=lambda order: order.vehicle_id)


@dataclass(frozen=True, slots=True, kw_only=True)
class QT:
    """Queueing-theoretical rebalancing (Zhang & Pavone 2016) as restated in ALGORITHMS.md.

    LP: min Σ c_od β_od s.t. outflow − inflow of o = (I_o − Ī) + μ Σ_d (λ_do − λ_od), λ the
    forecast over `horizon_s`. Flows are rounded half up; per origin zone the idle vehicles are
    drawn in random order, destinations taken by decreasing rounded flow (ties: lower zone id),
    until the zone has none left.
    """

    mu: float = 0.7
    horizon_s: float = 2700.0

    def __call__(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> list[RepositionOrder]:
        zoning = context.zoning
        by_zone = idle_by_zone(snapshot, zoning)
        idle = np.array([len(v) for v in by_zone], dtype=np.float64)
        if not idle.any():
            return []
        lam = horizon_demand(forecast, snapshot, self.horizon_s, zoning.zone_count)
        net_outflow = (idle - idle.mean()) + self.mu * (lam.sum(axis=0) - lam.sum(axis=1))
        flows = zone_lp.qt_flows(np.asarray(zoning.centroid_time_s), net_outflow)
        moves = np.floor(flows + 0.5).astype(np.int64)
        return orders_from_moves(moves, by_zone, zoning.centroids, rng)


@dataclass(frozen=True, slots=True, kw_only=True)
class Hor:
    """Horizon-based rebalancing (Wallar et al. 2018) as restated in ALGORITHMS.md.

    Integer program of `zone_lp.hor_moves` with λ_d the forecast requests from d over
    `horizon_s`; vehicles of an origin zone are drawn in random order as in QT.
    """

    mu: float = 0.1
    horizon_s: float = 1800.0
    epsilon_per_s: float = 1e-6
    """Cost per second of a move in objective units (expected requests): breaks ties only."""
    mip_gap: float = zone_lp.DEFAULT_HOR_GAP
    """Relative optimality gap at which the solver stops (deterministic, unlike a time limit)."""
    time_limit_s: float = zone_lp.DEFAULT_HOR_TIME_LIMIT_S
    """Safety net only; a solve that reaches it is counted (kpis.json 'solver')."""

    def __call__(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> list[RepositionOrder]:
        return self.counted(snapshot, forecast, context, rng)[0]

    def counted(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> tuple[list[RepositionOrder], dict[str, float]]:
        """The orders and the solve's counts for kpis.json's solver block."""
        zoning = context.zoning
        by_zone = idle_by_zone(snapshot, zoning)
        idle = np.array([len(v) for v in by_zone], dtype=np.int64)
        if not idle.any():
            return [], {}
        lam = horizon_demand(forecast, snapshot, self.horizon_s, zoning.zone_count)
        solution = zone_lp.hor_solve(
            np.asarray(zoning.centroid_time_s),
            idle,
            lam.sum(axis=1),
            horizon_s=self.horizon_s,
            mu=self.mu,
            epsilon_per_s=self.epsilon_per_s,
            mip_gap=self.mip_gap,
            time_limit_s=self.time_limit_s,
        )
        orders = orders_from_moves(solution.moves, by_zone, zoning.centroids, rng)
        return orders, solution.solver_counts()


def idle_by_zone(snapshot: FleetSnapshot, zoning: Zoning) -> list[list[VehicleId]]:
    """Idle vehicle ids per zone (sorted), by the zone of each vehicle's planning node."""
    zone_of_node = np.asarray(zoning.zone_of_node)
    plans = {v.id: v for v in snapshot.vehicles}
    by_zone: list[list[VehicleId]] = [[] for _ in range(zoning.zone_count)]
    for vid in sorted(snapshot.idle):
        zone = int(zone_of_node[plans[vid].node])
        if zone >= 0:
            by_zone[zone].append(vid)
    return by_zone


def horizon_demand(
    forecast: Forecast, snapshot: FleetSnapshot, horizon_s: float, zone_count: int
) -> np.ndarray:
    """λ_od: forecast requests in [now, now + horizon_s) per zone pair, as one bin (Z, Z)."""
    rates = forecast.rates(
        snapshot.now_s,
        horizon_s=horizon_s,
        bin_s=horizon_s,
        recent_requests=snapshot.recent_requests,
    )
    rates = np.asarray(rates, dtype=np.float64)
    if rates.ndim != 3 or rates.shape[1:] != (zone_count, zone_count):
        raise ValueError(
            f"forecast rates have shape {rates.shape}, expected (T, {zone_count}, {zone_count})"
        )
    return rates.sum(axis=0)


def orders_from_moves(
    moves: np.ndarray,
    by_zone: list[list[VehicleId]],
    centroids: np.ndarray,
    rng: np.random.Generator,
) -> list[RepositionOrder]:
    """Orders for integer zone moves: per origin zone, idle vehicles in random order fill the
    destinations by decreasing move count (ties: lower zone id) until the zone has none left.
    The diagonal (staying) is ignored."""
    orders: list[RepositionOrder] = []
    for o, vehicles in enumerate(by_zone):
        counts = np.asarray(moves[o], dtype=np.int64).copy()
        counts[o] = 0
        if not vehicles or not counts.any():
            continue
        destinations = sorted(np.flatnonzero(counts > 0).tolist(), key=lambda d: (-counts[d], d))
        slots = [d for d in destinations for _ in range(int(counts[d]))]
        drawn = rng.permutation(len(vehicles))
        for k, d in zip(drawn, slots, strict=False):
            orders.append(RepositionOrder(vehicles[int(k)], NodeId(int(centroids[d]))))
    return sorted(orders, key=lambda order: order.vehicle_id)
