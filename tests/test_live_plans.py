"""The live rules, exactly, on a line of 100 s links (`dispatcher.service.live_plans`), and the
batch listeners, the offline rule, the worker on the live clock and presumed stops confirmed.

Vehicle 0 starts at node 0 at 0 s; request 0 (0 s, node 1 -> node 3: 200 s direct, latest
pick-up 360 s, max ride 280 s). Its schedule: pick-up at node 1 (arrival 100 s, departure 130 s),
drop-off at node 3 (arrival 330 s, departure 360 s)."""

from __future__ import annotations

import logging

import pytest
from dispatch_harness import PARAMS, tiny_scenario
from tiny_world import make_request

from dispatcher.service import BatchEvent, DispatcherCore, PickupReport
from dispatcher.service.live_plans import advance, expired
from dispatcher.service.vehicle_events import DropoffReport, apply_events
from dispatcher.types import AssignmentConfig
from repositioner.base import RepositionOrder
from repositioner.worker import RepositionerWorker
from services.domain import Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import Timing
from services.state.memory import MemoryFleetStore
from services.state.records import RequestRecord, RequestStatus, VehicleRecord

SC = tiny_scenario(6, [])
NET = SC.network
TIMING = Timing(tt_flat=NET.tt_flat, node_count=NET.node_count, boarding_s=PARAMS.boarding_s)
R0 = make_request(0, 0.0, 1, 3, NET, PARAMS)
RIDE = (
    Stop(NodeId(1), RequestId(0), StopKind.PICKUP),
    Stop(NodeId(3), RequestId(0), StopKind.DROPOFF),
)


def vehicle(node: int = 0, time_s: float = 0.0, schedule=RIDE, **kw) -> VehicleRecord:
    return VehicleRecord(
        VehiclePlan(VehicleId(0), NodeId(node), time_s, 4, schedule=schedule, **kw)
    )


def at(now_s: float, record: VehicleRecord | None = None, expired_ids=frozenset()):
    return advance(
        record or vehicle(), {R0.id: R0}, expired_ids=expired_ids, timing=TIMING, path=NET.path,
        now_s=now_s,
    )  # fmt: skip


def test_the_request_and_its_planned_times() -> None:
    assert (R0.direct_time_s, R0.latest_pickup_s, R0.max_ride_time_s) == (200.0, 360.0, 280.0)


def test_on_the_way_to_its_first_stop_the_vehicle_is_planned_from_the_next_node() -> None:
    plan = at(60.0).record.plan
    assert (plan.node, plan.time_s, plan.schedule, plan.onboard) == (1, 100.0, RIDE, ())


def test_a_pickup_whose_arrival_passed_is_presumed_on_board() -> None:
    plan = at(120.0).record.plan  # boarding at node 1 until 130 s
    assert (plan.node, plan.time_s, plan.schedule) == (1, 130.0, RIDE[1:])
    assert plan.onboard == (0,) and plan.ride_deadline_s == {0: 130.0 + 280.0}
    plan = at(200.0).record.plan  # driving 1 -> 3: node 2 at 230 s
    assert (plan.node, plan.time_s, plan.schedule, plan.onboard) == (2, 230.0, RIDE[1:], (0,))


def test_after_its_last_stop_the_vehicle_rests_where_it_ended() -> None:
    plan = at(400.0).record.plan
    assert (plan.node, plan.time_s, plan.schedule, plan.onboard) == (3, 360.0, (), ())


def test_an_unconfirmed_pickup_expires_after_its_latest_pickup() -> None:
    record = RequestRecord(R0, client_request_id="a", status=RequestStatus.ASSIGNED)
    assert expired([record], 360.0) == [] and expired([record], 361.0) == [0]
    picked = RequestRecord(R0, client_request_id="a", status=RequestStatus.PICKED_UP)
    assert expired([picked], 361.0) == []
    plan = at(
        420.0,
        vehicle(1, 130.0, RIDE[1:], onboard=(RequestId(0),), ride_deadline_s={RequestId(0): 410.0}),
        frozenset({RequestId(0)}),
    )
    plan = plan.record.plan  # fmt: skip
    assert (plan.node, plan.time_s, plan.schedule, plan.onboard) == (1, 130.0, (), ())


def test_a_late_schedule_gives_its_unpicked_requests_back() -> None:
    late = at(300.0, vehicle(0, 300.0))  # reported at node 0 at 300 s: pick-up at 400 s > 360 s
    assert late.returned == (0,) and late.record.plan.schedule == ()


def test_a_late_onboard_dropoff_keeps_its_place_with_the_deadline_it_can_make() -> None:
    drop = (RIDE[1],)
    rec = vehicle(0, 50.0, drop, onboard=(RequestId(0),), ride_deadline_s={RequestId(0): 200.0})
    out = at(50.0, rec)
    assert out.returned == () and out.record.plan.schedule == drop
    assert out.record.plan.ride_deadline_s == {0: 350.0}  # arrival at node 3: 50 + 300


def test_a_repositioning_leg_is_followed_and_ends_at_its_target() -> None:
    rec = VehicleRecord(
        VehiclePlan(VehicleId(0), NodeId(0), 0.0, 4), repositioning=(NodeId(3), 300.0)
    )
    mid = at(150.0, rec).record
    assert (mid.plan.node, mid.plan.time_s, mid.repositioning) == (2, 200.0, (3, 300.0))
    end = at(301.0, rec).record
    assert (end.plan.node, end.plan.time_s, end.repositioning) == (3, 300.0, None)


def test_a_presumed_pickup_and_dropoff_are_confirmed_by_late_reports() -> None:
    assigned = RequestRecord(R0, "a", status=RequestStatus.ASSIGNED, vehicle_id=VehicleId(0))
    onboard = at(200.0).record  # presumed on board
    new, ups = apply_events(onboard, [PickupReport(RequestId(0), 101.0, 131.0)], {0: assigned})
    assert [u.status for u in ups] == [RequestStatus.PICKED_UP]
    assert new.plan.ride_deadline_s == {0: 131.0 + 280.0} and new.plan.schedule == RIDE[1:]
    done = at(400.0).record  # presumed delivered: nothing left to remove
    events = [PickupReport(RequestId(0), 101.0, 131.0), DropoffReport(RequestId(0), 331.0)]
    new, ups = apply_events(done, events, {0: assigned})
    assert [u.status for u in ups] == [RequestStatus.PICKED_UP, RequestStatus.DELIVERED]
    assert (new.plan.schedule, new.plan.onboard) == ((), ())


# -- the core: listeners and the offline rule ---------------------------------------------------


def live_core(store, wall, **kw) -> DispatcherCore:
    return DispatcherCore(
        store, SC, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
        clock_mode="live", monotonic=lambda: wall[0], repositioning=False, **kw,
    )  # fmt: skip


def test_batch_listeners_hear_each_batch_once_and_their_errors_are_ignored(caplog) -> None:
    store, wall = MemoryFleetStore(), [0.0]
    core = live_core(store, wall)
    heard: list[BatchEvent] = []

    def broken(event: BatchEvent) -> None:
        raise RuntimeError("listener bug")

    core.add_batch_listener(broken)
    core.add_batch_listener(heard.append)
    core.register_vehicle(VehicleId(0), NodeId(0))
    core.add_request(origin=NodeId(1), destination=NodeId(3))
    with caplog.at_level(logging.ERROR):
        core.run_live()
        wall[0] = 125.0
        core.run_live()
    assert [(e.batch_no, e.now_s, e.orders) for e in heard] == [
        (0, 0.0, ()),
        (1, 60.0, ()),
        (2, 120.0, ()),
    ]
    assert heard[0].decisions is not None and heard[0].decisions.assigned == {0: 0}
    assert (
        sum(
            "listener bug" in r.getMessage() or "listener" in r.getMessage() for r in caplog.records
        )
        == 3
    )
    store.push_orders(0, [RepositionOrder(VehicleId(0), NodeId(5))])
    core.run_live()  # vehicle 0 is busy: nothing applied, nothing heard
    assert len(heard) == 3


def test_batch_listeners_hear_applied_orders_and_replay_batches() -> None:
    store = MemoryFleetStore()
    heard: list[BatchEvent] = []
    core = DispatcherCore(
        store, SC, assignment_config=AssignmentConfig(), start_s=0.0, end_s=600.0,
        repositioning=False,
    )  # fmt: skip
    core.add_batch_listener(heard.append)
    core.register_vehicle(VehicleId(0), NodeId(0))
    core.advance_clock(60.0)
    core.advance_clock(60.0)  # a repeat: its batches are not heard again
    assert [e.batch_no for e in heard] == [0, 1]
    wall = [0.0]
    live = live_core(MemoryFleetStore(), wall)
    live.add_batch_listener(heard.append)
    live.register_vehicle(VehicleId(0), NodeId(0))
    live.store.push_orders(0, [RepositionOrder(VehicleId(0), NodeId(5))])
    live.run_live()
    assert heard[-1].decisions is None and [o.vehicle_id for o in heard[-1].orders] == [0]


def test_a_vehicle_that_stops_reporting_gets_no_new_requests() -> None:
    store, wall = MemoryFleetStore(), [0.0]
    core = live_core(store, wall, offline_after_s=120.0)
    core.register_vehicle(VehicleId(0), NodeId(1))  # nearer the requests
    core.register_vehicle(VehicleId(1), NodeId(4))
    wall[0] = 170.0
    core.apply_events([(VehicleId(1), [])], labels=[""])  # vehicle 1 is heard from at 170 s
    assert core.live.offline(170.0) == {0}
    core.add_request(origin=NodeId(1), destination=NodeId(3))  # at 170 s: the batch at 180 s
    wall[0] = 180.0
    decisions = [b.assigned for b in core.run_live().batches]
    assert decisions[-1] == {0: 1}  # vehicle 0, silent since 0 s, was nearer


# -- the worker on the live clock ---------------------------------------------------------------


def test_the_live_worker_runs_only_the_latest_due_tick() -> None:
    store = MemoryFleetStore()
    ticks: list[float] = []

    def algorithm(snapshot, forecast, context, rng):
        ticks.append(snapshot.now_s)
        return []

    zoned = tiny_scenario(6, [], zones=2)
    worker = RepositionerWorker(
        store, zoned, algorithm=algorithm, forecast=None, seed=0, start_s=0.0, end_s=3600.0,
        interval_s=120.0, live=True,
    )  # fmt: skip
    assert not worker.run_once()  # no clock yet
    store.set_clock(250.0)  # ticks 0 (0 s) and 1 (120 s) and 2 (240 s) are due
    assert worker.run_once() and ticks == [240.0]
    assert not worker.run_once()
    store.set_clock(360.0)
    assert worker.run_once() and ticks == [240.0, 360.0]


@pytest.mark.parametrize("speed", [1.0, 60.0])
def test_the_live_clock_runs_at_its_speed_from_its_start(speed: float) -> None:
    wall = [10.0]
    core = live_core(MemoryFleetStore(), wall, speed=speed, live_start_s=90.0)
    assert core.now_s() == 90.0 and core.lockstep.last_batch == 1  # batches 0, 1 do not run
    assert core.seconds_to_next_batch() == 30.0 / speed
    wall[0] += 30.0 / speed
    assert [b.batch_no for b in core.run_live().batches] == [2]


def test_the_command_line_live_options() -> None:
    from datetime import datetime

    from dispatcher.api.cli import settings_from_args
    from dispatcher.api.settings import DispatcherSettings
    from simulator_client.cli.main import build_parser

    def parse(*argv: str):
        return settings_from_args(build_parser().parse_args(["dispatcher", *argv]))

    s = parse("--clock", "live", "--speed", "60", "--offline-after-s", "300", "--end", "24h")
    assert (s.speed, s.offline_after_s, s.live_start_s()) == (60.0, 300.0, None)
    s = parse("--clock", "live", "--time-of-day", "--start", "7h", "--end", "24h")
    assert s.live_start_s(datetime(2026, 12, 18, 8, 30, 15)) == 8 * 3600 + 30 * 60 + 15
    assert s.live_start_s(datetime(2026, 12, 18, 6, 0, 0)) == 6 * 3600  # waits for 7h
    late = DispatcherSettings(clock="live", time_of_day=True, end_s=9 * 3600.0)
    with pytest.raises(ValueError, match="time_of_day: it is 21:00:00, after the slice end"):
        late.live_start_s(datetime(2026, 12, 18, 21, 0, 0))
    with pytest.raises(ValueError, match="--speed and --time-of-day are for --clock live"):
        parse("--speed", "60")
    with pytest.raises(ValueError, match="speed"):
        parse("--clock", "live", "--speed", "0")


def test_a_late_vehicles_request_is_planned_again_on_another_vehicle() -> None:
    from dispatcher.service import PositionReport

    store, wall = MemoryFleetStore(), [0.0]
    core = live_core(store, wall)
    core.register_vehicle(VehicleId(0), NodeId(0))
    core.register_vehicle(VehicleId(1), NodeId(3))
    core.add_request(origin=NodeId(1), destination=NodeId(2))
    assert [b.assigned for b in core.run_live().batches] == [{0: 0}]
    wall[0] = 50.0  # vehicle 0 turns up at node 5: its pick-up could begin at 450 s > 360 s
    core.apply_events([(VehicleId(0), [PositionReport(NodeId(5), 50.0)])], labels=[""])
    wall[0] = 60.0
    (batch,) = core.run_live().batches
    assert batch.assigned == {0: 1}  # back in the batch, taken by vehicle 1
    record = store.get_request(RequestId(0))
    assert (record.status, record.vehicle_id, record.pickup_eta_s) == ("assigned", 1, 260.0)
    assert store.get_vehicle(VehicleId(0)).plan.schedule == ()


class _StoreDown(MemoryFleetStore):
    """A memory store whose fleet read fails while `down` (Redis unreachable)."""

    down = False

    def vehicles(self):
        if self.down:
            from services.state.protocol import BackendError

            raise BackendError("connection refused")
        return super().vehicles()


def test_a_store_failure_is_no_batch_failure_the_batch_runs_once_it_answers() -> None:
    from services.state.protocol import BackendError

    store, wall = _StoreDown(), [0.0]
    core = live_core(store, wall)
    core.register_vehicle(VehicleId(0), NodeId(0))
    core.add_request(origin=NodeId(1), destination=NodeId(3))
    store.down = True
    with pytest.raises(BackendError):
        core.run_live()  # the live loop logs it, marks /healthz degraded and retries
    assert core.counters.snapshot().batch_failures == 0 and core.lockstep.last_batch is None
    store.down = False
    assert [b.assigned for b in core.run_live().batches] == [{0: 0}]
