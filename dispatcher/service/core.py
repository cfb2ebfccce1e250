"""`DispatcherCore`: the dispatcher service over a `FleetStore`, without web or Redis code.

Glue: it validates, calls the algorithms, writes through the store's atomic commits and answers
with domain records (dense node ids; `dispatcher.api` converts to and from the wire). The batch
clock and the repositioning ticks are `dispatcher.service.lockstep`; the vehicle reports are
`dispatcher.service.vehicle_events`, and the vehicle calls `dispatcher.service.vehicle_calls`
(the base class); new requests are `dispatcher.service.intake`. Every method
is safe to call from several threads: the writes that read first (events, cancellations,
batches) take one lock; `add_requests` needs none (the store's `add_requests` is atomic and
idempotent on the client request id).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from dispatcher.service.counters import Counters
from dispatcher.service.errors import BadInput, Busy, Conflict, DispatcherError, NotFound
from dispatcher.service.events import Announcer, BatchListener
from dispatcher.service.health import BatchHealth, HealthState
from dispatcher.service.intake import Intake, NewRequest, Outcome, finite_s
from dispatcher.service.live_clock import LiveClock
from dispatcher.service.lockstep import (
    STALE_RETRIES,
    AssignFn,
    ClockAnswer,
    ClockMode,
    Lockstep,
    WaitForAck,
)
from dispatcher.service.vehicle_calls import VehicleCalls
from dispatcher.service.vehicle_events import VehicleEvent
from dispatcher.types import AssignmentConfig
from services.ids import NodeId, RequestId, VehicleId
from services.state.protocol import FleetStore, StaleWrite, UnknownRequest
from services.state.records import RequestRecord, RequestStatus, StatusUpdate, VehicleRecord

if TYPE_CHECKING:
    from services.scenario import Scenario


@dataclass(frozen=True, slots=True)
class ClockState:
    now_s: float
    mode: ClockMode
    batch_no: int | None
    """The last batch committed (k of start_s + k * 60 s), None before the first."""
    last_batch_s: float | None
    start_s: float = 0.0
    """The run's slice: [start_s, end_s)."""
    end_s: float = 0.0
    repositioning_interval_s: float = 900.0


@dataclass(frozen=True, slots=True)
class Cancelled:
    request: RequestRecord
    vehicle: VehicleRecord | None
    """The vehicle whose schedule lost the request's stops (None if it had none)."""


_NOT_CANCELLABLE = {
    RequestStatus.REJECTED: "no vehicle took it, there is nothing to cancel",
    RequestStatus.PICKED_UP: "the rider is on board",
    RequestStatus.DELIVERED: "the trip is over",
    RequestStatus.NO_SHOW: "it lapsed unconfirmed at its latest pick-up time",
}
"""Why a request of each final or on-board status cannot be cancelled (`cancel_request`)."""


class DispatcherCore(VehicleCalls):
    """The dispatcher of one run (scenario slice [start_s, end_s), one store)."""

    def __init__(
        self,
        store: FleetStore,
        scenario: Scenario,
        *,
        assignment_config: AssignmentConfig,
        start_s: float,
        end_s: float,
        clock_mode: ClockMode = "replay",
        repositioning: bool = True,
        repositioning_interval_s: float = 900.0,
        ack_timeout_s: float = 120.0,
        wait_for_ack: WaitForAck | None = None,
        assign: AssignFn | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        speed: float = 1.0,
        live_start_s: float | None = None,
        offline_after_s: float | None = None,
    ) -> None:
        """`repositioning=False`: no ticks (nobody to wait for). `wait_for_ack(tick, timeout_s)`
        defaults to polling `store.acked_tick("repositioner")`; `assign` to `assign_batch`.

        Live mode: `monotonic` is the wall clock, `speed` the clock's seconds per wall second,
        `live_start_s` where the clock starts (default `start_s`; a restart goes on from the
        stored clock if that is later; batches before it do not run), `offline_after_s` how
        long a vehicle may go without a report before it gets no new requests (None: never)."""
        if not (math.isfinite(start_s) and math.isfinite(end_s) and end_s > start_s):
            raise ValueError(f"end_s={end_s!r} must be after start_s={start_s!r}")
        if clock_mode not in ("replay", "live"):
            raise ValueError(f"clock_mode={clock_mode!r}: choose 'replay' or 'live'")
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed={speed!r}: must be a positive number")
        if offline_after_s is not None and not offline_after_s > 0:
            raise ValueError(f"offline_after_s={offline_after_s!r}: must be positive")
        if assign is None:
            from dispatcher.batch import assign_batch  # imported here: it pulls in the solver

            assign = assign_batch
        self.store, self.scenario, self.params = store, scenario, scenario.params
        self.network = scenario.network
        self.start_s, self.end_s = float(start_s), float(end_s)
        self.repositioning_interval_s = float(repositioning_interval_s)
        self.clock_mode: ClockMode = clock_mode
        self.counters = Counters()
        self.lockstep = Lockstep(
            store,
            scenario,
            assignment_config=assignment_config,
            assign=assign,
            start_s=self.start_s,
            end_s=self.end_s,
            repositioning=repositioning,
            repositioning_interval_s=repositioning_interval_s,
            ack_timeout_s=ack_timeout_s,
            wait_for_ack=wait_for_ack,
            counters=self.counters,
        )
        self.intake = Intake(
            store,
            self.network,
            self.params,
            start_s=self.start_s,
            end_s=self.end_s,
            now_s=self.now_s,
            clock_s=lambda: self.lockstep.clock_s,
            counters=self.counters,
        )
        self._lock = threading.RLock()
        """Held by the writes that read first; `POST /clock` lets go of it while it waits for
        the repositioner (`_wait_unlocked`), so nothing else ever waits for the worker."""
        self._step_lock = threading.Lock()
        """One `POST /clock` at a time (a second one waits for the first, up to the ack timeout)."""
        self.lockstep.wait_for_ack = self._wait_unlocked(self.lockstep.wait_for_ack)
        self.health = BatchHealth()
        self._announcer = Announcer()
        clock = self.lockstep.clock_s
        base = self.start_s if live_start_s is None else float(live_start_s)
        self.live = LiveClock(
            base_s=base if clock is None else max(base, clock),
            speed=float(speed),
            monotonic=monotonic,
            offline_after_s=offline_after_s if clock_mode == "live" else None,
        )
        if clock_mode == "live":
            self.lockstep.skip_to(self.live.base_s)
            # a restarted dispatcher counts every stored vehicle as just heard from
            self.live.heard_from((v.id for v in store.vehicles()), self.live.base_s)

    # -- clock -----------------------------------------------------------------------------------

    def now_s(self) -> float:
        """Replay: the last `advance_clock` time (start_s before). Live: start_s + wall time."""
        if self.clock_mode == "live":
            return self.live.now_s()
        clock = self.lockstep.clock_s
        return self.start_s if clock is None else clock

    def clock(self) -> ClockState:
        self.store.check_run()  # not the clock of a run the store lost (`RunLost`)
        k = self.lockstep.last_batch
        last_s = None if k is None else self.lockstep.batch_time(k)
        return ClockState(
            self.now_s(),
            self.clock_mode,
            k,
            last_s,
            start_s=self.start_s,
            end_s=self.end_s,
            repositioning_interval_s=self.repositioning_interval_s,
        )

    def advance_clock(
        self,
        now_s: float,
        *,
        reports: Sequence[tuple[VehicleId, Sequence[VehicleEvent]]] | None = None,
    ) -> ClockAnswer:
        """Replay mode: run every batch (and tick) due up to `now_s`: the `POST /clock` answer.

        `reports` (as `apply_events` takes them) are applied first, in their own atomic write;
        the batch then plans on the fleet that write left (when it read the whole fleet: more
        than one vehicle reported), not reading it again (its commit checks the revision of
        every vehicle it writes). A repeat of the last call answered gets its answer again, and
        its reports are not applied again (they were when it ran; a report since stands).
        `AckTimeout` if the repositioner does not acknowledge a tick in time: the next call waits
        again and answers for both calls.
        """
        return self.step(now_s, reports=reports)[0]

    def step(
        self,
        now_s: float,
        *,
        reports: Sequence[tuple[VehicleId, Sequence[VehicleEvent]]] | None = None,
        requests: Sequence[NewRequest] = (),
    ) -> tuple[ClockAnswer, list[Outcome]]:
        """`advance_clock`, storing the step's new `requests` after the reports and before the
        batches; with each request's outcome (as `add_requests` gives them).

        Nothing is stored if the call is refused: live mode, `now_s` behind the clock, a
        malformed or refused report (those are checked or applied first).
        """
        if self.clock_mode == "live":
            raise Conflict("now_s: the dispatcher runs in live mode; its clock is the wall clock")
        now = finite_s("now_s", now_s)
        self.lockstep.check_forward(now)
        last_s = self.lockstep.batch_time(self.lockstep.last_k)
        if now > last_s:
            raise BadInput(
                f"now_s={now!r}: after the run's last batch at {last_s!r} s (slice "
                f"[{self.start_s!r}, {self.end_s!r}))"
            )
        if reports is not None:
            self._check_reports(reports, self._labels(reports))
        if not self._step_lock.acquire(timeout=self.lockstep.ack_timeout_s):
            raise Busy("now_s: another POST /clock is still running; retry", retry_after_s=1.0)
        try:
            with self._lock:
                # a repeat of the step last answered: its reports were applied when it ran, and
                # applying them again would take back what was reported since (a position)
                again = self.lockstep.answered(now)
                fleet = None
                if reports is not None and not again:
                    fleet = self._apply_events_locked(reports)[1]
                outcomes = self.intake.add(requests) if requests else []
                answer = self.lockstep.advance(now, fleet=fleet)
        finally:
            self._step_lock.release()
        self._announcer.announce(answer, self.lockstep.last_batch)
        return answer, outcomes

    def _wait_unlocked(self, wait: WaitForAck) -> WaitForAck:
        """`wait` with the core's lock let go meanwhile (`step` holds it exactly once): reads,
        new requests, cancellations and events go on while `POST /clock` waits for the worker;
        they take effect in the next batch."""

        def unlocked(tick: int, timeout_s: float) -> bool:
            self._lock.release()
            try:
                return wait(tick, timeout_s)
            finally:
                self._lock.acquire()

        return unlocked

    def stored_answers(self, first: int, last: int) -> list[ClockAnswer]:
        """The stored answers of batches `first`..`last`, each as the answer of a step of its
        own (its batch and tick), up to the first not committed or whose tick is not applied:
        what `ridepool replay --resume` replays its world with. Replay mode only: a live
        dispatcher stores no step answers (`Conflict`, as `step` in live mode)."""
        if self.clock_mode == "live":
            raise Conflict(
                "first_batch: the dispatcher runs in live mode; it stores no step answers "
                "(GET /requests/{id} and GET /vehicles/{id} give the state)"
            )
        with self._lock:
            out = []
            for k in range(max(0, first), last + 1):
                answer = self.lockstep.stored_answer(k)
                if answer is None:
                    break
                out.append(answer)
            return out

    def run_live(self) -> ClockAnswer:
        """Live mode: the batches due by the clock, then any orders the worker pushed."""
        with self._lock:
            now = self.now_s()
            offline = self.live.offline(now)
            answer = self.lockstep.run_live(now, offline=offline, health=self.health)
        self.health.loop_failed(None)
        self._announcer.announce(answer, self.lockstep.last_batch)
        return answer

    def seconds_to_next_batch(self) -> float | None:
        """Live mode: wall seconds until the next batch is due, None after the last one."""
        last = self.lockstep.last_batch
        k = 0 if last is None else last + 1
        if k > self.lockstep.last_k:
            return None
        return max(0.0, self.live.wall_s(self.lockstep.batch_time(k) - self.now_s()))

    def health_state(self) -> HealthState:
        return self.health.state(self.lockstep.last_batch)

    # -- batch listeners ---------------------------------------------------------------------------

    def add_batch_listener(self, fn: BatchListener) -> None:
        """`fn(BatchEvent)` after each committed batch and each applied set of orders, in the
        batch's thread (`dispatcher.service.events`); it must not block, its errors are logged."""
        self._announcer.add(fn)

    # -- requests --------------------------------------------------------------------------------

    def add_request(
        self,
        *,
        origin: NodeId,
        destination: NodeId,
        time_s: float | None = None,
        client_request_id: str | None = None,
        owner: str | None = None,
        operator: bool = False,
    ) -> tuple[RequestRecord, bool]:
        """A new pending request, `(record, True)`; for a known client id, the stored one and
        False (`Conflict` if the repeat names another origin, destination or time)."""
        item = NewRequest(origin, destination, time_s, client_request_id, owner, operator)
        (outcome,) = self.add_requests([item])
        if isinstance(outcome, DispatcherError):
            raise outcome
        return outcome

    def add_requests(self, items: Sequence[NewRequest]) -> list[Outcome]:
        """Many requests, each answered as `add_request` would (a refused one by its error),
        in two store round trips (`dispatcher.service.intake`)."""
        return self.intake.add(items)

    def get_request(self, request_id: RequestId) -> RequestRecord:
        try:
            return self.store.get_request(request_id)
        except UnknownRequest:
            raise NotFound(f"request_id={request_id}: unknown request") from None

    def cancel_request(self, request_id: RequestId) -> Cancelled:
        """Cancel before pick-up; the request's stops leave its vehicle's schedule atomically."""
        with self._lock:
            for _ in range(STALE_RETRIES):
                record = self.get_request(request_id)
                if record.status is RequestStatus.CANCELLED:
                    return Cancelled(record, None)  # a retried cancel
                if record.status not in (RequestStatus.PENDING, RequestStatus.ASSIGNED):
                    raise Conflict(
                        f"request_id={request_id}: status={record.status.value!r}; "
                        + _NOT_CANCELLABLE.get(record.status, "it is over")
                        + "; a request can be cancelled while pending or assigned"
                    )
                vehicle = None
                if record.status is RequestStatus.ASSIGNED and record.vehicle_id is not None:
                    v = self.store.get_vehicle(record.vehicle_id)
                    kept = tuple(s for s in v.plan.schedule if s.request_id != request_id)
                    vehicle = replace(v, plan=replace(v.plan, schedule=kept))
                update = StatusUpdate(request_id, RequestStatus.CANCELLED, self.now_s())
                vehicles = [] if vehicle is None else [vehicle]
                try:
                    self.store.commit_updates(vehicles=vehicles, requests=[update])
                except StaleWrite:
                    continue
                self.counters.request_entered(RequestStatus.CANCELLED)
                stored = None if vehicle is None else self.store.get_vehicle(vehicle.id)
                return Cancelled(self.store.get_request(request_id), stored)
            raise Conflict(f"request_id={request_id}: its vehicle kept changing; cancel again")
