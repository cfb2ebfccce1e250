"""Write a synthetic city of N nodes as a FleetPy-example data folder, for network-scale benchmarks.

    python benchmarks/gen_synthetic_network.py --nodes 50000 --requests 150 --out /tmp/synth50k
    RIDEPOOL_DATA_DIR=/tmp/synth50k ridepool simulate --scenario fleetpy-example \
        --demand example_400 --fleet 10 --routing on-demand --out /tmp/run

The network is a square grid (side ceil(sqrt(N)), trimmed to N nodes) with node positions
jittered by up to a quarter of the spacing, two-way streets of 30 km/h and every 8th row and column
an arterial of 50 km/h, each street's speed varied by up to 20 % at random (strongly connected, so
every zone keeps its centroid). Positions are UTM zone 16N metres around Chicago (EPSG:32616).
Zones are blocks of 16 x 16 grid cells with the block's middle node as centroid. The demand is
`--requests` uniform random origin-destination pairs over `--hours` hours, written as
`demand/example_400.csv` (the name the fleetpy-example scenario accepts).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

SPACING_M = 150.0
STREET_KPH, ARTERIAL_KPH = 30.0, 50.0
ARTERIAL_EVERY = 8
SPEED_SPREAD = 0.2
ZONE_CELLS = 16
ORIGIN_M = (430_000.0, 4_620_000.0)  # UTM 16N, south-west Chicago


def grid_edges(side: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(from, to) of the two-way street pairs between grid neighbours (node = row*side+col)."""
    idx = np.arange(n)
    col = idx % side
    right = idx[(col + 1 < side) & (idx + 1 < n)]
    up = idx[idx + side < n]
    return np.concatenate([right, up]), np.concatenate([right + 1, up + side])


def write(out: Path, nodes: int, requests: int, hours: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(nodes))
    idx = np.arange(nodes)
    row, col = idx // side, idx % side
    jitter = rng.uniform(-0.25, 0.25, size=(nodes, 2)) * SPACING_M
    x = ORIGIN_M[0] + col * SPACING_M + jitter[:, 0]
    y = ORIGIN_M[1] + row * SPACING_M + jitter[:, 1]
    a, b = grid_edges(side, nodes)
    length = np.hypot(x[a] - x[b], y[a] - y[b])
    same_row = row[a] == row[b]
    arterial = np.where(same_row, row[a] % ARTERIAL_EVERY == 0, col[a] % ARTERIAL_EVERY == 0)
    spread = rng.uniform(1 - SPEED_SPREAD, 1 + SPEED_SPREAD, a.shape[0])
    speed_ms = np.where(arterial, ARTERIAL_KPH, STREET_KPH) / 3.6 * spread
    time_s = length / speed_ms

    net = out / "fleetpy_example" / "network"
    net.mkdir(parents=True, exist_ok=True)
    (net / "crs.info").write_text("EPSG:32616\n")
    with open(net / "nodes.csv", "w") as fh:
        fh.write("node_index,is_stop_only,pos_x,pos_y\n")
        for i in range(nodes):
            fh.write(f"{i},False,{x[i]:.2f},{y[i]:.2f}\n")
    with open(net / "edges.csv", "w") as fh:
        fh.write("from_node,to_node,distance,travel_time\n")
        rows = zip(a.tolist(), b.tolist(), length.tolist(), time_s.tolist(), strict=True)
        for u, v, d, t in rows:
            fh.write(f"{u},{v},{d:.3f},{t:.4f}\n{v},{u},{d:.3f},{t:.4f}\n")

    zones = out / "fleetpy_example" / "zones"
    zones.mkdir(parents=True, exist_ok=True)
    per_side = math.ceil(side / ZONE_CELLS)
    zone = (row // ZONE_CELLS) * per_side + col // ZONE_CELLS
    mid = ZONE_CELLS // 2
    centroid = (row % ZONE_CELLS == mid) & (col % ZONE_CELLS == mid)
    with open(zones / "node_zone_info.csv", "w") as fh:
        fh.write("node_index,zone_id,is_centroid\n")
        for i in range(nodes):
            fh.write(f"{i},{zone[i]},{int(centroid[i])}\n")

    demand = out / "fleetpy_example" / "demand"
    demand.mkdir(parents=True, exist_ok=True)
    times = np.sort(rng.uniform(0, hours * 3600.0, requests)).astype(int)
    origin = rng.integers(0, nodes, requests)
    dest = rng.integers(0, nodes, requests)
    with open(demand / "example_400.csv", "w") as fh:
        fh.write("rq_time,start,end,request_id\n")
        for k in range(requests):
            fh.write(f"{times[k]},{origin[k]},{dest[k]},{k}\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nodes", type=int, default=50_000)
    p.add_argument("--requests", type=int, default=150)
    p.add_argument("--hours", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    write(args.out, args.nodes, args.requests, args.hours, args.seed)
    print(f"wrote {args.out}/fleetpy_example (network, zones, demand/example_400.csv)")  # noqa: T201


if __name__ == "__main__":
    main()
