"""Snapping WGS84 points to the nearest access node (services/network/snap.py) on a network.

    python benchmarks/bench_snap.py [--points 10000] [--scenario chicago] [--seed 0]

Draws --points uniform random points in the network's bounding box and snaps them three ways:
one `Snapper.nearest` call per point (what a `POST /requests` by coordinates does), one
`nearest_many` call for all of them (a bulk call), and, on the first 1,000 points, a brute-force
haversine scan of every access node (what a KD-tree saves; its answers are checked against the
tree's). Prints one JSON object: the tree's build time, p50/p99 per point, totals, the share of
points beyond 500 m (refused by the API's default --max-snap-m) and the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BRUTE_POINTS = 1000


def percentile_us(samples_s: list[float], q: float) -> float:
    return round(float(np.quantile(np.asarray(samples_s), q)) * 1e6, 2)


def main() -> int:
    from services.network.snap import Snapper, haversine_m
    from services.scenario_build import ScenarioConfig, build_scenario

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=10_000, help="random points (10000)")
    p.add_argument("--scenario", default="chicago", choices=("chicago", "fleetpy-example"))
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    if args.points < 1:
        raise SystemExit("--points must be >= 1")
    net = build_scenario(ScenarioConfig(name=args.scenario)).network
    rng = np.random.default_rng(args.seed)
    lat = rng.uniform(net.lat.min(), net.lat.max(), args.points)
    lon = rng.uniform(net.lon.min(), net.lon.max(), args.points)

    t0 = time.perf_counter()
    snapper = Snapper(net.lat, net.lon, net.access)
    build_s = time.perf_counter() - t0

    per_point: list[float] = []
    nodes = np.empty(args.points, dtype=np.int64)
    distance_m = np.empty(args.points)
    total0 = time.perf_counter()
    for i in range(args.points):
        t = time.perf_counter()
        nodes[i], distance_m[i] = snapper.nearest(float(lat[i]), float(lon[i]))
        per_point.append(time.perf_counter() - t)
    one_by_one_s = time.perf_counter() - total0

    t0 = time.perf_counter()
    many = snapper.nearest_many(lat, lon)
    many_s = time.perf_counter() - t0
    assert np.array_equal(many.nodes, nodes), "nearest_many and nearest disagree"

    access = snapper.access_nodes
    brute: list[float] = []
    k = min(BRUTE_POINTS, args.points)
    for i in range(k):
        t = time.perf_counter()
        best = access[int(np.argmin(haversine_m(lat[i], lon[i], net.lat[access], net.lon[access])))]
        brute.append(time.perf_counter() - t)
        assert best == nodes[i], f"point {i}: the scan found {best}, the tree {nodes[i]}"

    result = {
        "benchmark": "snap points to access nodes",
        "scenario": args.scenario,
        "network": net.name,
        "access_nodes": int(access.size),
        "points": args.points,
        "tree_build_ms": round(build_s * 1e3, 3),
        "per_point_p50_us": percentile_us(per_point, 0.50),
        "per_point_p99_us": percentile_us(per_point, 0.99),
        "one_by_one_total_ms": round(one_by_one_s * 1e3, 2),
        "bulk_total_ms": round(many_s * 1e3, 3),
        "bulk_per_point_us": round(many_s / args.points * 1e6, 3),
        "brute_force_points": k,
        "brute_force_p50_us": percentile_us(brute, 0.50),
        "tree_speedup_p50": round(float(np.median(brute)) / float(np.median(per_point)), 1),
        "distance_m_p50": round(float(np.median(distance_m)), 1),
        "beyond_500_m_share": round(float(np.mean(distance_m > 500.0)), 4),
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "load_average_1m": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
