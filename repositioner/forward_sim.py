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

from repositioner.sub_tours import SubTour, sub_tours
from services.domain import Request, Schedule, ServiceParams, Stop, StopKind, VehiclePlan
from services.fleet_arrays import FleetArrays
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import TIME_EPS_S, ScheduleArrays, Timing, best_insertion, inserted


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


def sample_requests(
    world: SampleWorld, rng: np.random.Generator, *, first_id: int
) -> list[Request]:
    """Poisson draw of the forecast over the horizon, sorted by (time, id)."""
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
    out = []
    world.timing.need(origins)  # on-demand routing: the rows read below
    for i in range(total):
        o, d = int(origins[i]), int(dests[i])
        out.append(
            Request.create(
                RequestId(first_id + i),
                float(times[i]),
                NodeId(o),
                NodeId(d),
                direct_time_s=float(world.time_s[o, d]),
                direct_distance_m=float(world.distance_m[o, d]),
                params=world.params,
            )
        )
    out.sort(key=lambda r: (r.time_s, r.id))
    return out


class _SimVehicle:
    """A simulated vehicle: its schedule, the plan that schedule is timed from, its position."""

    __slots__ = (
        "plan",
        "schedule",
        "arrays",
        "arrival",
        "begin",
        "departure",
        "free_s",
        "pos",
        "stamp",
        "path",
        "history",
        "dirty",
    )

    def __init__(
        self, plan: VehiclePlan, schedule: Schedule, rq: Mapping[RequestId, Request], tm: Timing
    ) -> None:
        self.free_s = plan.time_s  # when the schedule last became empty
        self.stamp = -math.inf
        self.history: list[Stop] = []  # served stops (kept for hypothetical vehicles' tours)
        self._follow(plan, schedule, rq, tm)

    def _follow(
        self, plan: VehiclePlan, schedule: Schedule, rq: Mapping[RequestId, Request], tm: Timing
    ) -> None:
        self.plan = plan  # the position the stop times are computed from
        self.pos = plan  # planning position at step `stamp`
        self.schedule = schedule
        self.arrays: ScheduleArrays | None = ScheduleArrays.of(plan, schedule, rq)
        self.dirty = True  # the schedule changed since the fleet arrays got this vehicle's row
        arrival, begin, departure = self.arrays.times(plan, tm).tolist()
        self.arrival: list[float] = arrival
        self.begin: list[float] = begin
        self.departure: list[float] = departure
        self.path: tuple[np.ndarray, np.ndarray] | None = None  # nodes, times to the next stop

    @property
    def end_s(self) -> float:
        return self.departure[-1] if self.departure else self.pos.time_s

    def schedule_arrays(self, rq: Mapping[RequestId, Request]) -> ScheduleArrays:
        """The kernel's view of the schedule (valid for `pos`: same on-board requests)."""
        if self.arrays is None:
            self.arrays = ScheduleArrays.of(self.plan, self.schedule, rq)
        return self.arrays

    def advance(self, t: float, world: SampleWorld, rq: Mapping[RequestId, Request]) -> None:
        """Drop the stops begun by `t` and set the planning position at `t` (module docstring)."""
        if self.stamp == t:
            return
        self.stamp = t
        self._drop_begun(t, rq)
        plan, sched = self.plan, self.schedule
        if not sched or plan.time_s >= t:
            self.pos = plan if plan.time_s >= t else _moved(plan, plan.node, t)
        elif self.arrival[0] <= t:  # waiting at the next stop for its request time
            self.pos = _moved(plan, sched[0].node, t)
        else:
            if self.path is None:
                world.timing.need((int(plan.node),))
                nodes = _path(world.predecessor, int(plan.node), int(sched[0].node))
                arrive = plan.time_s + world.time_s[plan.node, nodes].astype(np.float64)
                self.path = (nodes, arrive)
            nodes, arrive = self.path
            i = int(np.argmax(arrive >= t))
            self.pos = _moved(plan, NodeId(int(nodes[i])), float(arrive[i]))

    def _drop_begun(self, t: float, rq: Mapping[RequestId, Request]) -> None:
        sched, begin, departure = self.schedule, self.begin, self.departure
        m, i = len(sched), 0
        while i < m and begin[i] <= t:
            g = i + 1
            while g < m and sched[g].node == sched[i].node:
                g += 1
            i = g
        if i == 0:
            return
        plan = self.plan
        onboard = set(plan.onboard)
        deadlines = dict(plan.ride_deadline_s)
        for stop, dep_s in zip(sched[:i], departure[:i], strict=True):
            if stop.kind is StopKind.PICKUP:
                onboard.add(stop.request_id)
                deadlines[stop.request_id] = dep_s + rq[stop.request_id].max_ride_time_s
            else:
                onboard.discard(stop.request_id)
                deadlines.pop(stop.request_id, None)
        self.history.extend(sched[:i])
        self.plan = VehiclePlan(
            plan.id,
            sched[i - 1].node,
            departure[i - 1],
            plan.capacity_seats,
            tuple(sorted(onboard)),
            deadlines,
        )
        self.schedule, self.path, self.arrays, self.dirty = sched[i:], None, None, True
        self.arrival, self.begin, self.departure = self.arrival[i:], begin[i:], departure[i:]
        if not self.schedule:
            self.free_s = self.plan.time_s

    def assign(self, schedule: Schedule, rq: Mapping[RequestId, Request], tm: Timing) -> None:
        """Follow `schedule` from the current position (an insertion planned from it)."""
        self._follow(self.pos, schedule, rq, tm)


def _moved(plan: VehiclePlan, node: NodeId, time_s: float) -> VehiclePlan:
    """`replace(plan, node=node, time_s=time_s)`, without `replace`'s cost (a hot path)."""
    return VehiclePlan(
        plan.id,
        node,
        time_s,
        plan.capacity_seats,
        plan.onboard,
        plan.ride_deadline_s,
        plan.schedule,
    )


def _path(predecessor: np.ndarray, a: int, b: int) -> np.ndarray:
    """Nodes of the fastest path a -> b, both included."""
    row = predecessor[a]
    nodes = [b]
    node = b
    while node != a:
        node = int(row[node])
        if node < 0:
            raise ValueError(f"no path from node {a} to node {b}")
        nodes.append(node)
    nodes.reverse()
    return np.asarray(nodes, dtype=np.int64)


def simulate_sample(world: SampleWorld, rng: np.random.Generator) -> SampleOutcome:
    """Algorithm 1 for one sample: insert the requests, open hypothetical vehicles, cut tours."""
    rq: dict[RequestId, Request] = dict(world.requests)
    first_id = max(rq, default=-1) + 1
    sampled = sample_requests(world, rng, first_id=first_id)
    for r in sampled:
        rq[r.id] = r
    tm = world.timing
    fleet = [_SimVehicle(v, v.schedule, rq, tm) for v in world.vehicles]
    real = len(fleet)
    rows = FleetArrays(real + len(sampled))
    for i, v in enumerate(fleet):
        rows.set_position(i, v.pos, v.end_s)
    stamp = np.full(real + len(sampled), -math.inf)  # each row's `_SimVehicle.stamp`
    pooled = 0
    step_index = np.floor((np.array([r.time_s for r in sampled]) - world.now_s) / world.step_s)
    for r, k in zip(sampled, step_index, strict=True):
        t = world.now_s + float(k) * world.step_s
        best = _best_vehicle(r, t, fleet, rows, stamp, world, rq)
        if best is not None:
            idx, i, j = best
            v = fleet[idx]
            v.assign(inserted(v.schedule, r, i, j), rq, tm)
            _update_row(rows, idx, v, rq)
            pooled += idx < real
            continue
        u = len(fleet) - real
        v = _hypothetical(VehicleId(-1 - u), r, world, rq)
        v.stamp = stamp[len(fleet)] = t
        _update_row(rows, len(fleet), v, rq)
        fleet.append(v)
    tours: list[SubTour] = []
    for u, v in enumerate(fleet[real:]):
        full = tuple(v.history) + v.schedule
        tours.extend(
            sub_tours(
                full,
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
    return SampleOutcome(
        tours=tuple(tours),
        idle_gain=_idle_gain(fleet[:real], world),
        requests=len(sampled),
        pooled=pooled,
        hypothetical=len(fleet) - real,
    )


def _best_vehicle(
    r: Request,
    t: float,
    fleet: list[_SimVehicle],
    rows: FleetArrays,
    stamp: np.ndarray,
    world: SampleWorld,
    rq: Mapping[RequestId, Request],
) -> tuple[int, int, int] | None:
    """(index, pick-up, drop-off position) of the vehicle `r` lengthens least (ties: lowest
    index).

    Rows are kept current: a vehicle's row changes when it advances to a new step (here) and
    when it gets a new schedule (the caller), nowhere else."""
    m = len(fleet)
    latest = r.latest_pickup_s + TIME_EPS_S
    world.timing.need(rows.pos_node[:m])
    reach = rows.pos_time[:m] + world.time_s[rows.pos_node[:m], r.origin].astype(np.float64)
    candidates = np.flatnonzero(reach <= latest)
    for idx in candidates[stamp[candidates] != t].tolist():
        v = fleet[idx]
        v.advance(t, world, rq)
        stamp[idx] = t
        _update_row(rows, idx, v, rq)
    return rows.best_vehicle(candidates, r, world.timing)


def _update_row(
    rows: FleetArrays, idx: int, v: _SimVehicle, rq: Mapping[RequestId, Request]
) -> None:
    rows.set_position(idx, v.pos, v.end_s)
    if v.dirty:
        rows.set_schedule(idx, v.schedule_arrays(rq))
        v.dirty = False


def _hypothetical(
    vid: VehicleId, r: Request, world: SampleWorld, rq: Mapping[RequestId, Request]
) -> _SimVehicle:
    """A new vehicle at the centroid of r's origin zone (at the origin if that is too far)."""
    node = NodeId(int(world.centroids[world.zone_of_node[r.origin]]))
    cap = world.params.capacity_seats
    plan = VehiclePlan(vid, node, r.time_s, cap)
    ins = best_insertion(plan, (), r, rq, world.timing)
    if ins is None:
        plan = VehiclePlan(vid, r.origin, r.time_s, cap)
        ins = best_insertion(plan, (), r, rq, world.timing)
    schedule = ins.schedule if ins is not None else ()
    return _SimVehicle(plan, schedule, rq, world.timing)


def _idle_gain(real: list[_SimVehicle], world: SampleWorld) -> np.ndarray:
    """ΔV_sTo: where and in which bin each real vehicle's final schedule ends."""
    gain = np.zeros((world.bins, len(world.centroids)), dtype=np.int64)
    for v in real:
        if v.schedule:
            end_s, node = v.departure[-1], v.schedule[-1].node
        else:
            end_s, node = v.free_s, v.plan.node
        b = max(0, math.floor((end_s - world.now_s) / world.bin_s))
        if b < world.bins:
            gain[b, world.zone_of_node[node]] += 1
    return gain
