"""The services path gives the embedded run's events and KPIs; ticks, acks, retries, restarts.

A `World` follows the SERVICES.md lockstep against `DispatcherCore` (in-process) or the HTTP app
(httpx over ASGI), on the memory store and a Redis store; the result must equal `run_embedded`'s
on the same tiny scenario, event for event.
"""

from __future__ import annotations

import threading

import pytest
from asgi_sync import sync_client
from conftest import StoreCase
from dispatch_harness import (
    PARAMS,
    CoreApi,
    HttpApi,
    StandInWorker,
    play,
    random_trips,
    tiny_scenario,
)

from dispatcher.api.app import create_app
from dispatcher.api.settings import DispatcherSettings
from dispatcher.service import AckTimeout, ClockAnswer, DispatcherCore, PositionReport
from dispatcher.types import AssignmentConfig
from repositioner.simple import React
from services.ids import NodeId, VehicleId
from services.state.protocol import BackendError, FleetStore, RunLost
from services.state.records import RequestStatus
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import deterministic_kpis

END_S = 1800.0
INTERVAL_S = 300.0
FLEET, SEED = 3, 7


@pytest.fixture(scope="module")
def sc():
    return tiny_scenario(12, random_trips(30, 12, seed=11, until_s=END_S), zones=3)


def embedded(sc, repositioner=None):
    return run_embedded(
        sc, fleet_size=FLEET, repositioner=repositioner, forecast=None,
        assignment_config=AssignmentConfig(), start_s=0.0, end_s=END_S, seed=SEED,
        repositioning_interval_s=INTERVAL_S, progress=False,
    )  # fmt: skip


def core_for(store: FleetStore, sc, **kw) -> DispatcherCore:
    return DispatcherCore(
        store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=END_S,
        repositioning_interval_s=INTERVAL_S, **kw,
    )  # fmt: skip


def same_run(services, embedded_run) -> None:
    assert services.events == embedded_run.events
    drop = {"meta", "assignment_step_s", "repositioning_step_s"}
    mine = {k: v for k, v in deterministic_kpis(services.kpis).items() if k not in drop}
    theirs = deterministic_kpis(embedded_run.kpis)
    assert mine == {k: v for k, v in theirs.items() if k in mine}
    assert services.fleet_states.equals(embedded_run.fleet_states)
    assert services.zones.equals(embedded_run.zones)


def is_tick(k: int, t: float) -> bool:
    return k % round(INTERVAL_S / PARAMS.batch_interval_s) == 0 and t < END_S


def test_no_repositioning_equals_embedded(store: FleetStore, sc) -> None:
    expected = embedded(sc)
    assert 0 < expected.kpis["served"] < expected.kpis["requests"] == 30  # a run worth comparing
    got = play(sc, CoreApi(core_for(store, sc, repositioning=False)), fleet=FLEET, seed=SEED,
               start_s=0.0, end_s=END_S)  # fmt: skip
    same_run(got, expected)
    assert store.acked_tick("dispatcher") == END_S / 60  # batches 0 .. 30 committed
    assert store.requests(RequestStatus.PENDING) == []


def test_react_through_the_worker_equals_embedded(store: FleetStore, sc) -> None:
    expected = embedded(sc, React())
    assert any(e.kind == "repositioning_started" for e in expected.events)
    worker = StandInWorker(store, sc, React(), seed=SEED, start_s=0.0, interval_s=INTERVAL_S)
    core = core_for(store, sc, wait_for_ack=worker)
    got = play(sc, CoreApi(core), fleet=FLEET, seed=SEED, start_s=0.0, end_s=END_S, ticks=is_tick)
    same_run(got, expected)
    assert worker.ticks == [0, 1, 2, 3, 4, 5]
    assert store.orders_cursor() == "5-1"
    assert core.counters.snapshot().orders_applied == sum(
        e.kind == "repositioning_started" for e in expected.events
    )


def test_over_http_equals_embedded(store: FleetStore, sc) -> None:
    expected = embedded(sc, React())
    worker = StandInWorker(store, sc, React(), seed=SEED, start_s=0.0, interval_s=INTERVAL_S)
    settings = DispatcherSettings(end_s=END_S, repositioning_interval_s=INTERVAL_S)
    app = create_app(settings, store=store, scenario=sc, wait_for_ack=worker)
    with sync_client(app) as client:
        api = HttpApi(client, app.state.core)
        got = play(sc, api, fleet=FLEET, seed=SEED, start_s=0.0, end_s=END_S, ticks=is_tick)
    same_run(got, expected)


# -- ticks and acks ------------------------------------------------------------------------------


def _one_request_scenario():
    # vehicle 0 starts at node 0 (the only access node); request 0 from node 1 at 30 s
    sc = tiny_scenario(6, [(30.0, 1, 4), (90.0, 2, 5)])
    sc.network.access[:] = False
    sc.network.access[0] = True
    return sc


def _setup(core: DispatcherCore, sc) -> None:
    core.register_vehicle(VehicleId(0), NodeId(0), time_s=0.0)
    for r in sc.requests:
        core.add_request(origin=r.origin, destination=r.destination, time_s=r.time_s,
                         client_request_id=str(r.id))  # fmt: skip


def test_a_timed_out_ack_loses_nothing(store: FleetStore) -> None:
    sc = _one_request_scenario()
    acks = iter([True, False, True])  # tick 0 acked, tick 1 times out once, then acked

    def wait(tick: int, timeout_s: float) -> bool:
        ok = next(acks)
        if ok:
            store.push_orders(tick, [])
            store.ack_tick("repositioner", tick)
        return ok

    core = DispatcherCore(
        store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
        repositioning_interval_s=60.0, wait_for_ack=wait, ack_timeout_s=0.01,
    )  # fmt: skip
    _setup(core, sc)
    assert core.advance_clock(0.0).batches[0].assigned == {}
    with pytest.raises(AckTimeout, match="tick 1 at 60.0 s: the repositioner did not ack") as err:
        core.advance_clock(60.0)
    assert err.value.tick == 1 and "no heartbeat" in str(err.value)
    # the batch is committed: request 0 is assigned, the clock says 60 s, the worker was told
    assert store.get_request(0).status is RequestStatus.ASSIGNED
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (60.0, 1)
    answer = core.advance_clock(60.0)  # the retry waits again and answers for both calls
    assert [(b.batch_no, b.assigned) for b in answer.batches] == [(1, {0: 0})]
    assert answer.batches[0].repositioning_s is not None
    assert [s.request_id for s in answer.schedules[VehicleId(0)]] == [0, 0]
    assert core.advance_clock(60.0) == answer  # a repeat gets the same answer
    assert store.orders_cursor() == "1-1"


def _at_tick_0(store: FleetStore, ack_timeout_s: float, then) -> ClockAnswer:
    """`advance_clock(0.0)` of a one-request run while a thread calls `then()` once batch 0
    is committed and the worker told (tick 0 is due then)."""
    sc = _one_request_scenario()
    core = DispatcherCore(
        store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
        ack_timeout_s=ack_timeout_s,
    )  # fmt: skip
    _setup(core, sc)
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            if store.acked_tick("dispatcher") == 0:
                then()
                return
            stop.wait(0.001)

    thread = threading.Thread(target=watch)
    thread.start()
    try:
        return core.advance_clock(0.0)
    finally:
        stop.set()
        thread.join()


def test_the_worker_acks_from_another_thread(store: FleetStore) -> None:
    def worker() -> None:
        store.push_orders(0, [])
        store.ack_tick("repositioner", 0)

    answer = _at_tick_0(store, 30.0, worker)
    assert [b.batch_no for b in answer.batches] == [0]
    assert store.acked_tick("repositioner") == 0 and store.orders_cursor() == "0-1"


def test_waiting_for_the_worker_stops_once_the_store_lost_the_run(case: StoreCase) -> None:
    case.store.claim_run({"start_s": "0.0"})
    with pytest.raises(RunLost):  # no worker acks; not an AckTimeout after the 120 s
        _at_tick_0(case.store, 120.0, case.lose_run)


def test_orders_go_to_idle_vehicles_only(store: FleetStore) -> None:
    sc = _one_request_scenario()

    def wait(tick: int, timeout_s: float) -> bool:
        from repositioner.base import RepositionOrder

        orders = [
            RepositionOrder(VehicleId(0), NodeId(0)),  # already there: skipped
            RepositionOrder(VehicleId(1), NodeId(3)),  # busy with request 0 by now: skipped
            RepositionOrder(VehicleId(2), NodeId(5)),
            RepositionOrder(VehicleId(2), NodeId(4)),  # a second order for it: skipped
            RepositionOrder(VehicleId(9), NodeId(4)),  # unknown: skipped
        ]
        store.push_orders(tick, orders if tick == 1 else [])
        store.ack_tick("repositioner", tick)
        return True

    core = DispatcherCore(
        store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
        repositioning_interval_s=60.0, wait_for_ack=wait,
    )  # fmt: skip
    _setup(core, sc)
    core.register_vehicle(VehicleId(1), NodeId(1), time_s=0.0)
    core.register_vehicle(VehicleId(2), NodeId(2), time_s=0.0)
    core.advance_clock(0.0)
    core.apply_events([(VehicleId(v), [PositionReport(NodeId(v), 60.0)]) for v in range(3)])
    answer = core.advance_clock(60.0)
    assert answer.batches[0].assigned == {0: 1}  # vehicle 1 waits at node 1: the closest
    assert [(o.vehicle_id, o.target_node) for o in answer.orders] == [(2, 5)]
    assert answer.orders[0].from_node == 2  # where it was when sent (the map's arrow starts)
    v2 = store.get_vehicle(VehicleId(2))
    assert v2.repositioning == (5, 60.0 + 300.0) and not v2.is_idle
    assert store.get_vehicle(VehicleId(1)).repositioning is None
    assert store.get_vehicle(VehicleId(0)).repositioning is None


def test_a_restarted_dispatcher_resumes_from_the_store(store: FleetStore) -> None:
    sc = _one_request_scenario()
    first = core_for(store, sc, repositioning=False)
    _setup(first, sc)
    first.advance_clock(0.0)
    first.advance_clock(60.0)
    again = core_for(store, sc, repositioning=False)
    state = again.clock()
    assert (state.now_s, state.batch_no, state.last_batch_s) == (60.0, 1, 60.0)
    answer = again.advance_clock(120.0)
    assert [b.batch_no for b in answer.batches] == [2]
    assert answer.batches[0].assigned == {1: 0}


def test_live_mode_follows_the_wall_clock(store: FleetStore) -> None:
    sc = _one_request_scenario()
    wall = [1000.0]
    core = DispatcherCore(
        store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
        clock_mode="live", monotonic=lambda: wall[0],
    )  # fmt: skip
    core.register_vehicle(VehicleId(0), NodeId(0))
    record, _ = core.add_request(origin=NodeId(1), destination=NodeId(4))  # time: now, 0 s
    assert record.request.time_s == 0.0
    assert core.seconds_to_next_batch() == 0.0
    assert [b.assigned for b in core.run_live().batches] == [{0: 0}]
    wall[0] += 45.0
    assert core.seconds_to_next_batch() == 15.0
    assert core.run_live().batches == ()
    wall[0] += 15.0
    assert [b.batch_no for b in core.run_live().batches] == [1]
    with pytest.raises(ValueError, match="live mode"):
        core.advance_clock(120.0)


class _TickAnswerLostOnce:
    """A store whose first `commit_tick` of tick 1 commits, then fails (the answer is lost)."""

    def __init__(self, store: FleetStore) -> None:
        self._store, self.failed = store, False

    def commit_tick(self, tick: int, **kw: object) -> bool:
        done = self._store.commit_tick(tick, **kw)  # type: ignore[arg-type]
        if tick == 1 and not self.failed:
            self.failed = True
            raise BackendError("commit_tick: Redis failed: connection reset (injected)")
        return done

    def __getattr__(self, name: str) -> object:
        return getattr(self._store, name)


def test_a_tick_retried_after_a_lost_answer_answers_with_its_orders(store: FleetStore) -> None:
    sc = _one_request_scenario()

    def wait(tick: int, timeout_s: float) -> bool:
        from repositioner.base import RepositionOrder

        store.push_orders(tick, [RepositionOrder(VehicleId(2), NodeId(5))] if tick == 1 else [])
        store.ack_tick("repositioner", tick)
        return True

    flaky = _TickAnswerLostOnce(store)

    def dispatcher() -> DispatcherCore:
        return DispatcherCore(
            flaky, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
            repositioning_interval_s=60.0, wait_for_ack=wait,
        )  # fmt: skip

    core = dispatcher()
    core.register_vehicle(VehicleId(2), NodeId(2), time_s=0.0)
    core.advance_clock(0.0)
    with pytest.raises(BackendError, match="injected"):
        core.advance_clock(60.0)  # the orders were applied, then the answer was lost
    assert store.get_vehicle(VehicleId(2)).repositioning == (5, 60.0 + 300.0)
    answer = core.advance_clock(60.0)  # the client retries the step
    assert [(o.vehicle_id, o.target_node, o.from_node) for o in answer.orders] == [(2, 5, 2)]
    assert [b.batch_no for b in answer.batches] == [1]
    again = dispatcher().advance_clock(60.0)  # a restarted dispatcher answers the same
    assert again.orders == answer.orders and again.schedules == answer.schedules
    assert [b.assigned for b in again.batches] == [b.assigned for b in answer.batches]
    assert store.orders_cursor() == "1-1"


class _Killed(Exception):
    """Stands for a kill -9 of the dispatcher at a point (the process's memory is gone)."""


def test_a_dispatcher_killed_waiting_at_a_tick_answers_the_batch_after_a_restart(
    store: FleetStore,
) -> None:
    sc = _one_request_scenario()
    calls: list[int] = []

    def wait(tick: int, timeout_s: float) -> bool:
        calls.append(tick)
        if tick == 1 and calls.count(1) == 1:
            raise _Killed  # the batch of tick 1 is committed; the worker has not acked yet
        store.push_orders(tick, [], ack="repositioner")
        return True

    def dispatcher() -> DispatcherCore:
        return DispatcherCore(
            store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
            repositioning_interval_s=60.0, wait_for_ack=wait,
        )  # fmt: skip

    core = dispatcher()
    core.register_vehicle(VehicleId(2), NodeId(2), time_s=0.0)
    core.advance_clock(0.0)
    core.add_request(origin=NodeId(1), destination=NodeId(4), time_s=30.0)
    with pytest.raises(_Killed):
        core.advance_clock(60.0)
    assert store.acked_tick("dispatcher") == 1  # batch 1 committed before the kill
    answer = dispatcher().advance_clock(60.0)  # a new process; the client retries
    assert [b.batch_no for b in answer.batches] == [1]
    assert [dict(b.assigned) for b in answer.batches] == [{0: 2}]
    assert list(answer.schedules) == [2]
    assert calls == [0, 1, 1]


def test_the_compared_runs_move_an_assigned_request(sc) -> None:
    """Eq. 9 is the default: the embedded run the services' runs are compared with moves a
    request assigned earlier to another vehicle, so that path is compared too."""
    assert sum(e.kind == "reassigned" for e in embedded(sc).events) >= 1


def test_a_repeated_step_does_not_take_back_a_later_report(store: FleetStore) -> None:
    """A client that resumes repeats the step last answered with its reports; what it reported
    since (the replay's last report, after the drain) stands."""
    sc = _one_request_scenario()
    core = core_for(store, sc, repositioning=False)
    _setup(core, sc)
    core.advance_clock(0.0)
    step = [(VehicleId(0), [PositionReport(NodeId(1), 70.0)])]
    first = core.advance_clock(60.0, reports=step)
    core.apply_events([(VehicleId(0), [PositionReport(NodeId(3), 200.0)])])
    again = core.advance_clock(60.0, reports=step)
    assert again == first
    plan = store.get_vehicle(VehicleId(0)).plan
    assert (plan.node, plan.time_s) == (3, 200.0)
