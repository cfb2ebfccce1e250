"""The repositioner worker: every 900 s tick of the shared clock, snapshot → algorithm → orders.

In the style of an arq worker: it takes the store it is given (never opens a connection), has
`run_once()` for tests and `run_forever()` for production, and says it lives through a heartbeat
key with a TTL. The protocol (docs/SERVICES.md): tick j is due once the dispatcher has committed
the batch at the tick's time and the worker's own ack is below j. The worker then builds the
snapshot from the store (`repositioner.store_snapshot`), runs the algorithm with
`derive_rng(seed, "repositioning", j)`, pushes the orders of tick j and acknowledges j.

Restarts lose nothing: the orders of tick j and the ack of j are one write (`push_orders(j, ...,
ack="repositioner")`), and the dispatcher waits for the ack before it changes the fleet again,
so a worker killed before that write finds the same store state when it comes back and
recomputes the same orders; killed after it, it goes on at tick j + 1.

A lost store stops the worker: once it claimed the run, every write checks the run's
incarnation, and so does each heartbeat (every third of its TTL) and the first call after the
store failed (a reconnect); `RunLost` ends `run_forever` (the command exits 1 with one line).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from repositioner.base import Context, FleetSnapshot, RepositionOrder, call_counted
from repositioner.store_snapshot import snapshot_from_store
from services.faults import fault_point
from services.rng import derive_rng
from services.schedules import timing_for
from services.state.protocol import BackendError
from services.step_clock import step_seconds, step_started

if TYPE_CHECKING:
    from repositioner.base import Forecast, Repositioner
    from services.scenario import Scenario
    from services.state.protocol import FleetStore

log = logging.getLogger(__name__)

PROCESS = "repositioner"
"""The worker's name in `ack_tick` / `heartbeat`."""
DISPATCHER = "dispatcher"
"""Whose acks say which batch is committed (`ack_tick(DISPATCHER, batch_no)`)."""
DEFAULT_HEARTBEAT_TTL_S = 10.0


@dataclass(frozen=True, slots=True)
class TickReport:
    """What one tick did (for logs and tests)."""

    tick: int
    now_s: float
    orders: tuple[RepositionOrder, ...]
    idle: int
    step_s: float = field(compare=False)
    """Wall time of the algorithm call alone."""
    snapshot_s: float = field(default=0.0, compare=False)
    """Wall time of reading the snapshot from the store."""


class RepositionerWorker:
    """Runs `algorithm` at every repositioning tick of the run in `store`."""

    def __init__(
        self,
        store: FleetStore,
        scenario: Scenario,
        *,
        algorithm: Repositioner,
        forecast: Forecast | None,
        seed: int,
        start_s: float,
        end_s: float,
        interval_s: float = 900.0,
        heartbeat_ttl_s: float = DEFAULT_HEARTBEAT_TTL_S,
        on_tick: Callable[[TickReport], None] | None = None,
        live: bool = False,
    ) -> None:
        """`live`: the dispatcher runs on the live clock (no waiting for our acks): a tick is
        due once the stored clock reached its time, and only the latest due tick runs (orders
        for a tick long gone would send vehicles by a fleet that has moved on)."""
        batch_s = scenario.params.batch_interval_s
        ratio = interval_s / batch_s
        if interval_s <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"interval_s={interval_s}: must be a positive multiple of the batch interval "
                f"({batch_s} s)"
            )
        if not end_s > start_s:
            raise ValueError(f"end_s={end_s} must be after start_s={start_s}")
        if not heartbeat_ttl_s > 0:
            raise ValueError(f"heartbeat_ttl_s={heartbeat_ttl_s} must be positive")
        self.store = store
        self.scenario = scenario
        self.algorithm = algorithm
        self.forecast = forecast
        self.seed = int(seed)
        self.start_s = float(start_s)
        self.end_s = float(end_s)
        self.interval_s = float(interval_s)
        self.batch_s = float(batch_s)
        self.per_tick = round(ratio)
        self.heartbeat_ttl_s = float(heartbeat_ttl_s)
        self.on_tick = on_tick
        self.live = live
        net = scenario.network
        self.timing = timing_for(net, scenario.params)
        self.context = Context(net, scenario.zoning, scenario.params)
        self.ticks = math.ceil((self.end_s - self.start_s) / self.interval_s)
        """Ticks of the run: 0 .. ticks - 1 (tick times before end_s)."""
        self._next: int | None = None
        """The first tick not acknowledged, as last read (None: read it)."""
        self._last_beat = -math.inf

    # -- the schedule of ticks -------------------------------------------------------------------

    def batch_no(self, tick: int) -> int:
        """The batch number (0 = the batch at start_s) that runs at the time of `tick`."""
        return tick * self.per_tick

    def tick_time_s(self, tick: int) -> float:
        # the embedded loop's arithmetic: start_s + k * batch_s with k the batch number
        return self.start_s + self.batch_no(tick) * self.batch_s

    def next_tick(self) -> int:
        """The first tick not acknowledged."""
        acked = self.store.acked_tick(PROCESS)
        return 0 if acked is None else acked + 1

    def done(self) -> bool:
        """Every tick of the run is acknowledged."""
        return self.next_tick() >= self.ticks

    def is_due(self, tick: int) -> bool:
        """Has the dispatcher committed the batch at the time of `tick`? (Live: has its stored
        clock reached the tick's time?)"""
        if tick >= self.ticks:
            return False
        if self.live:
            clock_s = self.store.get_clock()
            return clock_s is not None and clock_s >= self.tick_time_s(tick)
        committed = self.store.acked_tick(DISPATCHER)
        return committed is not None and committed >= self.batch_no(tick)

    # -- one step --------------------------------------------------------------------------------

    def run_once(self) -> bool:
        """Heartbeat (if a third of its TTL passed); then the next tick if due. True if it ran.

        An idle poll costs one read (the dispatcher's ack): our own ack is remembered, and read
        again from the store only when a tick looks due (another worker may have done it).
        """
        now = time.monotonic()
        if now - self._last_beat >= self.heartbeat_ttl_s / 3.0:
            self.store.heartbeat(PROCESS, ttl_s=self.heartbeat_ttl_s)  # checks the run too
            self.store.check_run()  # the idle poll's reads alone would not see a lost run
            self._last_beat = now
        if self._next is None or self.is_due(self._next):
            self._next = self.next_tick()
        tick = self._next
        if not self.is_due(tick):
            return False
        if self.live:
            tick = self._latest_due(tick)
        report = self.run_tick(tick)
        self._next = tick + 1
        if self.on_tick is not None:
            self.on_tick(report)
        return True

    def _latest_due(self, tick: int) -> int:
        """Live: the last tick whose time the stored clock reached (`tick` is due)."""
        clock_s = self.store.get_clock()
        assert clock_s is not None  # `tick` is due
        last = min(
            self.ticks - 1, tick + int((clock_s - self.tick_time_s(tick)) // self.interval_s)
        )
        while last > tick and self.tick_time_s(last) > clock_s:
            last -= 1
        if last > tick:
            log.info(
                "live clock at %s s: ticks %d-%d skipped, running tick %d",
                clock_s,
                tick,
                last - 1,
                last,
            )
        return last

    def snapshot(self, tick: int) -> FleetSnapshot:
        now_s = self.tick_time_s(tick)
        return snapshot_from_store(
            self.store,
            now_s=now_s,
            previous_tick_s=now_s - self.interval_s if tick == 0 else self.tick_time_s(tick - 1),
            interval_s=self.interval_s,
            timing=self.timing,
        )

    def run_tick(self, tick: int) -> TickReport:
        """Snapshot, algorithm, push the orders, ack: one tick, whether or not it is due."""
        t0 = time.perf_counter()
        snapshot = self.snapshot(tick)
        t1 = time.perf_counter()
        started = step_started()
        fault_point("worker.tick.snapshot", tick)
        rng = derive_rng(self.seed, "repositioning", tick)
        orders, counts = call_counted(
            self.algorithm,
            snapshot,
            self.forecast,  # type: ignore[arg-type]
            self.context,
            rng,
        )
        step_s = step_seconds(started)
        fault_point("worker.tick.planned", tick)
        # the orders, their solver counts and our ack: one write
        self.store.push_orders(tick, orders, solver=counts, ack=PROCESS)
        fault_point("worker.tick.pushed", tick)
        return TickReport(tick, snapshot.now_s, tuple(orders), len(snapshot.idle), step_s, t1 - t0)

    # -- the production loop ---------------------------------------------------------------------

    def run_forever(
        self,
        poll_s: float = 0.005,
        *,
        stop: threading.Event | None = None,
        exit_when_done: bool = False,
        retry_s: float = 1.0,
    ) -> None:
        """Poll the store every `poll_s` until `stop` is set (or every tick is done).

        A thread keeps the heartbeat fresh while a long tick (the sampling algorithm) runs. A
        failing store (`BackendError`) is logged and retried after `retry_s`; any other error
        ends the loop (a bug or bad data: the ack stays where it was, a restart redoes the tick).
        """
        stop = stop or threading.Event()
        halt = threading.Event()
        beater = threading.Thread(target=self._beat, args=(halt,), name="heartbeat", daemon=True)
        beater.start()
        try:
            while not stop.is_set():
                try:
                    if self.run_once():
                        continue  # the next tick may be due at once (a restarted worker)
                except BackendError as exc:  # Redis restarting or unreachable: try again
                    log.warning("store failed, retrying in %.1f s: %s", retry_s, exc)
                    stop.wait(retry_s)
                    self._last_beat = -math.inf  # reconnecting: check the run at once
                    continue
                if exit_when_done and self.done():
                    return
                stop.wait(poll_s)
        finally:
            halt.set()
            beater.join(timeout=self.heartbeat_ttl_s)

    def _beat(self, halt: threading.Event) -> None:
        while not halt.wait(self.heartbeat_ttl_s / 3.0):
            try:
                self.store.heartbeat(PROCESS, ttl_s=self.heartbeat_ttl_s)
            except Exception as exc:  # the main loop reports the store's failure; keep beating
                log.warning("heartbeat failed: %s", exc)
