"""The sampling repositioner (paper §4.3): sample, simulate forward, solve the two-stage ILP, send.

Stages (each a pure function, so a benchmark can time them apart):
  1. `build_world`: the snapshot and the forecast as a `SampleWorld` (en-route vehicles, rates).
  2. `run_samples`: N_S forward simulations (`repositioner.forward_sim`). Sample s draws from
     `np.random.default_rng([seed, s])` with `seed` drawn once from the caller's generator, so the
     result does not depend on how many worker processes run the samples ('fork' workers that
     inherit the world; serial where 'fork' is not available). `workers="auto"` (the default)
     runs the first sample in this process and the others, if it was slow (`PARALLEL_AFTER_S`),
     on one worker each up to the cores that are free at that step (`auto_workers`).
  3. `solve_sampling_ilp` (`repositioner.sampling_ilp`): the first-stage moves θ_od.
  4. `orders_from_moves`: for each o -> d move, the idle vehicles of zone o nearest (by travel
     time) to d's centroid go, ties by vehicle id; the target is d's centroid. The centroid, not a
     sampled pick-up node: c_od and τ are measured between centroids, and a sampled node is noise.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from collections import defaultdict
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from repositioner.base import Context, FleetSnapshot, Forecast, RepositionOrder
from repositioner.forward_sim import SampleOutcome, SampleWorld, simulate_sample
from repositioner.options import parse_workers
from repositioner.sampling_ilp import IlpInput, IlpResult, solve_sampling_ilp
from services.ids import NodeId, VehicleId, ZoneId
from services.network import RoadNetwork
from services.schedules import timing_for


@dataclass(frozen=True, slots=True)
class SamplingResult:
    orders: list[RepositionOrder]
    ilp: IlpResult
    samples: tuple[SampleOutcome, ...]
    idle_now: np.ndarray
    """V⁰_o: idle vehicles per zone."""


@dataclass(frozen=True, slots=True)
class SamplingRepositioner:
    """`Repositioner` of the paper's §4.3 with its case-study defaults (H, N_S, γ)."""

    horizon_s: float = 2700.0
    samples: int = 3
    gamma: float = 0.5
    step_s: float = 60.0
    workers: int | str = "auto"
    """Processes for the samples: a count, or "auto" (`run_samples`: at each step, workers only
    when the samples are slow enough to pay for them)."""
    ilp_time_limit_s: float = 60.0
    """Safety net only (`IlpResult.hit_time_limit`); the solver is deterministic."""

    def __post_init__(self) -> None:
        for name in ("horizon_s", "step_s", "ilp_time_limit_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.samples < 1:
            raise ValueError(f"samples must be at least 1, got {self.samples!r}")
        parse_workers(self.workers)
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")

    def __call__(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> list[RepositionOrder]:
        return self.plan(snapshot, forecast, context, rng).orders

    def counted(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> tuple[list[RepositionOrder], dict[str, float]]:
        """The orders and the ILP's counts for kpis.json's solver block."""
        result = self.plan(snapshot, forecast, context, rng)
        return result.orders, result.ilp.solver_counts()

    def plan(
        self,
        snapshot: FleetSnapshot,
        forecast: Forecast,
        context: Context,
        rng: np.random.Generator,
    ) -> SamplingResult:
        """Orders plus what led to them (the ILP result and every sample's outcome)."""
        world = build_world(
            snapshot, forecast, context, horizon_s=self.horizon_s, step_s=self.step_s
        )
        seed = int(rng.integers(0, 2**63 - 1))
        workers = parse_workers(self.workers)
        outcomes = run_samples(world, seed=seed, samples=self.samples, workers=workers)
        idle_now = idle_per_zone(snapshot, world)
        ilp = solve_sampling_ilp(
            IlpInput(
                now_s=world.now_s,
                bin_s=world.bin_s,
                bins=world.bins,
                gamma=self.gamma,
                zone_time_s=np.asarray(context.zoning.centroid_time_s, dtype=np.float64),
                idle_now=idle_now,
                samples=outcomes,
            ),
            time_limit_s=self.ilp_time_limit_s,
        )
        orders = orders_from_moves(ilp.moves, snapshot, world)
        return SamplingResult(orders, ilp, outcomes, idle_now)


def build_world(
    snapshot: FleetSnapshot,
    forecast: Forecast,
    context: Context,
    *,
    horizon_s: float,
    step_s: float,
) -> SampleWorld:
    """The inputs every sample shares; bins of δ = `params.repositioning_interval_s` from now."""
    net, zoning, params = context.network, context.zoning, context.params
    distance_m, predecessor = net.distance_m, net.predecessor
    if net.routing != "dense" or distance_m is None or predecessor is None:
        # the forward simulation is one compiled loop that may read any row of the tables
        raise ValueError(
            f"sampling repositioning needs dense routing; network {net.name!r} has "
            f"{net.routing} routing (use --routing dense)"
        )
    bin_s = params.repositioning_interval_s
    bins = max(1, math.ceil(horizon_s / bin_s - 1e-9))
    zones = int(zoning.zone_count)
    rates = np.asarray(
        forecast.rates(
            snapshot.now_s,
            horizon_s=horizon_s,
            bin_s=bin_s,
            recent_requests=snapshot.recent_requests,
        ),
        dtype=np.float64,
    )
    if rates.shape != (bins, zones, zones):
        raise ValueError(
            f"forecast rates have shape {rates.shape}, expected {(bins, zones, zones)}"
        )
    idle = set(snapshot.idle)
    vehicles = []
    for v in snapshot.vehicles:
        if v.id in idle:
            continue
        leg = snapshot.repositioning_until.get(v.id)
        if leg is not None and not v.schedule:  # idle at its target from its arrival
            v = replace(v, node=NodeId(int(leg[0])), time_s=float(leg[1]))
        vehicles.append(v)
    return SampleWorld(
        now_s=float(snapshot.now_s),
        time_s=net.time_s,
        distance_m=distance_m,
        predecessor=predecessor,
        timing=timing_for(net, params),
        zone_of_node=zone_map(net, zoning.zone_of_node, zoning.centroids),
        centroids=np.asarray(zoning.centroids, dtype=np.int64),
        zone_nodes=tuple(
            np.asarray(zoning.nodes_of_zone(ZoneId(z)), dtype=np.int64) for z in range(zones)
        ),
        rates=rates,
        vehicles=tuple(sorted(vehicles, key=lambda v: v.id)),
        requests=snapshot.requests,
        params=params,
        bin_s=float(bin_s),
        step_s=float(step_s),
    )


def zone_map(net: RoadNetwork, zone_of_node: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Zone of every node; a node in no zone (-1) gets the zone of its nearest centroid by time."""
    out = np.asarray(zone_of_node, dtype=np.int64).copy()
    missing = np.flatnonzero(out < 0)
    cents = np.asarray(centroids, dtype=np.int64)
    for start in range(0, missing.size, 256):  # on-demand routing: 256 rows at a time
        part = missing[start : start + 256]
        net.ensure_rows(part)
        out[part] = np.argmin(net.time_s[np.ix_(part, cents)], axis=1)
    return out


def auto_workers(samples: int) -> int:
    """One worker per sample, up to the usable cores not busy now (1-minute load average, this
    process counted as its own), at least 1. Only the speed depends on it, never the result."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    busy = max(0, round(os.getloadavg()[0]) - 1) if hasattr(os, "getloadavg") else 0
    return max(1, min(samples, cores - busy))


PARALLEL_AFTER_S = 0.25
"""`workers="auto"`: the other samples go to worker processes only if the first one, run here,
took at least this much CPU. A step's pool of 'fork' workers costs about 0.1 s of wall time (the
paper-scale day, 96 steps of 3 samples on 2 cores: 133 s wall with a pool at every step against
109 s in one process, identical KPIs), more than it saves on samples of ~0.05 s."""


def run_samples(
    world: SampleWorld, *, seed: int, samples: int, workers: int | str = 1
) -> tuple[SampleOutcome, ...]:
    """Every sample's outcome, in sample order; identical for any number of workers. `workers`
    "auto": the first sample here, then the others in `auto_workers` processes if it was slow
    (`PARALLEL_AFTER_S`), else here too."""
    if workers == "auto":
        started_s = time.process_time()
        first = _run(world, seed, 0)
        slow = time.process_time() - started_s >= PARALLEL_AFTER_S
        count = auto_workers(samples - 1) if slow and samples > 1 else 1
        return (first, *_samples(world, seed, range(1, samples), count))
    return _samples(world, seed, range(samples), int(workers))


def _samples(
    world: SampleWorld, seed: int, indices: range, workers: int
) -> tuple[SampleOutcome, ...]:
    if workers <= 1 or len(indices) <= 1 or "fork" not in mp.get_all_start_methods():
        return tuple(_run(world, seed, s) for s in indices)
    with ProcessPoolExecutor(
        max_workers=min(workers, len(indices)),
        mp_context=mp.get_context("fork"),
        initializer=_init_worker,
        initargs=(world,),  # inherited through fork, never pickled (the Timing holds a memoryview)
    ) as pool:
        return tuple(pool.map(_run_in_worker, [seed] * len(indices), indices))


def _run(world: SampleWorld, seed: int, s: int) -> SampleOutcome:
    return simulate_sample(world, np.random.default_rng([seed, s]))


_WORKER_WORLD: SampleWorld | None = None


def _init_worker(world: SampleWorld) -> None:
    global _WORKER_WORLD
    _WORKER_WORLD = world


def _run_in_worker(seed: int, s: int) -> SampleOutcome:
    assert _WORKER_WORLD is not None, "worker not initialised"
    return _run(_WORKER_WORLD, seed, s)


def idle_per_zone(snapshot: FleetSnapshot, world: SampleWorld) -> np.ndarray:
    """V⁰_o: the idle vehicles of each zone (by planning node)."""
    out = np.zeros(len(world.centroids), dtype=np.int64)
    for v in _idle_plans(snapshot):
        out[world.zone_of_node[v.node]] += 1
    return out


def orders_from_moves(
    moves: Mapping[tuple[int, int], int], snapshot: FleetSnapshot, world: SampleWorld
) -> list[RepositionOrder]:
    """Per o -> d move, the idle vehicles of o nearest to d's centroid (ties by id) go there."""
    pool: dict[int, list] = defaultdict(list)
    for v in _idle_plans(snapshot):
        pool[int(world.zone_of_node[v.node])].append(v)
    used: set[VehicleId] = set()
    orders = []
    for (o, d), n in sorted(moves.items()):
        target = NodeId(int(world.centroids[d]))
        world.timing.need([v.node for v in pool[o]])
        ranked = sorted(
            (float(world.time_s[v.node, target]), v.id) for v in pool[o] if v.id not in used
        )
        for _, vid in ranked[:n]:
            used.add(vid)
            orders.append(RepositionOrder(vid, target))
    return sorted(orders, key=lambda order: order.vehicle_id)


def _idle_plans(snapshot: FleetSnapshot) -> list:
    idle = set(snapshot.idle)
    return [v for v in snapshot.vehicles if v.id in idle]
