"""The repositioner worker on the in-memory store: when a tick is due, what it sees, restarts."""

from __future__ import annotations

from dataclasses import replace

import pytest
from tiny_world import line_network, make_request, one_zone

from repositioner.base import RepositionOrder
from repositioner.store_snapshot import settled_plan
from repositioner.worker import RepositionerWorker
from services.domain import ServiceParams, Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.scenario import Scenario
from services.schedules import Timing
from services.state.memory import MemoryFleetStore
from services.state.records import RequestRecord, RequestStatus, StatusUpdate, VehicleRecord

PARAMS = ServiceParams()
NET = line_network(6)  # 0 - 1 - ... - 5, 100 s a link
TIMING = Timing(NET.tt_flat, NET.node_count, PARAMS.boarding_s)
START_S = 3600.0


def scenario() -> Scenario:
    return Scenario("tiny", NET, one_zone(NET, 2), (), PARAMS)  # type: ignore[arg-type]


class SendAllToFive:
    """Every idle vehicle to node 5; records what it was shown."""

    def __init__(self) -> None:
        self.seen: list = []

    def __call__(self, snapshot, forecast, context, rng):
        self.seen.append((snapshot, rng.integers(1 << 30)))
        return [RepositionOrder(v, NodeId(5)) for v in snapshot.idle]


def plan(vid: int, node: int, time_s: float, **kw) -> VehiclePlan:
    return VehiclePlan(VehicleId(vid), NodeId(node), time_s, 4, **kw)


def fleet_store() -> MemoryFleetStore:
    store = MemoryFleetStore()
    store.upsert_vehicle(VehicleRecord(plan(0, 1, START_S)))
    store.upsert_vehicle(VehicleRecord(plan(1, 3, START_S)))
    return store


def worker(store, algorithm, **kw) -> RepositionerWorker:
    return RepositionerWorker(
        store,
        scenario(),
        algorithm=algorithm,
        forecast=None,
        seed=7,
        start_s=START_S,
        end_s=START_S + 3600.0,
        **kw,
    )


def test_a_tick_waits_for_the_dispatchers_batch_then_runs_once():
    store, algo = fleet_store(), SendAllToFive()
    w = worker(store, algo)
    assert w.ticks == 4 and w.tick_time_s(3) == START_S + 2700.0 and w.batch_no(3) == 45
    assert w.run_once() is False  # batch 0 not committed
    assert store.alive("repositioner")
    store.ack_tick("dispatcher", 0)
    assert w.run_once() is True
    assert store.acked_tick("repositioner") == 0
    [batch] = store.read_orders()
    assert (batch.stream_id, batch.tick) == ("0-1", 0)
    assert [(o.vehicle_id, o.target_node) for o in batch.orders] == [(0, 5), (1, 5)]
    store.ack_tick("dispatcher", 14)
    assert w.run_once() is False  # tick 1 is batch 15
    store.ack_tick("dispatcher", 15)
    assert w.run_once() is True and store.acked_tick("repositioner") == 1
    assert [s.now_s for s, _ in algo.seen] == [START_S, START_S + 900.0]


def test_no_tick_at_or_after_the_slice_end():
    store = fleet_store()
    w = worker(store, SendAllToFive())
    store.ack_tick("repositioner", 3)
    store.ack_tick("dispatcher", 60)  # the batch at the end time
    assert w.run_once() is False and w.done()


class DiesAtPush:
    """A store that fails at `push_orders` once: a worker killed before its push-and-ack."""

    def __init__(self, inner) -> None:
        self.inner, self.armed = inner, True

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def push_orders(self, tick, orders, **kw):
        if self.armed:
            self.armed = False
            raise SystemExit("killed")
        return self.inner.push_orders(tick, orders, **kw)


def test_a_restarted_worker_redoes_the_unacked_tick_with_the_same_result():
    store, first, second = fleet_store(), SendAllToFive(), SendAllToFive()
    store.ack_tick("dispatcher", 0)
    with pytest.raises(SystemExit):
        worker(DiesAtPush(store), first).run_once()
    assert store.acked_tick("repositioner") is None and store.read_orders() == []
    assert worker(store, second).run_once() is True  # a new process on the same store
    assert store.acked_tick("repositioner") == 0  # pushed and acked in one write
    assert len(store.read_orders()) == 1
    (snap_a, draw_a), (snap_b, draw_b) = first.seen[0], second.seen[0]
    assert snap_a == snap_b and draw_a == draw_b  # same snapshot, same random stream


def test_snapshot_idle_legs_requests_rejected_and_recent_windows():
    store = fleet_store()
    store.upsert_vehicle(VehicleRecord(plan(2, 4, START_S + 900.0)))
    reqs = {
        rid: make_request(rid, t, o, d, NET, PARAMS)
        for rid, t, o, d in [
            (0, START_S - 2701.0, 0, 2),  # before tick 1's window, [t - 1 h, t)
            (4, START_S - 2699.0, 0, 2),  # an hour before tick 1: in its window
            (1, START_S + 10.0, 1, 4),  # rejected in batch 1: in tick 1's window
            (2, START_S + 899.0, 2, 5),  # assigned to vehicle 1
            (3, START_S + 900.0, 0, 3),  # at the tick: not "recent" (window is [t - 1 h, t))
        ]
    }
    for r in reqs.values():
        store.add_request(RequestRecord.new(r, client_request_id=str(r.id)))
    store.set_request_status(StatusUpdate(RequestId(0), RequestStatus.REJECTED, START_S))
    store.set_request_status(StatusUpdate(RequestId(1), RequestStatus.REJECTED, START_S + 60.0))
    store.set_request_status(StatusUpdate(RequestId(3), RequestStatus.REJECTED, START_S + 900.0))
    store.set_request_status(
        StatusUpdate(RequestId(2), RequestStatus.ASSIGNED, START_S + 900.0, VehicleId(1), 0.0)
    )
    v1 = store.get_vehicle(VehicleId(1))
    schedule = (
        Stop(NodeId(2), RequestId(2), StopKind.PICKUP),
        Stop(NodeId(5), 2, StopKind.DROPOFF),
    )
    store.upsert_vehicle(
        replace(v1, plan=replace(v1.plan, time_s=START_S + 900.0, schedule=schedule))
    )
    v0 = store.get_vehicle(VehicleId(0))
    store.upsert_vehicle(replace(v0, repositioning=(NodeId(5), START_S + 1200.0)))
    snap = worker(store, SendAllToFive()).snapshot(1)
    assert snap.now_s == START_S + 900.0
    assert snap.idle == (2,)
    assert snap.repositioning_until == {0: (5, START_S + 1200.0)}
    assert sorted(snap.requests) == [2]
    assert [r.id for r in snap.rejected_since_last] == [1, 3]  # (tick 0, tick 1]
    assert [r.id for r in snap.recent_requests] == [1, 2, 4]  # [tick 1 - 1 h, tick 1)


def test_settled_plan_begins_the_stops_the_world_begins_at_the_tick():
    r = make_request(0, 90.0, 2, 4, NET, PARAMS)
    s = make_request(1, 95.0, 2, 5, NET, PARAMS)
    schedule = (
        Stop(NodeId(2), r.id, StopKind.PICKUP),
        Stop(NodeId(2), s.id, StopKind.PICKUP),
        Stop(NodeId(4), r.id, StopKind.DROPOFF),
        Stop(NodeId(5), s.id, StopKind.DROPOFF),
    )
    table = {r.id: r, s.id: s}
    at_node_now = plan(0, 2, 100.0, schedule=schedule)
    settled = settled_plan(at_node_now, 100.0, table, TIMING)
    assert settled.time_s == 130.0  # both board together: one 30 s boarding
    assert settled.onboard == (0, 1)
    assert settled.ride_deadline_s == {0: 130.0 + r.max_ride_time_s, 1: 130.0 + s.max_ride_time_s}
    assert settled.schedule == schedule[2:]
    later = plan(0, 2, 120.0, schedule=schedule)  # reaches node 2 after the tick: nothing begun
    assert settled_plan(later, 100.0, table, TIMING) is later
    elsewhere = plan(0, 1, 100.0, schedule=schedule)  # must drive first
    assert settled_plan(elsewhere, 100.0, table, TIMING) is elsewhere
