"""Forward simulation of one request sample (paper §4.3, Algorithm 1; ALGORITHMS.md "Sampling").

One sample: Poisson counts per (forecast bin, origin zone, destination zone), a uniform request
time inside the bin, a uniform random access node inside each zone. The en-route vehicles (real
vehicles with schedules, and vehicles on repositioning legs, which are idle at their target from
their arrival) are then moved forward in `step_s` steps. At each step the step's requests are
taken in time order and each goes to the vehicle whose schedule it lengthens least (best
insertion, eq. 5: the −π of a served request is the same for every vehicle), among the vehicles
that can reach its origin by its latest pick-up: real en-route ones and the hypothetical ones made
so far. A request no vehicle can take opens a new hypothetical vehicle at its origin zone's
centroid, available from the request time. Currently idle vehicles are not simulated; they enter
through the ILP.

Vehicle positions between steps (the simplification): at step time t a vehicle drops every group
of same-node stops whose service has begun by t (their timing was already fixed, so the rest of the
schedule keeps its times exactly; a dropped pick-up puts its request on board with deadline
departure + max ride time). Its planning position is then
  - idle (empty schedule): its last node, at max(free time, t);
  - waiting at its next stop for a request time: that stop's node at t;
  - driving to its next stop: the first node on the fastest path there that it reaches at or
    after t, at that time (`RoadNetwork` convention: a vehicle finishes the street it is on).
An insertion plans from that position. Positions are updated lazily, only for vehicles that pass a
reachability pre-filter (position time + travel time to the origin ≤ latest pick-up, a necessary
condition by the triangle inequality).

Outputs: the sub-tours of every hypothetical vehicle (see `repositioner.sub_tours`) and ΔV_sTo,
the real en-route vehicles whose final schedule in the sample ends in zone o during bin T.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from repositioner.forward_kernel import run_sample_kernel
from repositioner.sub_tours import SubTour, sub_tours
from services.domain import Request, ServiceParams, Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId
from services.schedule_kernel import PICKUP
from services.schedules import ScheduleArrays, Timing
from services.service_rules import max_ride_time_s, release_time_s


@dataclass(frozen=True, slots=True)
class SampleWorld:
    """Everything one sample needs; shared read-only by all samples (and forked workers)."""

    now_s: float
    time_s: np.ndarray
    """float32 (n, n) planning travel times."""
    distance_m: np.ndarray
    predecessor: np.ndarray
    """int32 (n, n): node before b on the fastest path a -> b."""
    timing: Timing
    zone_of_node: np.ndarray
    """int32 (n,): zone of every node (nodes outside all zones: nearest centroid by time)."""
    centroids: np.ndarray
    zone_nodes: tuple[np.ndarray, ...]
    """Access nodes of each zone, sorted (where requests are placed)."""
    rates: np.ndarray
    """float64 (T, Z, Z) expected requests per bin and zone pair."""
    vehicles: tuple[VehiclePlan, ...]
    """En-route vehicles, sorted by id; a repositioning one is empty at its target from arrival."""
    requests: Mapping[RequestId, Request]
    params: ServiceParams
    bin_s: float
    step_s: float

    @property
    def bins(self) -> int:
        return int(self.rates.shape[0])


@dataclass(frozen=True, slots=True)
class SampleOutcome:
    tours: tuple[SubTour, ...]
    idle_gain: np.ndarray
    """int64 (T, Z): ΔV_sTo, real en-route vehicles that become idle in zone o during bin T."""
    requests: int
    pooled: int
    """Sampled requests inserted into real en-route vehicles."""
    hypothetical: int


@dataclass(frozen=True, slots=True)
class SampledRequests:
    """A sample's requests as arrays, sorted by (time, id); ids are consecutive from `first_id`
    in draw order. The fields of `Request`, computed as `Request.create` computes them."""

    id: np.ndarray
    time_s: np.ndarray
    origin: np.ndarray
    destination: np.ndarray
    direct_time_s: np.ndarray
    direct_distance_m: np.ndarray
    latest_pickup_s: np.ndarray
    max_ride_time_s: np.ndarray

    def __len__(self) -> int:
        return int(self.id.shape[0])

    def request(self, k: int) -> Request:
        return Request(
            RequestId(int(self.id[k])),
            float(self.time_s[k]),
            NodeId(int(self.origin[k])),
            NodeId(int(self.destination[k])),
            float(self.direct_time_s[k]),
            float(self.direct_distance_m[k]),
            float(self.latest_pickup_s[k]),
            float(self.max_ride_time_s[k]),
        )


def draw_requests(
    world: SampleWorld, rng: np.random.Generator, *, first_id: int
) -> SampledRequests:
    """Poisson draw of the forecast over the horizon (the module docstring)."""
    rates = np.where(np.isfinite(world.rates), np.maximum(world.rates, 0.0), 0.0)
    sizes = np.array([len(nodes) for nodes in world.zone_nodes], dtype=np.int64)
    rates[:, sizes == 0, :] = 0.0
    rates[:, :, sizes == 0] = 0.0
    counts = rng.poisson(rates)
    bins, ozone, dzone = np.nonzero(counts)
    reps = counts[bins, ozone, dzone]
    bins, ozone, dzone = np.repeat(bins, reps), np.repeat(ozone, reps), np.repeat(dzone, reps)
    total = int(reps.sum())
    u_time, u_orig, u_dest = rng.random(total), rng.random(total), rng.random(total)
    times = world.now_s + (bins + u_time) * world.bin_s
    flat = np.concatenate([*world.zone_nodes, np.zeros(0, np.int64)]).astype(np.int64)
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    origins = flat[
        offset[ozone] + np.minimum((u_orig * sizes[ozone]).astype(np.int64), sizes[ozone] - 1)
    ]
    dests = flat[
        offset[dzone] + np.minimum((u_dest * sizes[dzone]).astype(np.int64), sizes[dzone] - 1)
    ]
    order = np.argsort(times, kind="stable")  # by (time, id): ids rise in draw order
    times, origins, dests = times[order], origins[order], dests[order]
    direct_s = world.time_s[origins, dests].astype(np.float64)
    params = world.params
    times = release_time_s(times, params)  # the release rule, as Request.create applies it
    return SampledRequests(
        id=first_id + order.astype(np.int64),
        time_s=times,
        origin=origins,
        destination=dests,
        direct_time_s=direct_s,
        direct_distance_m=world.distance_m[origins, dests].astype(np.float64),
        latest_pickup_s=times + params.max_wait_s,
        max_ride_time_s=max_ride_time_s(direct_s, params),
    )


def sample_requests(
    world: SampleWorld, rng: np.random.Generator, *, first_id: int
) -> list[Request]:
    """`draw_requests` as `Request`s, sorted by (time, id)."""
    drawn = draw_requests(world, rng, first_id=first_id)
    return [drawn.request(k) for k in range(len(drawn))]


def _fleet_state(world: SampleWorld, rows: int) -> tuple:
    """The forward kernel's rows (`repositioner.forward_kernel`), real vehicles filled in."""
    real = world.vehicles
    arrays = [ScheduleArrays.of(v, v.schedule, world.requests) for v in real]
    width = max([8, *(len(a) + 2 for a in arrays)])
    nodes = np.zeros((rows, width), np.int64)
    pick_of = np.zeros((rows, width), np.int64)
    floats = np.zeros((rows, width, 4), np.float64)
    rids = np.zeros((rows, width), np.int64)
    times = np.zeros((rows, 3, width), np.float64)
    lens = np.zeros(rows, np.int64)
    plan_node = np.zeros(rows, np.int64)
    plan_time = np.zeros(rows, np.float64)
    load = np.zeros(rows, np.int64)
    cap = np.zeros(rows, np.int64)
    free_s = np.zeros(rows, np.float64)
    end_s = np.zeros(rows, np.float64)
    tm = world.timing
    for k, (v, a) in enumerate(zip(real, arrays, strict=True)):
        m = len(a)
        lens[k], plan_node[k], plan_time[k] = m, v.node, v.time_s
        load[k], cap[k], free_s[k] = len(v.onboard), v.capacity_seats, v.time_s
        nodes[k, :m], pick_of[k, :m], floats[k, :m] = a.nodes, a.pick_of, a.floats
        rids[k, :m] = [s.request_id for s in v.schedule]
        times[k, :, :m] = a.times(v, tm)
        end_s[k] = times[k, 2, m - 1] if m else v.time_s
    state = (nodes, pick_of, floats, rids, times, lens, plan_node, plan_time, load, free_s)
    return state, plan_node.copy(), plan_time.copy(), cap, end_s


def simulate_sample(world: SampleWorld, rng: np.random.Generator) -> SampleOutcome:
    """Algorithm 1 for one sample: insert the requests, open hypothetical vehicles, cut tours."""
    first_id = max(world.requests, default=-1) + 1
    drawn = draw_requests(world, rng, first_id=first_id)
    real = len(world.vehicles)
    state, pos_node, pos_time, cap, end_s = _fleet_state(world, real + len(drawn))
    step = np.floor((drawn.time_s - world.now_s) / world.step_s)
    step_t = world.now_s + step * world.step_s
    tm = world.timing
    log_size = int(state[5].sum()) + 2 * len(drawn)
    state, rows, pooled, log, n_log = run_sample_kernel(
        state,
        pos_node,
        pos_time,
        cap,
        end_s,
        real,
        (
            drawn.id,
            drawn.time_s,
            drawn.origin,
            drawn.destination,
            drawn.latest_pickup_s,
            drawn.max_ride_time_s,
        ),
        step_t,
        world.centroids[world.zone_of_node],
        int(world.params.capacity_seats),
        tm.tt_array,
        tm.node_count,
        float(tm.boarding_s),
        world.predecessor,
        log_size,
        (
            tm.objective.code,
            tm.objective.value_of_time_ct_per_s,
            tm.objective.distance_cost_ct_per_m,
        ),
        tm.dist_array,
    )
    nodes, pick_of, _, rids, times, lens, plan_node, _, _, free_s = state
    tours = _tours(world, drawn, first_id, real, rows, (nodes, pick_of, rids, lens), log, n_log)
    return SampleOutcome(
        tours=tuple(tours),
        idle_gain=_idle_gain(world, real, nodes, times, lens, plan_node, free_s),
        requests=len(drawn),
        pooled=int(pooled),
        hypothetical=int(rows) - real,
    )


def _tours(
    world: SampleWorld,
    drawn: SampledRequests,
    first_id: int,
    real: int,
    rows: int,
    sched: tuple[np.ndarray, ...],
    log: tuple[np.ndarray, ...],
    n_log: int,
) -> list[SubTour]:
    """The sub-tours of every hypothetical vehicle: its served stops, then its remaining ones."""
    nodes, pick_of, rids, lens = sched
    full: list[list[Stop]] = [[] for _ in range(rows - real)]
    log_row, log_node, log_rid, log_pick = (a[:n_log].tolist() for a in log)
    for v, node, rid, pick in zip(log_row, log_node, log_rid, log_pick, strict=True):
        if v >= real:
            full[v - real].append(_stop(node, rid, pick))
    for u in range(rows - real):
        m = int(lens[real + u])
        for node, rid, p in zip(
            nodes[real + u, :m].tolist(),
            rids[real + u, :m].tolist(),
            pick_of[real + u, :m].tolist(),
            strict=True,
        ):
            full[u].append(_stop(node, rid, p == PICKUP))
    slot = np.empty(len(drawn), np.int64)
    slot[drawn.id - first_id] = np.arange(len(drawn))
    rq: dict[RequestId, Request] = {}
    tours: list[SubTour] = []
    tm = world.timing
    for u, stops in enumerate(full):
        for s in stops:
            if s.request_id not in rq:
                rq[s.request_id] = drawn.request(int(slot[s.request_id - first_id]))
        tours.extend(
            sub_tours(
                tuple(stops),
                rq,
                vehicle=u,
                timing=tm,
                zone_of_node=world.zone_of_node,
                centroids=world.centroids,
                now_s=world.now_s,
                bin_s=world.bin_s,
                capacity_seats=world.params.capacity_seats,
                reward_s=world.params.assignment_reward_s,
            )
        )
    return tours


def _stop(node: int, rid: int, pickup: bool) -> Stop:
    return Stop(NodeId(node), RequestId(rid), StopKind.PICKUP if pickup else StopKind.DROPOFF)


def _idle_gain(
    world: SampleWorld,
    real: int,
    nodes: np.ndarray,
    times: np.ndarray,
    lens: np.ndarray,
    plan_node: np.ndarray,
    free_s: np.ndarray,
) -> np.ndarray:
    """ΔV_sTo: where and in which bin each real vehicle's final schedule ends."""
    gain = np.zeros((world.bins, len(world.centroids)), dtype=np.int64)
    for v in range(real):
        m = int(lens[v])
        if m:
            end_s, node = float(times[v, 2, m - 1]), int(nodes[v, m - 1])
        else:
            end_s, node = float(free_s[v]), int(plan_node[v])
        b = max(0, math.floor((end_s - world.now_s) / world.bin_s))
        if b < world.bins:
            gain[b, world.zone_of_node[node]] += 1
    return gain
