"""`DispatcherCore.add_batch_listener`: one `BatchEvent` per committed batch and one per applied
set of repositioning orders, in replay and live mode; a failing listener fails no batch."""

from __future__ import annotations

import logging

import pytest
from dispatch_harness import StandInWorker
from map_harness import map_scenario, next_zone_orders

from dispatcher.service import DispatcherCore
from dispatcher.service.events import BatchEvent
from dispatcher.types import AssignmentConfig
from services.ids import NodeId, VehicleId
from services.state.memory import MemoryFleetStore


class FakeMonotonic:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def core_for(sc, store, **kw) -> DispatcherCore:
    core = DispatcherCore(
        store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=1800.0, **kw
    )
    for vid, node in enumerate((0, 5, 11)):
        core.register_vehicle(VehicleId(vid), NodeId(node), time_s=0.0)
    return core


def test_replay_batches_then_the_ticks_orders() -> None:
    sc = map_scenario()
    store = MemoryFleetStore()
    worker = StandInWorker(store, sc, next_zone_orders(sc), seed=0, start_s=0.0, interval_s=900.0)
    core = core_for(sc, store, wait_for_ack=worker)
    events: list[BatchEvent] = []
    core.add_batch_listener(events.append)
    first = core.advance_clock(0.0)
    assert first.orders  # every vehicle idle: each sent to the next zone
    core.advance_clock(120.0)  # batches 1 and 2 in one call
    assert [(e.batch_no, e.decisions is None) for e in events] == [
        (0, False), (0, True), (1, False), (2, False),
    ]  # fmt: skip
    assert events[0].decisions == first.batches[0] and events[0].orders == ()
    assert events[1].orders == first.orders and events[1].now_s == 0.0
    assert [e.now_s for e in events[2:]] == [60.0, 120.0]
    core.advance_clock(120.0)  # a repeat runs nothing: no event
    assert len(events) == 4


def test_a_failing_listener_fails_no_batch(caplog: pytest.LogCaptureFixture) -> None:
    core = core_for(map_scenario(), MemoryFleetStore(), repositioning=False)
    seen: list[int] = []

    def broken(event: BatchEvent) -> None:
        raise RuntimeError("listener bug")

    core.add_batch_listener(broken)
    core.add_batch_listener(lambda e: seen.append(e.batch_no))
    with caplog.at_level(logging.ERROR, logger="dispatcher.service.core"):
        answer = core.advance_clock(60.0)
    assert [b.batch_no for b in answer.batches] == [0, 1] and seen == [0, 1]
    assert core.clock().batch_no == 1
    assert sum("batch listener" in r.getMessage() for r in caplog.records) == 2


def test_live_batches_are_told_too() -> None:
    clock = FakeMonotonic()
    core = core_for(
        map_scenario(), MemoryFleetStore(), repositioning=False, clock_mode="live",
        monotonic=clock,
    )  # fmt: skip
    events: list[BatchEvent] = []
    core.add_batch_listener(events.append)
    clock.now_s += 130.0  # scenario time 130 s: batches 0, 1 and 2 are due
    core.run_live()
    assert [(e.batch_no, e.now_s) for e in events] == [(0, 0.0), (1, 60.0), (2, 120.0)]
    assert all(e.decisions is not None and e.orders == () for e in events)
