"""The batch clock: batches on the embedded loop's grid, and the repositioning ticks between them.

Batches run at start_s + k * 60 s for k = 0 .. ceil((end_s - start_s) / 60) (the last collects
the requests up to end_s); tick j is at batch k = 15 j while its time is before end_s. Per batch:

  batch k   vehicles, pending requests (time <= t) and the requests the vehicles hold, from the
            store -> `assign_batch` -> `commit_batch(k)`: schedules, status changes, the clock
            at t, the ack `("dispatcher", k)` (the worker's signal) and the batch's answer in
            one atomic write
  tick j    wait for `ack_tick("repositioner", j)` (`wait_for_ack`, with a timeout) -> the
            orders of tick j from the stream -> `commit_tick(j)`: vehicles still idle start
            repositioning, the tick's answer and the orders cursor in one atomic write

No answer lives only in memory (`dispatcher.service.answers`): the answer of a step at `now_s`
is put together from the stored answers of the batches and ticks in its span `(from_s, now_s]`,
`from_s` being the previous step's `now_s` (the span is stored with the step's last batch, or
by `finish_step`). So a step retried after a crash anywhere, of this process or a restarted one,
runs what is left of its span (a batch, a tick whose ack timed out) and answers as the first
attempt would have. A restarted dispatcher resumes from the store: every batch at or before the
stored clock is committed, and a tick is done once its answer is stored.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Literal

from dispatcher.service import answers as codec
from dispatcher.service.answer_book import AnswerBook, ClockAnswer, finish
from dispatcher.service.answers import BatchAnswer, StepAnswer, TickAnswer
from dispatcher.service.batch_writes import batch_writes
from dispatcher.service.counters import Counters
from dispatcher.service.errors import AckTimeout, BadInput, Conflict
from dispatcher.service.health import BatchHealth
from dispatcher.service.live_batch import run_live_batch, skip_batch
from dispatcher.service.order_writes import order_writes
from dispatcher.types import AssignmentConfig, BatchInput, BatchResult
from services.domain import Request
from services.faults import fault_point
from services.ids import RequestId, VehicleId
from services.schedules import timing_for
from services.state.protocol import BackendError, FleetStore, RunLost, StaleWrite
from services.state.records import OrderRecord, RequestRecord, RequestStatus, VehicleRecord
from services.step_clock import step_seconds, step_started

if TYPE_CHECKING:
    from services.scenario import Scenario

log = logging.getLogger(__name__)

PROCESS = "dispatcher"
"""Our name in `ack_tick`: `ack_tick("dispatcher", k)` says batch k is committed."""
REPOSITIONER = "repositioner"
STALE_RETRIES = 3
"""Plans made again when a vehicle changed between our read and our write (another writer)."""
ACK_POLL_S = 0.002
RUN_CHECK_S = 0.5
"""While waiting for the worker: how often the run's identity is checked (`_poll_ack`)."""
ClockMode = Literal["replay", "live"]
AssignFn = Callable[..., BatchResult]
"""`assign(inp, *, timing, params, config) -> BatchResult`, as `dispatcher.batch.assign_batch`."""
WaitForAck = Callable[[int, float], bool]
"""`(tick, timeout_s) -> acknowledged?`: blocks until the repositioner acked `tick` or time ran."""


class Lockstep:
    """Runs the batches and ticks of one run; the caller serialises the calls (one lock)."""

    def __init__(
        self,
        store: FleetStore,
        scenario: Scenario,
        *,
        assignment_config: AssignmentConfig,
        assign: AssignFn,
        start_s: float,
        end_s: float,
        repositioning: bool,
        repositioning_interval_s: float,
        ack_timeout_s: float,
        wait_for_ack: WaitForAck | None,
        counters: Counters,
    ) -> None:
        params = scenario.params
        batch_s = params.batch_interval_s
        ratio = repositioning_interval_s / batch_s
        if repositioning_interval_s <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"repositioning_interval_s={repositioning_interval_s!r}: must be a positive "
                f"multiple of the batch interval ({batch_s} s)"
            )
        if not ack_timeout_s > 0:
            raise ValueError(f"ack_timeout_s={ack_timeout_s!r}: must be positive")
        self.store, self.params, self.network = store, params, scenario.network
        self.config, self.assign, self.counters = assignment_config, assign, counters
        self.start_s, self.end_s, self.batch_s = start_s, end_s, batch_s
        self.repositioning, self.per_tick = repositioning, round(ratio)
        self.ack_timeout_s = float(ack_timeout_s)
        self.wait_for_ack = wait_for_ack or self._poll_ack
        self.last_k = math.ceil((end_s - start_s) / batch_s)
        self.timing = timing_for(self.network, params)
        self.clock_s = store.get_clock()
        """The stored clock (None before the first batch): every batch at or before it ran."""
        self.last_batch = None if self.clock_s is None else self.batch_at(self.clock_s)
        self._acked = store.acked_tick(PROCESS)
        """Our last ack as stored (we are its only writer)."""
        self._ticks_done: set[int] = set()
        self._last_step: tuple[float, float] | None = store.last_step()
        """(from_s, now_s) of the last step answered, as stored."""
        self.answers = AnswerBook(store, self.tick_of)

    # -- the grid --------------------------------------------------------------------------------

    def batch_time(self, k: int) -> float:
        return self.start_s + k * self.batch_s  # the embedded loop's arithmetic, bit for bit

    def is_tick(self, k: int) -> bool:
        return self.repositioning and k % self.per_tick == 0 and self.batch_time(k) < self.end_s

    def tick_of(self, k: int) -> int | None:
        """The tick at batch k, None if k is not a tick."""
        return k // self.per_tick if self.is_tick(k) else None

    def batch_at(self, t: float) -> int | None:
        """The last batch at or before `t`, None if `t` is before the first."""
        if t < self.start_s:
            return None
        k = min(self.last_k, int((t - self.start_s) // self.batch_s))
        while k < self.last_k and self.batch_time(k + 1) <= t:
            k += 1
        while k >= 0 and self.batch_time(k) > t:
            k -= 1
        return k if k >= 0 else None

    def due(self, now_s: float) -> range:
        upto = self.batch_at(now_s)
        first = 0 if self.last_batch is None else self.last_batch + 1
        return range(first, -1 if upto is None else upto + 1)

    # -- replay and live steps -------------------------------------------------------------------

    def advance(self, now_s: float, *, fleet: Sequence[VehicleRecord] | None = None) -> ClockAnswer:
        """Run what is left of the step's span up to `now_s`; the step's answer. `fleet` (every
        vehicle as stored, in id order) is what the first batch plans on, instead of reading it
        again."""
        self.check_forward(now_s)
        from_s = self._step_from(now_s)
        span = self._span(from_s, now_s)
        self._finish_last_batch()
        due = self.due(now_s)
        for k in due:
            last = k == due[-1]
            self._run_batch(k, fleet, span=(from_s, now_s) if last else None, step_s=now_s)
            fleet = None  # the batch changed it: the next one reads it again
            if self.is_tick(k):
                self._run_tick(k)
        for k in span:  # a tick whose ack timed out, or a restart's (after the batches ran)
            if self.is_tick(k):
                self._run_tick(k)
        answer = self.answers.compose(span, now_s)
        if self._last_step != (from_s, now_s):
            self.store.finish_step(now_s, from_s)
            self._stepped(from_s, now_s)
        fault_point("dispatcher.step.answer", self.last_batch)
        return answer

    def _step_from(self, now_s: float) -> float:
        """The start of the span of the step at `now_s`: the previous step's `now_s` (a retried
        step: the span it had), -inf before the first."""
        last = self._last_step
        if last is None:
            return -math.inf
        from_s, marked_s = last
        return from_s if now_s == marked_s else marked_s

    def _span(self, from_s: float, now_s: float) -> range:
        """The batches with time in (from_s, now_s]."""
        lo = self.batch_at(from_s)
        hi = self.batch_at(now_s)
        return range(0 if lo is None else lo + 1, -1 if hi is None else hi + 1)

    def _stepped(self, from_s: float, now_s: float) -> None:
        self._last_step = (from_s, now_s)
        if self.clock_s is None or now_s > self.clock_s:
            self.clock_s = now_s
        first = self._span(from_s, now_s).start
        self.answers.forget_before(first, first // self.per_tick)

    def stored_answer(self, k: int) -> ClockAnswer | None:
        """The answer of a step of batch `k` alone (its batch and tick), None if `k` is not
        committed or its tick not applied: what a resuming client replays."""
        if not 0 <= k <= self.last_k:
            return None
        return self.answers.one(k, self.batch_time(k))

    def answered(self, now_s: float) -> bool:
        """Is `now_s` the step last answered (its batches ran, its answer is stored)?"""
        return self._last_step is not None and self._last_step[1] == now_s

    def check_forward(self, now_s: float) -> None:
        """`BadInput` if `now_s` is behind the clock (it only goes on)."""
        current = self.start_s if self.clock_s is None else self.clock_s
        if now_s < current:
            raise BadInput(f"now_s={now_s!r}: before the clock {current!r} (it only goes on)")

    def run_live(
        self,
        now_s: float,
        *,
        offline: Collection[VehicleId] = (),
        health: BatchHealth | None = None,
    ) -> ClockAnswer:
        """The batches due by `now_s` (`dispatcher.service.live_batch`), then whatever orders the
        worker pushed (no waiting). A batch that raises is logged once, recorded in `health`,
        committed empty (its requests wait for the next batch) and the next one runs."""
        acc = StepAnswer()
        for k in self.due(now_s):
            try:
                done = run_live_batch(self, k, offline=offline)
            except (BackendError, RunLost):
                raise  # the store, not the batch: the live loop retries it (docs/SERVICES.md)
            except Exception as exc:  # isolated: one failed batch must not stop the next
                reason = (health or BatchHealth()).batch_failed(k, self.batch_time(k), exc)
                log.error("live %s; its requests go to the next batch", reason, exc_info=exc)
                self.counters.batch_failed()
                skip_batch(self, k)
                continue
            if done is not None:
                acc.add_batch(done.answer)
        for batch in self.store.read_orders():
            applied = self._apply_orders(batch.orders, now_s)
            acc.orders.extend(applied)
            self.counters.orders_applied(len(applied))
            self.store.ack_orders(batch.stream_id)
        return finish(acc, now_s)

    def skip_to(self, t: float) -> None:
        """Live mode: the batches before `t` are not run (a clock that starts at `t`)."""
        j = self.batch_at(t)
        if j is not None and self.batch_time(j) >= t:
            j = j - 1 if j > 0 else None
        if j is not None and (self.last_batch is None or j > self.last_batch):
            self.last_batch = j

    def set_clock(self, t: float) -> None:
        if self.clock_s is None or t > self.clock_s:
            self.store.set_clock(t)
            self.clock_s = t

    # -- one batch -------------------------------------------------------------------------------

    def _run_batch(
        self,
        k: int,
        fleet: Sequence[VehicleRecord] | None = None,
        *,
        span: tuple[float, float] | None = None,
        step_s: float | None = None,
    ) -> None:
        """Plan and commit batch k with its answer; `span` (the step's, for its last batch)
        and the clock at `step_s` go in the same write."""
        t = self.batch_time(k)
        for attempt in range(STALE_RETRIES):
            # a given fleet is current unless the commit finds a vehicle written meanwhile
            records = list(fleet) if attempt == 0 and fleet is not None else self.store.vehicles()
            pending = self.store.requests(RequestStatus.PENDING)
            new = [r.request for r in pending if r.request.time_s <= t]
            held = self._held_requests(records)
            table: dict[RequestId, Request] = {rid: r.request for rid, r in held.items()}
            table.update((r.id, r) for r in new)
            plans = [r.plan.at(t) for r in records]  # vehicles at rest: free at t
            inp = BatchInput(now_s=t, vehicles=plans, new_requests=new, requests=table)
            started = step_started()
            result = self.assign(inp, timing=self.timing, params=self.params, config=self.config)
            duration_s = step_seconds(started)
            writes = batch_writes(k, t, records, new, held, table, result, self.timing)
            to_s = t if span is None or step_s is None else max(t, step_s)
            clock_s = to_s if self.clock_s is None or to_s > self.clock_s else None
            ack = (PROCESS, k) if self._acked is None or self._acked < k else None
            answer = BatchAnswer(replace(writes.decisions, duration_s=duration_s), writes.schedules)
            fault_point("dispatcher.batch.planned", k)
            try:
                # the batch, its answer, the clock and our ack: one atomic write (the signal)
                committed = self.store.commit_batch(
                    k,
                    vehicles=writes.vehicles,
                    requests=writes.updates,
                    clock_s=clock_s,
                    ack=ack,
                    answer=codec.encode_batch(answer),
                    span=span,
                )
            except StaleWrite as exc:
                log.info("batch %d: %s; planning it again", k, exc)
                continue
            break
        else:
            raise Conflict(f"batch {k} at {t} s: vehicles kept changing while it was planned")
        fault_point("dispatcher.batch.committed", k)
        if clock_s is not None:
            self.clock_s = clock_s
        if ack is not None:
            self._acked = k
        if span is not None:
            self._stepped(*span)
        if committed:
            d = writes.decisions
            self.answers.batches[k] = answer
            self.counters.batch_done(duration_s, assigned=len(d.assigned), rejected=len(d.rejected))
        else:
            log.warning("batch %d was committed before (a restart?): its stored answer counts", k)
        self.last_batch = k
        self._signal(k)

    def _held_requests(self, records: Sequence[VehicleRecord]) -> dict[RequestId, RequestRecord]:
        """Every request a vehicle holds (on board or in its schedule), by id (one read)."""
        ids: set[RequestId] = set()
        for r in records:
            ids.update(r.plan.onboard)
            ids.update(s.request_id for s in r.plan.schedule)
        held = sorted(ids)
        return dict(zip(held, self.store.get_requests(held), strict=True)) if held else {}

    def _signal(self, k: int) -> None:
        """Batch k is committed: the clock at its time and our ack (both idempotent)."""
        self.set_clock(self.batch_time(k))
        if self._acked is None or self._acked < k:
            self.store.ack_tick(PROCESS, k)
            self._acked = k

    # -- ticks -----------------------------------------------------------------------------------

    def _finish_last_batch(self) -> None:
        """After a timed-out tick or a restart: signal the last batch again, finish its tick
        (before a later batch changes the fleet)."""
        k = self.last_batch
        if k is not None:
            self._signal(k)
            if self.is_tick(k):
                self._run_tick(k)

    def _tick_done(self, tick: int) -> bool:
        return tick in self._ticks_done or self.answers.tick(tick) is not None

    def _run_tick(self, k: int) -> None:
        tick, t = k // self.per_tick, self.batch_time(k)
        if self._tick_done(tick):
            return
        t0 = time.perf_counter()
        fault_point("dispatcher.tick.waiting", tick)
        if not self.wait_for_ack(tick, self.ack_timeout_s):
            alive = self.store.alive(REPOSITIONER)
            raise AckTimeout(
                f"tick {tick} at {t} s: the repositioner did not acknowledge it within "
                f"{self.ack_timeout_s} s ("
                + ("its heartbeat is fresh" if alive else "no heartbeat: is it running?")
                + f"); the batch at {t} s is committed, POST /clock again to wait again",
                tick=tick,
            )
        waited_s = time.perf_counter() - t0
        batches = [b for b in self.store.read_orders() if b.tick <= tick]
        pushed = next((b for b in batches if b.tick == tick), None)
        orders = () if pushed is None else pushed.orders
        worker_counts = {} if pushed is None else dict(pushed.solver)
        cursor = batches[-1].stream_id if batches else None
        for _ in range(STALE_RETRIES):
            writes, applied = self._order_writes(orders, t)
            answer = TickAnswer(tuple(applied), waited_s, worker_counts)
            try:
                # the vehicles sent, the tick's answer and the orders cursor: one atomic write
                committed = self.store.commit_tick(
                    tick, vehicles=writes, answer=codec.encode_tick(answer), cursor=cursor
                )
            except StaleWrite as exc:
                log.info("tick %d: %s; applying its orders again", tick, exc)
                continue
            break
        else:
            raise Conflict(f"tick {tick}: vehicles kept changing while its orders were applied")
        fault_point("dispatcher.tick.committed", tick)
        self._ticks_done.add(tick)
        if committed:  # else another dispatcher's answer is stored: `compose` reads it
            self.answers.ticks[tick] = answer
            self.counters.orders_applied(len(applied))

    def _poll_ack(self, tick: int, timeout_s: float) -> bool:
        """Whether the worker acknowledged `tick` within `timeout_s`; `RunLost` as soon as a
        check (every `RUN_CHECK_S`) finds the store lost the run: no ack can come then."""
        deadline = time.monotonic() + timeout_s
        check_at = time.monotonic() + RUN_CHECK_S
        while True:
            acked = self.store.acked_tick(REPOSITIONER)
            if acked is not None and acked >= tick:
                return True
            now = time.monotonic()
            if now >= check_at:
                self.store.check_run()
                check_at = now + RUN_CHECK_S
            if now >= deadline:
                return False
            time.sleep(ACK_POLL_S)

    def _apply_orders(self, orders: Sequence[OrderRecord], now_s: float) -> list[OrderRecord]:
        """Send the vehicles still idle, as `World.start_repositioning` (live mode: no tick
        answer to store); the orders applied."""
        if not orders:
            return []
        for _ in range(STALE_RETRIES):
            writes, applied = self._order_writes(orders, now_s)
            try:
                self.store.commit_updates(vehicles=writes)
            except StaleWrite as exc:
                log.info("repositioning orders: %s; applying them again", exc)
                continue
            return applied
        raise Conflict("repositioning orders: vehicles kept changing while they were applied")

    def _order_writes(
        self, orders: Sequence[OrderRecord], now_s: float
    ) -> tuple[list[VehicleRecord], list[OrderRecord]]:
        """`order_writes` of the vehicles as the store holds them now."""
        if not orders:
            return [], []
        return order_writes(
            self.store.vehicles(), orders, now_s,
            node_count=self.network.node_count, timing=self.timing,
        )  # fmt: skip
