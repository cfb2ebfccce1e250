"""Tiny scenarios and a lockstep driver for the dispatcher service tests.

`tiny_scenario` builds a line network whose external node ids are 100 + the dense id (so a test
sees a conversion missed on the wire). `play` follows the SERVICES.md lockstep with a `World`,
against the dispatcher reached either in-process (`CoreApi`) or over HTTP (`HttpApi`), and builds
the event log the embedded loop would (`run_embedded`'s order of events, same ids). `StandInWorker`
is the repositioner worker in-process: called as the dispatcher's `wait_for_ack`, it snapshots
the store, runs a repositioner and pushes / acks the tick, as the real worker does.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from tiny_world import line_network, make_request, one_zone

from dispatcher.service import (
    ClockAnswer,
    DispatcherCore,
    DropoffReport,
    PickupReport,
    PositionReport,
    RepositioningEndReport,
    VehicleEvent,
)
from repositioner.base import Context, FleetSnapshot, RepositionOrder, recent_since_s
from services.domain import Schedule, ServiceParams, Stop, StopKind
from services.ids import NodeId, RequestId, VehicleId
from services.rng import derive_rng
from services.scenario import Scenario
from services.solver_counts import empty_block, merge
from services.state.protocol import FleetStore
from services.state.records import RequestStatus
from simulator_client.run.embedded import finish_run
from simulator_client.run.kpis import RunResult
from simulator_client.world.events import (
    Assigned,
    DroppedOff,
    Event,
    PickedUp,
    Reassigned,
    Rejected,
    RepositioningEnded,
    RequestReceived,
)
from simulator_client.world.world import World

PARAMS = ServiceParams()
EXTERNAL_OFFSET = 100


def tiny_scenario(
    n: int, trips: Sequence[tuple[float, int, int]], *, zones: int = 1, name: str = "tiny"
) -> Scenario:
    """A line of `n` nodes (100 s, 1 km links), requests (time, origin, destination) by time."""
    net = line_network(n, name=name)
    net = dataclasses.replace(net, external_ids=np.arange(n, dtype=np.int64) + EXTERNAL_OFFSET)
    requests = tuple(
        make_request(i, t, o, d, net, PARAMS) for i, (t, o, d) in enumerate(sorted(trips))
    )
    return Scenario(name, net, one_zone(net, zones), requests, PARAMS)


def random_trips(count: int, n: int, seed: int, until_s: float) -> list[tuple[float, int, int]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        o, d = rng.choice(n, size=2, replace=False)
        out.append((float(rng.integers(0, int(until_s))), int(o), int(d)))
    return out


def ext(node: int) -> int:
    return int(node) + EXTERNAL_OFFSET


# -- the dispatcher, reached two ways ------------------------------------------------------------


class Api(Protocol):
    def add_vehicle(self, vid: int, node: int, time_s: float, seats: int) -> None: ...
    def report(self, reports: list[tuple[VehicleId, list[VehicleEvent]]]) -> None: ...
    def add_request(self, cid: str, origin: int, destination: int, time_s: float) -> int: ...
    def step(self, now_s: float) -> ClockAnswer: ...
    def plans(self) -> list[Any]: ...


class CoreApi:
    def __init__(self, core: DispatcherCore) -> None:
        self.core = core

    def add_vehicle(self, vid: int, node: int, time_s: float, seats: int) -> None:
        self.core.register_vehicle(
            VehicleId(vid), NodeId(node), time_s=time_s, capacity_seats=seats
        )

    def report(self, reports: list[tuple[VehicleId, list[VehicleEvent]]]) -> None:
        self.core.apply_events(reports)

    def add_request(self, cid: str, origin: int, destination: int, time_s: float) -> int:
        record, created = self.core.add_request(
            origin=NodeId(origin), destination=NodeId(destination), time_s=time_s,
            client_request_id=cid,
        )  # fmt: skip
        assert created
        return int(record.id)

    def step(self, now_s: float) -> ClockAnswer:
        return self.core.advance_clock(now_s)

    def plans(self) -> list[Any]:
        return [v.plan for v in self.core.vehicles()]


class HttpApi:
    """The same calls as JSON over an httpx-style client (TestClient), external node ids."""

    def __init__(self, client: Any, core: DispatcherCore) -> None:
        self.http, self.core = client, core

    def _ok(self, response: Any, *codes: int) -> Any:
        assert response.status_code in codes, response.text
        return response.json()

    def add_vehicle(self, vid: int, node: int, time_s: float, seats: int) -> None:
        body = {"vehicle_id": vid, "node": ext(node), "time_s": time_s, "capacity_seats": seats}
        self._ok(self.http.post("/vehicles", json=body), 201)

    def report(self, reports: list[tuple[VehicleId, list[VehicleEvent]]]) -> None:
        body = {"vehicles": [{"vehicle_id": int(v), "events": [_wire(e) for e in evs]}
                             for v, evs in reports]}  # fmt: skip
        self._ok(self.http.post("/vehicles/events", json=body), 200)

    def add_request(self, cid: str, origin: int, destination: int, time_s: float) -> int:
        body = {"client_request_id": cid, "origin": ext(origin), "destination": ext(destination),
                "time_s": time_s}  # fmt: skip
        return int(self._ok(self.http.post("/requests", json=body), 201)["id"])

    def step(self, now_s: float) -> ClockAnswer:
        raw = self._ok(self.http.post("/clock", json={"now_s": now_s}), 200)
        return decode_answer(raw)

    def plans(self) -> list[Any]:
        return [v.plan for v in self.core.vehicles()]


def _wire(e: VehicleEvent) -> dict[str, Any]:
    if isinstance(e, PositionReport):
        return {"kind": "position", "node": ext(e.node), "time_s": e.time_s}
    if isinstance(e, PickupReport):
        return {"kind": "picked_up", "request_id": int(e.request_id), "time_s": e.time_s,
                "departure_s": e.departure_s}  # fmt: skip
    if isinstance(e, DropoffReport):
        return {"kind": "dropped_off", "request_id": int(e.request_id), "time_s": e.time_s}
    return {"kind": "repositioning_ended", "node": ext(e.node), "time_s": e.time_s}


def decode_answer(raw: dict[str, Any]) -> ClockAnswer:
    from dispatcher.service import BatchDecisions
    from services.state.records import OrderRecord

    def rid_map(d: dict[str, int]) -> dict[RequestId, VehicleId]:
        return {RequestId(int(k)): VehicleId(int(v)) for k, v in d.items()}

    batches = tuple(
        BatchDecisions(b["batch_no"], b["now_s"], rid_map(b["assigned"]),
                       tuple(RequestId(r) for r in b["rejected"]), rid_map(b["reassigned"]),
                       solver=b.get("solver", {}))
        for b in raw["batches"]
    )  # fmt: skip
    schedules: dict[VehicleId, Schedule] = {
        VehicleId(int(v)): tuple(
            Stop(
                NodeId(s["node"] - EXTERNAL_OFFSET), RequestId(s["request_id"]), StopKind(s["kind"])
            )
            for s in stops
        )
        for v, stops in raw["schedules"].items()
    }
    orders = tuple(
        OrderRecord(VehicleId(o["vehicle_id"]), NodeId(o["target_node"] - EXTERNAL_OFFSET))
        for o in raw["orders"]
    )
    return ClockAnswer(raw["now_s"], batches, schedules, orders)


# -- the lockstep client -------------------------------------------------------------------------


def play(
    sc: Scenario,
    api: Api,
    *,
    fleet: int,
    seed: int,
    start_s: float,
    end_s: float,
    ticks: Callable[[int, float], bool] = lambda k, t: False,
    check_plans: bool = True,
) -> RunResult:
    """SERVICES.md's lockstep; the event log and KPIs as `run_embedded` builds them."""
    batch_s = sc.params.batch_interval_s
    world = World(sc.network, fleet_size=fleet, params=sc.params, start_s=start_s, seed=seed)
    for p in world.plans():
        api.add_vehicle(int(p.id), int(p.node), p.time_s, p.capacity_seats)
    requests = sorted(sc.requests_between(start_s, math.inf), key=lambda r: (r.time_s, r.id))
    nxt = 0
    events: list[Event] = world.initial_events()
    unreported: list[Event] = []
    vehicle_of: dict[RequestId, VehicleId] = {}
    solver = empty_block()
    batches = math.ceil((end_s - start_s) / batch_s) + 1
    for k in range(batches):
        t = start_s + k * batch_s
        world_events = world.advance(t)
        new = []
        while nxt < len(requests) and requests[nxt].time_s <= t:
            if requests[nxt].time_s < end_s:
                new.append(requests[nxt])
            nxt += 1
        events.extend(sorted(world_events + [RequestReceived.of(r) for r in new], key=_t))
        api.report(reports(world, unreported + world_events))
        if check_plans:
            assert api.plans() == world.plans(), f"the store's plans differ at {t} s"
        for r in new:
            assert api.add_request(str(r.id), r.origin, r.destination, r.time_s) == r.id
        new.sort(key=lambda r: r.id)
        table = world.active_requests()
        table.update((r.id, r) for r in new)
        answer = api.step(t)
        assert [b.now_s for b in answer.batches] == [t]
        for b in answer.batches:
            merge(solver, b.solver)
        events.extend(decisions(answer, new, vehicle_of))
        unreported = world.apply_schedules(answer.schedules, table)
        events.extend(unreported)
        if ticks(k, t):
            orders = [RepositionOrder(o.vehicle_id, o.target_node) for o in answer.orders]
            started = world.start_repositioning(orders)
            events.extend(started)
            unreported = unreported + started
        else:
            assert answer.orders == ()
    now_s = start_s + (batches - 1) * batch_s
    while not world.is_done() and now_s < end_s + 4 * 3600.0:
        now_s += batch_s
        events.extend(world.advance(now_s))
    return finish_run(
        events, world=world, final_s=now_s, scenario=sc, assignment_step_s=[],
        repositioning_step_s=[], meta={}, solver=solver,
    )  # fmt: skip


def reports(world: World, events: Sequence[Event]) -> list[tuple[VehicleId, list[VehicleEvent]]]:
    """Per vehicle: its pick-ups, drop-offs and completed repositioning legs, then its position."""
    per: dict[int, list[VehicleEvent]] = {}
    for e in events:
        item: VehicleEvent | None = None
        if isinstance(e, PickedUp):
            item = PickupReport(RequestId(e.request_id), e.time_s, e.depart_s)
        elif isinstance(e, DroppedOff):
            item = DropoffReport(RequestId(e.request_id), e.time_s)
        elif isinstance(e, RepositioningEnded) and e.completed:
            item = RepositioningEndReport(NodeId(e.node), e.time_s)
        if item is not None:
            per.setdefault(int(e.vehicle_id), []).append(item)
    return [
        (p.id, [*per.get(int(p.id), []), PositionReport(p.node, p.time_s)]) for p in world.plans()
    ]


def decisions(
    answer: ClockAnswer, new: Sequence[Any], vehicle_of: dict[RequestId, VehicleId]
) -> list[Event]:
    """The embedded loop's `_decisions`, from the answer."""
    out: list[Event] = []
    for b in answer.batches:
        for rid, vid in b.assigned.items():
            out.append(Assigned(b.now_s, rid, vid))
            vehicle_of[rid] = vid
        out.extend(Rejected(b.now_s, rid) for rid in b.rejected)
        for vid in sorted(answer.schedules):
            for stop in answer.schedules[vid]:
                prev = vehicle_of.get(stop.request_id)
                if stop.is_pickup and prev is not None and prev != vid:
                    out.append(Reassigned(b.now_s, stop.request_id, vid, prev))
                    vehicle_of[stop.request_id] = vid
    return out


def _t(e: Event) -> float:
    return e.time_s


# -- the repositioner worker, in-process ---------------------------------------------------------


class StandInWorker:
    """`wait_for_ack` that does the worker's tick itself: snapshot, algorithm, push, ack."""

    def __init__(
        self, store: FleetStore, sc: Scenario, algorithm: Any, *, seed: int, start_s: float,
        interval_s: float,
    ) -> None:  # fmt: skip
        self.store, self.sc, self.algorithm = store, sc, algorithm
        self.seed, self.start_s, self.interval_s = seed, start_s, interval_s
        self.per_tick = round(interval_s / sc.params.batch_interval_s)
        self.ticks: list[int] = []

    def __call__(self, tick: int, timeout_s: float) -> bool:
        k = tick * self.per_tick
        now_s = self.start_s + k * self.sc.params.batch_interval_s
        # the dispatcher's signal that the tick's batch is committed
        assert self.store.acked_tick("dispatcher") == k and self.store.get_clock() == now_s
        snapshot = self.snapshot(now_s)
        context = Context(self.sc.network, self.sc.zoning, self.sc.params)
        rng = derive_rng(self.seed, "repositioning", tick)
        orders = self.algorithm(snapshot, None, context, rng)
        self.store.push_orders(tick, orders)
        self.store.ack_tick("repositioner", tick)
        self.ticks.append(tick)
        return True

    def snapshot(self, now_s: float) -> FleetSnapshot:
        records = self.store.vehicles()
        held = {r.id: r.request for s in (RequestStatus.ASSIGNED, RequestStatus.PICKED_UP)
                for r in self.store.requests(s)}  # fmt: skip
        everything = [r for s in RequestStatus for r in self.store.requests(s)]
        since = now_s - self.interval_s
        rejected = [
            r.request for r in everything
            if (at := r.entered_s(RequestStatus.REJECTED)) is not None and since < at <= now_s
        ]  # fmt: skip
        recent_since = recent_since_s(now_s, self.interval_s)
        recent = [r.request for r in everything if recent_since <= r.request.time_s < now_s]
        return FleetSnapshot(
            now_s=now_s,
            vehicles=[r.plan for r in records],
            idle=tuple(r.id for r in records if r.is_idle),
            repositioning_until={r.id: r.repositioning for r in records if r.repositioning},
            requests=held,
            rejected_since_last=tuple(sorted(rejected, key=lambda r: r.id)),
            recent_requests=tuple(sorted(recent, key=lambda r: r.id)),
        )
