"""One sampling-repositioning step on a synthetic city; prints wall times per stage as JSON.

City: a 40 x 50 grid (2,000 nodes, links of 60-100 s), 100 zones of 4 x 5 nodes (every node
within 360 s of its zone's centroid), 200 vehicles (100 with schedules, 20 on repositioning legs,
80 idle) and a peak-hour forecast of ~1,500 requests/hour (gravity by centroid time) over
H = 2700 s with N_S = 3.

    python benchmarks/bench_sampling.py [--steps 5] [--workers 1] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import statistics
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from repositioner.base import Context, FleetSnapshot
from repositioner.sampling import (
    SamplingRepositioner,
    build_world,
    idle_per_zone,
    orders_from_moves,
    run_samples,
)
from repositioner.sampling_ilp import IlpInput, solve_sampling_ilp
from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.network import RoadNetwork
from services.schedules import Timing, best_insertion
from services.zones import Zoning

ROWS, COLS, ZR, ZC = 40, 50, 4, 5
PARAMS = ServiceParams()
NOW = 8 * 3600.0


def grid_city(rng: np.random.Generator) -> Context:
    n = ROWS * COLS
    node = np.arange(n).reshape(ROWS, COLS)
    pairs = [
        (node[:, :-1].ravel(), node[:, 1:].ravel()),
        (node[:-1, :].ravel(), node[1:, :].ravel()),
    ]
    a = np.concatenate([p[0] for p in pairs])
    b = np.concatenate([p[1] for p in pairs])
    link_s = rng.uniform(60.0, 100.0, a.size)
    frm, to, w = np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([link_s, link_s])
    graph = csr_matrix((w, (frm, to)), shape=(n, n))
    dist, pred = dijkstra(graph, directed=True, return_predecessors=True)
    rows, cols = np.divmod(np.arange(n), COLS)
    zone = (rows // ZR) * (COLS // ZC) + cols // ZC
    cents = []
    for z in range(zone.max() + 1):
        members = np.flatnonzero(zone == z)
        cents.append(members[np.argmin(dist[np.ix_(members, members)].max(axis=1))])
    cents = np.asarray(cents, dtype=np.int32)
    tt = dist.astype(np.float32)
    net = RoadNetwork(
        external_ids=np.arange(n, dtype=np.int64),
        lon=cols.astype(float),
        lat=rows.astype(float),
        edge_from=frm.astype(np.int32),
        edge_to=to.astype(np.int32),
        edge_length_m=w * 10.0,
        edge_time_s=w,
        raw_time_s=tt,
        distance_m=tt * 10.0,
        predecessor=pred.astype(np.int32),
        access=np.ones(n, dtype=bool),
        name="grid",
    )
    zoning = Zoning(
        centroids=cents,
        zone_of_node=zone.astype(np.int32),
        centroid_time_s=tt[np.ix_(cents, cents)],
        access=np.ones(n, dtype=bool),
        labels=np.arange(len(cents)),
    )
    return Context(network=net, zoning=zoning, params=PARAMS)


def fleet(ctx: Context, rng: np.random.Generator) -> FleetSnapshot:
    net = ctx.network
    tm = Timing(tt_flat=net.tt_flat, node_count=net.node_count, boarding_s=PARAMS.boarding_s)
    n = net.node_count
    vehicles, idle, legs, requests = [], [], {}, {}
    rid = 0
    for vid in range(200):
        v = VehiclePlan(VehicleId(vid), NodeId(int(rng.integers(n))), NOW, PARAMS.capacity_seats)
        if vid < 100:  # en route with 1-3 requests picked near by
            sched: tuple = ()
            for _ in range(int(rng.integers(1, 4))):
                near = np.flatnonzero(net.time_s[v.node] < 300.0)
                o, d = int(rng.choice(near)), int(rng.integers(n))
                r = Request.create(
                    RequestId(rid),
                    NOW - float(rng.uniform(0, 120)),
                    NodeId(o),
                    NodeId(d),
                    direct_time_s=float(net.time_s[o, d]),
                    direct_distance_m=float(net.distance_m[o, d]),
                    params=PARAMS,
                )
                rid += 1
                ins = best_insertion(v, sched, r, requests, tm)
                if ins is not None:
                    requests[r.id], sched = r, ins.schedule
            v = VehiclePlan(v.id, v.node, v.time_s, v.capacity_seats, schedule=sched)
        elif vid < 120:
            target = NodeId(int(rng.choice(ctx.zoning.centroids)))
            legs[v.id] = (target, NOW + float(net.time_s[v.node, target]))
        else:
            idle.append(v.id)
        vehicles.append(v)
    return FleetSnapshot(NOW, tuple(vehicles), tuple(idle), legs, requests, (), ())


@dataclass(frozen=True)
class GravityForecast:
    per_hour: float
    centroid_time_s: np.ndarray

    def rates(self, now_s, *, horizon_s, bin_s, recent_requests):
        w = np.exp(-self.centroid_time_s.astype(np.float64) / 900.0)
        per_bin = w / w.sum() * self.per_hour * bin_s / 3600.0
        return np.repeat(per_bin[None], int(np.ceil(horizon_s / bin_s)), axis=0)


def one_step(ctx, snap, forecast, rep: SamplingRepositioner, seed: int) -> dict:
    t0 = time.perf_counter()
    world = build_world(snap, forecast, ctx, horizon_s=rep.horizon_s, step_s=rep.step_s)
    t1 = time.perf_counter()
    outcomes = run_samples(world, seed=seed, samples=rep.samples, workers=rep.workers)
    t2 = time.perf_counter()
    ilp = solve_sampling_ilp(
        IlpInput(
            world.now_s,
            world.bin_s,
            world.bins,
            rep.gamma,
            np.asarray(ctx.zoning.centroid_time_s, dtype=np.float64),
            idle_per_zone(snap, world),
            outcomes,
        ),
        time_limit_s=rep.ilp_time_limit_s,
    )
    orders = orders_from_moves(ilp.moves, snap, world)
    t3 = time.perf_counter()
    return {
        "build_s": t1 - t0,
        "forward_sim_s": t2 - t1,
        "ilp_s": t3 - t2,
        "total_s": t3 - t0,
        "requests": [o.requests for o in outcomes],
        "pooled": [o.pooled for o in outcomes],
        "hypothetical": [o.hypothetical for o in outcomes],
        "sub_tours": [len(o.tours) for o in outcomes],
        "ilp_variables": ilp.variables,
        "ilp_status": ilp.status,
        "ilp_solver": ilp.solver,
        "hit_time_limit": ilp.hit_time_limit,
        "orders": len(orders),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(2024)
    ctx = grid_city(rng)
    snap = fleet(ctx, rng)
    forecast = GravityForecast(1500.0, ctx.zoning.centroid_time_s)
    rep = SamplingRepositioner(workers=args.workers)
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        one_step(ctx, snap, forecast, rep, seed=0)
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(25)
        return
    runs = [one_step(ctx, snap, forecast, rep, seed=s) for s in range(args.steps)]
    keys = ("build_s", "forward_sim_s", "ilp_s", "total_s")
    print(
        json.dumps(
            {
                "city": {
                    "nodes": ctx.network.node_count,
                    "zones": int(ctx.zoning.zone_count),
                    "vehicles": len(snap.vehicles),
                    "idle": len(snap.idle),
                    "per_hour": 1500,
                },
                "workers": args.workers,
                "steps": args.steps,
                "median": {k: round(statistics.median(r[k] for r in runs), 3) for k in keys},
                "max": {k: round(max(r[k] for r in runs), 3) for k in keys},
                "runs": runs,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
