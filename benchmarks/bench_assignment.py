"""Wall time of one batch assignment on a synthetic city; prints one JSON line.

    python benchmarks/bench_assignment.py [--vehicles 200] [--requests 20] [--batches 30]
        [--method v2rb|insertion] [--reassign] [--chicago] [--profile]

The city is a grid (default 40 x 50 = 2,000 nodes) with random link times of 20–40 s. Vehicles
start at random nodes; each 60 s batch brings `--requests` random trips; between batches the
vehicles drive their schedules along fastest paths (the planning position is the next node passed
after the batch time, as in the world). `--chicago` uses the clipped Chicago TNTP network instead
(still uniform random trips, not the real day); `run(network, ...)` takes any RoadNetwork.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dispatcher.batch import assign_batch  # noqa: E402
from dispatcher.types import AssignmentConfig, BatchInput  # noqa: E402
from services.domain import Request, ServiceParams, VehiclePlan  # noqa: E402
from services.ids import NodeId, RequestId, VehicleId  # noqa: E402
from services.network import RoadNetwork  # noqa: E402
from services.schedules import Timing, stop_times  # noqa: E402


def grid_city(rows: int, cols: int, rng: np.random.Generator) -> RoadNetwork:
    """A rows x cols grid, links both ways with independent random times of 20–40 s."""
    n = rows * cols
    frm, to = [], []
    for r in range(rows):
        for c in range(cols):
            a = r * cols + c
            for b in ((a + 1) if c + 1 < cols else -1, (a + cols) if r + 1 < rows else -1):
                if b >= 0:
                    frm += [a, b]
                    to += [b, a]
    edge_time = rng.uniform(20.0, 40.0, size=len(frm))
    graph = sp.csr_matrix((edge_time, (frm, to)), shape=(n, n))
    dist, pred = dijkstra(graph, directed=True, return_predecessors=True)
    xs = np.arange(n) % cols
    ys = np.arange(n) // cols
    return RoadNetwork(
        external_ids=np.arange(n, dtype=np.int64),
        lon=xs.astype(np.float64),
        lat=ys.astype(np.float64),
        edge_from=np.asarray(frm, dtype=np.int32),
        edge_to=np.asarray(to, dtype=np.int32),
        edge_length_m=edge_time * 10.0,
        edge_time_s=edge_time,
        raw_time_s=dist.astype(np.float32),
        distance_m=(dist * 10.0).astype(np.float32),
        predecessor=pred.astype(np.int32),
        access=np.ones(n, dtype=bool),
        name=f"grid{rows}x{cols}",
    )


def chicago(time_factor: float) -> RoadNetwork:
    """The clipped CATS network of Chicago, travel times scaled by `time_factor`."""
    from services.network.tntp import load_tntp_chicago

    root = Path(__file__).resolve().parents[1] / "data" / "chicago"
    net = load_tntp_chicago(
        root / "network_tntp" / "ChicagoRegional_net.tntp",
        root / "network_tntp" / "ChicagoRegional_node_wgs84.csv",
        root / "city_boundary.geojson",
    )
    return net.with_time_factor(time_factor)


def advance(
    v: VehiclePlan,
    until_s: float,
    requests: dict[RequestId, Request],
    network: RoadNetwork,
    timing: Timing,
) -> VehiclePlan:
    """Drive `v` along its schedule until `until_s`: served stops leave it, the position moves."""
    times = stop_times(v, v.schedule, requests, timing)
    onboard = dict(v.ride_deadline_s)
    served = 0
    for stop, st in zip(v.schedule, times, strict=True):
        if st.departure_s > until_s:
            break
        served += 1
        if stop.is_pickup:
            onboard[stop.request_id] = st.departure_s + requests[stop.request_id].max_ride_time_s
        else:
            onboard.pop(stop.request_id, None)
    node, t = int(v.node), v.time_s
    if served:
        node, t = int(v.schedule[served - 1].node), times[served - 1].departure_s
    rest = v.schedule[served:]
    if not rest:
        t = max(t, until_s)
    elif t < until_s:  # on the way to the next stop: the next node passed after until_s
        depart, origin = t, node
        for x in network.path(NodeId(origin), rest[0].node):
            node, t = int(x), depart + timing.tt(origin, int(x))
            if t >= until_s:
                break
    ids = tuple(sorted(onboard))
    return replace(
        v, node=NodeId(node), time_s=t, onboard=ids, ride_deadline_s=onboard, schedule=rest
    )


def run(
    network: RoadNetwork,
    *,
    vehicles: int,
    requests_per_batch: int,
    batches: int,
    config: AssignmentConfig,
    params: ServiceParams,
    seed: int,
    profile: bool = False,
) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    n = network.node_count
    nodes = network.access_nodes
    timing = Timing(network.tt_flat, n, params.boarding_s)
    start_s = 8 * 3600.0
    fleet = [
        VehiclePlan(VehicleId(i), NodeId(int(rng.choice(nodes))), start_s, params.capacity_seats)
        for i in range(vehicles)
    ]
    requests: dict[RequestId, Request] = {}
    walls: list[float] = []
    bundles: list[int] = []
    served = rejected = 0
    prof = cProfile.Profile() if profile else None
    next_id = 0
    for k in range(batches):
        now = start_s + 60.0 * (k + 1)
        new = []
        for _ in range(requests_per_batch):
            o, d = (int(x) for x in rng.choice(nodes, size=2, replace=False))
            r = Request.create(
                RequestId(next_id),
                float(now - 60.0 + rng.uniform(0.0, 60.0)),
                NodeId(o),
                NodeId(d),
                direct_time_s=timing.tt(o, d),
                direct_distance_m=network.path_distance_m(NodeId(o), NodeId(d)),
                params=params,
            )
            next_id += 1
            new.append(r)
            requests[r.id] = r
        inp = BatchInput(now, fleet, new, requests)
        if prof:
            prof.enable()
        t0 = time.perf_counter()
        res = assign_batch(inp, timing=timing, params=params, config=config)
        walls.append(time.perf_counter() - t0)
        if prof:
            prof.disable()
        bundles.append(res.stats.bundles)
        served += len(res.assigned)
        rejected += len(res.rejected)
        fleet = [
            replace(v, schedule=res.schedules[v.id]) if v.id in res.schedules else v for v in fleet
        ]
        fleet = [advance(v, now + 60.0, requests, network, timing) for v in fleet]
    if prof:
        pstats.Stats(prof, stream=sys.stderr).sort_stats("cumulative").print_stats(25)
    w = np.asarray(walls)
    return {
        "benchmark": "assignment",
        "network": network.name,
        "nodes": n,
        "vehicles": vehicles,
        "requests_per_batch": requests_per_batch,
        "batches": batches,
        "method": config.method,
        "reassign_unpicked": config.reassign_unpicked,
        "median_s": round(float(np.median(w)), 4),
        "p95_s": round(float(np.percentile(w, 95)), 4),
        "max_s": round(float(w.max()), 4),
        "bundles_median": int(np.median(bundles)),
        "served": served,
        "rejected": rejected,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--chicago",
        action="store_true",
        help="the clipped Chicago TNTP network (data/chicago/network_tntp) instead of the grid",
    )
    ap.add_argument("--time-factor", type=float, default=2.4, help="with --chicago")
    ap.add_argument("--rows", type=int, default=40)
    ap.add_argument("--cols", type=int, default=50)
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--requests", type=int, default=20)
    ap.add_argument("--batches", type=int, default=30)
    ap.add_argument("--method", choices=("v2rb", "insertion"), default="v2rb")
    ap.add_argument("--reassign", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", action="store_true", help="cProfile top functions on stderr")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    network = chicago(args.time_factor) if args.chicago else grid_city(args.rows, args.cols, rng)
    config = AssignmentConfig(method=args.method, reassign_unpicked=args.reassign)
    out = run(
        network,
        vehicles=args.vehicles,
        requests_per_batch=args.requests,
        batches=args.batches,
        config=config,
        params=ServiceParams(),
        seed=args.seed + 1,
        profile=args.profile,
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
