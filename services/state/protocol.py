"""The `FleetStore` protocol: the fleet state the dispatcher, repositioner and replay client share.

Two implementations keep the same contract (`tests/test_store_contract.py`):
`services.state.memory.MemoryFleetStore` (one process, dicts) and
`services.state.redis_store.RedisFleetStore` (several processes, one Redis server).

Rules every implementation keeps:
- Every write is all or nothing; a reader never sees half of one.
- Iteration is in id order (requests, vehicles) or append order (orders), never set order.
- Retries are safe: `add_request` (and `add_requests`) is idempotent on the client request id,
  `commit_batch` on the batch number, `push_orders` on the tick; `set_clock`, `ack_tick` and
  `ack_orders` accept the value they already hold (so do `commit_batch`'s `clock_s` and `ack`);
  a status update the request has already made is a no-op.
- Vehicles are written by compare-and-set: a `VehicleRecord` carries the `revision` it was read
  at (0 for a new vehicle) and the store refuses it (`StaleWrite`) if the vehicle was written
  since, so a batch planned on an old fleet state cannot overwrite a pick-up reported meanwhile.
  The store sets `revision` (stored revision + 1) on every write.

Exceptions (messages name the field and the value):

    StoreError
     +-- UnknownRequest      (also a KeyError)    no request with that id
     +-- UnknownVehicle      (also a KeyError)    no vehicle with that id
     +-- DuplicateRequest    (also a ValueError)  request id already stored (other client id)
     +-- IllegalTransition   (also a ValueError)  e.g. picked_up -> cancelled
     +-- StaleWrite          (also a ValueError)  vehicle revision is not the stored one
     +-- ClockError          (also a ValueError)  clock or tick moved backwards, or not finite
     +-- WriteConflict                            Redis: watched keys kept changing; gave up
     +-- BackendError                             Redis failed (connection, timeout, server)
     +-- RunLost                                  the run's keys are gone, or another
                                                  incarnation's (Redis lost its data)

Malformed arguments (a negative tick, an empty process name, a bad stream id) raise a plain
`ValueError`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

from services.ids import RequestId, VehicleId
from services.state.records import (
    OrderBatch,
    OrderLike,
    RequestRecord,
    RequestStatus,
    StatusUpdate,
    VehicleRecord,
)
from services.state.tokens import TokenStore


class StoreError(Exception):
    """Base of every error a fleet store raises on purpose."""


class _KeyStoreError(StoreError, KeyError):
    def __str__(self) -> str:  # KeyError would print the message in quotes
        return str(self.args[0]) if self.args else ""


class UnknownRequest(_KeyStoreError):
    def __init__(self, request_id: int, context: str = "") -> None:
        self.request_id = request_id
        super().__init__(f"{context}unknown request_id={request_id}")


class UnknownVehicle(_KeyStoreError):
    def __init__(self, vehicle_id: int, context: str = "") -> None:
        self.vehicle_id = vehicle_id
        super().__init__(f"{context}unknown vehicle_id={vehicle_id}")


class DuplicateRequest(StoreError, ValueError):
    def __init__(self, request_id: int, client_request_id: str) -> None:
        self.request_id = request_id
        super().__init__(
            f"request_id={request_id} is already stored (add_request with "
            f"client_request_id={client_request_id!r}); take ids from next_request_id()"
        )


class IllegalTransition(StoreError, ValueError):
    def __init__(
        self,
        request_id: int,
        from_status: RequestStatus,
        to_status: RequestStatus,
        reason: str = "",
    ) -> None:
        self.request_id = request_id
        self.from_status = from_status
        self.to_status = to_status
        why = f": {reason}" if reason else ""
        super().__init__(
            f"request {request_id}: illegal transition {from_status.value} -> "
            f"{to_status.value}{why}"
        )


class StaleWrite(StoreError, ValueError):
    def __init__(self, vehicle_id: int, revision: int, stored_revision: int) -> None:
        self.vehicle_id = vehicle_id
        self.revision = revision
        self.stored_revision = stored_revision
        super().__init__(
            f"vehicle {vehicle_id}: revision={revision} is stale, the store holds revision "
            f"{stored_revision} (re-read the vehicle and retry)"
        )


class ClockError(StoreError, ValueError):
    pass


class WriteConflict(StoreError):
    pass


class BackendError(StoreError):
    """The storage behind the store failed; the underlying error is the `__cause__`."""


RUN_GONE = (
    "its keys are gone (expired after --keep-s, deleted by ridepool runs delete, or Redis "
    "restarted without persistence)"
)
"""Why a run is lost when its settings key is gone: every way a run's keys go."""


class RunLost(StoreError):
    """The run this store joined (`claim_run`) is gone from the storage, or was started again:
    its incarnation is not the one claimed. Nothing can go on: the store refuses every write."""

    def __init__(self, run: str, *, found: str | None, mine: str) -> None:
        self.run, self.found, self.mine = run, found, mine
        if found is None:
            why = RUN_GONE
        else:
            why = f"it is incarnation {found}, this process joined {mine}: deleted and restarted?"
        super().__init__(f"the store lost run {run!r}: {why}")


class FleetStore(Protocol):
    """Shared fleet state. Times are simulation seconds; ids are ints."""

    @property
    def tokens(self) -> TokenStore:
        """The API tokens (`services.state.tokens`): on the same backend, not under the run's
        prefix."""
        ...

    # -- requests --------------------------------------------------------------------------------

    def next_request_id(self) -> RequestId:
        """A fresh request id: 0, 1, 2, ... never handed out twice (ids may have gaps)."""
        ...

    def next_request_ids(self, count: int) -> list[RequestId]:
        """`count` fresh request ids in one step, ascending and consecutive (`[]` for 0).

        What `count` calls of `next_request_id` would give; `ValueError` for a negative count.
        """
        ...

    def add_request(self, record: RequestRecord) -> tuple[RequestRecord, bool]:
        """Store a new pending request; `(stored record, True)`.

        If a request with `record.client_request_id` exists, nothing is written and the stored
        one (in its current status) comes back with False. Raises `DuplicateRequest` if
        `record.id` is stored under another client id, `ValueError` if the record is not pending.
        """
        ...

    def add_requests(self, records: Sequence[RequestRecord]) -> list[tuple[RequestRecord, bool]]:
        """`add_request` of each record in order, in one write; the `(stored record, created)` each.

        The same answers as sequential `add_request` calls: a client id stored before, or by an
        earlier record of the call, gives that record and False, and nothing is written for the
        item. Every record is checked before anything is written, and one refused record
        (`ValueError`, `DuplicateRequest`) refuses the whole call: nothing is written.
        """
        ...

    def get_request(self, request_id: RequestId) -> RequestRecord:
        """The record, or `UnknownRequest`."""
        ...

    def get_requests(self, request_ids: Sequence[RequestId]) -> list[RequestRecord]:
        """The records of `request_ids` in the order given (a repeated id comes back repeated).

        One consistent snapshot; `UnknownRequest` names the first unknown id.
        """
        ...

    def set_request_status(self, update: StatusUpdate) -> RequestRecord:
        """Apply one status change; returns the stored record.

        `IllegalTransition` names the request and both statuses (e.g. cancel after pick-up);
        `UnknownRequest`, and `UnknownVehicle` for an assignment to a vehicle not stored.
        """
        ...

    def requests(self, status: RequestStatus) -> list[RequestRecord]:
        """Every request in `status`, in id order."""
        ...

    def find_request(self, client_request_id: str) -> RequestRecord | None:
        """The request stored under `client_request_id`, None if there is none."""
        ...

    # -- vehicles --------------------------------------------------------------------------------

    def upsert_vehicle(self, record: VehicleRecord) -> VehicleRecord:
        """Create (revision 0) or update (the revision read) a vehicle; the stored record.

        `StaleWrite` if the revision is not the stored one (a vehicle that exists cannot be
        created again); `UnknownVehicle` for a revision > 0 of a vehicle not stored.
        """
        ...

    def get_vehicle(self, vehicle_id: VehicleId) -> VehicleRecord:
        """The record, or `UnknownVehicle`."""
        ...

    def vehicles(self) -> list[VehicleRecord]:
        """Every vehicle, in id order (one consistent snapshot)."""
        ...

    # -- one batch's results ---------------------------------------------------------------------

    def commit_batch(
        self,
        batch_no: int,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        requests: Sequence[StatusUpdate] = (),
        clock_s: float | None = None,
        ack: tuple[str, int] | None = None,
        answer: str | None = None,
        span: tuple[float, float] | None = None,
    ) -> bool:
        """Write a batch's vehicle updates and status changes all together, or nothing.

        False (and nothing of the batch written) if `batch_no` was committed before, whatever
        this call holds. Otherwise every check runs before anything is written: each vehicle must
        exist and carry its stored revision (`UnknownVehicle`, `StaleWrite`), each request must
        exist and make a legal change (`UnknownRequest`, `IllegalTransition`); updates of one
        request apply in order. A vehicle may appear once.

        `clock_s` moves the clock as `set_clock(clock_s)` would, and `ack=(process, tick)`
        records `ack_tick(process, tick)`, in the same atomic write as the batch; also when the
        batch was committed before (they only move forward, so a retry is safe). A refused clock
        or ack (`ClockError`: backwards or not finite; `ValueError`: a bad process or tick)
        refuses the whole call: nothing is written.

        `answer` (the batch's encoded answer, what `POST /clock` says of it) is stored with the
        batch, in the same write, and read back by `answers`: a batch is never committed without
        it, so a step retried after a crash answers the same. `span=(from_s, now_s)` records
        the lockstep step as `finish_step` does (`last_step`), in the same write (also when the
        batch was committed before).
        """
        ...

    def commit_tick(
        self,
        tick: int,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        answer: str,
        cursor: str | None = None,
    ) -> bool:
        """The repositioning orders of `tick` applied: the vehicles (checked as `commit_updates`
        checks them), the tick's encoded `answer` and the orders `cursor` (as `ack_orders`), in
        one write. False (nothing written) if the tick was committed before."""
        ...

    def answers(
        self, batch_nos: Sequence[int], ticks: Sequence[int]
    ) -> tuple[list[str | None], list[str | None]]:
        """The stored answers of `batch_nos` and of `ticks` (None: not committed), in one read."""
        ...

    def finish_step(self, now_s: float, from_s: float) -> None:
        """A lockstep step answered: the clock to `now_s` (as `set_clock`) and the step's span
        `(from_s, now_s]` (`last_step`), in one write."""
        ...

    def last_step(self) -> tuple[float, float] | None:
        """`(from_s, now_s)` of the last `finish_step`, None before the first."""
        ...

    def commit_updates(
        self,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        requests: Sequence[StatusUpdate] = (),
    ) -> None:
        """Write vehicle updates and status changes all together, or nothing.

        The checks of `commit_batch` without a batch number: for the writes outside a batch
        (vehicle events, a cancellation, repositioning orders), which the revisions and the
        status rules already make safe to retry.
        """
        ...

    # -- clock and lockstep ----------------------------------------------------------------------

    def get_clock(self) -> float | None:
        """The shared simulation clock (seconds), None before the first `set_clock`."""
        ...

    def set_clock(self, now_s: float) -> None:
        """Advance the clock; the same value again is a no-op, an earlier one `ClockError`."""
        ...

    def ack_tick(self, process: str, tick: int) -> None:
        """`process` finished `tick`; acks never go back (`ClockError`), a repeat is a no-op."""
        ...

    def acked_tick(self, process: str) -> int | None:
        """The last tick `process` acknowledged, None if none."""
        ...

    # -- repositioning orders (repositioner -> dispatcher) ---------------------------------------

    def push_orders(
        self,
        tick: int,
        orders: Iterable[OrderLike],
        *,
        solver: Mapping[str, float] | None = None,
        ack: str | None = None,
    ) -> bool:
        """Append a tick's orders (possibly none) to the orders stream; False if already there.
        `solver`: the worker's solver counts of the tick, read back as `OrderBatch.solver`.

        Stream ids are `f"{tick}-1"`: ordered by tick and free of server clocks, so two runs
        give the same ids. A tick below the last one pushed raises `ClockError`. `ack` (a
        process name) records `ack_tick(ack, tick)` in the same write (also when the orders
        were there), so no crash falls between the push and the acknowledgement.
        """
        ...

    def read_orders(self, after_id: str | None = None) -> list[OrderBatch]:
        """Order batches after `after_id` (default: the persisted consumer position), in order."""
        ...

    def ack_orders(self, stream_id: str) -> None:
        """Persist the consumer position: batches up to `stream_id` are applied.

        A restarted consumer resumes after it. The position never moves back (an older id is a
        no-op); an id not in the stream raises `ValueError`.
        """
        ...

    def orders_cursor(self) -> str:
        """The persisted consumer position ("0-0" before the first `ack_orders`)."""
        ...

    # -- the run's settings ----------------------------------------------------------------------

    def claim_run(self, settings: Mapping[str, str]) -> dict[str, str]:
        """The run's settings after the claim: `settings` if none were stored (they are now,
        atomically, with a random `incarnation` id), else the stored ones with each name of
        `settings` not stored yet added (atomically); a stored value never changes (whatever
        `settings` holds for it).

        The store joins the run's incarnation: from then on every write checks that the run is
        still that one (`RunLost` if its keys are gone or another incarnation's), and so does
        `check_run`. A setting may not be named `incarnation`.

        Every process of a run claims the settings it runs with (slice, intervals, scenario,
        seed) and compares the answer (`rules.settings_mismatch`): whichever starts first sets
        them. `ValueError` for an empty mapping or a name or value that is not a str.
        """
        ...

    def check_run(self) -> None:
        """`RunLost` if the run this store claimed is gone or another incarnation; nothing
        before a `claim_run` (a store that joined no run checks nothing)."""
        ...

    def run_settings(self) -> dict[str, str]:
        """The run's stored settings, `incarnation` included ({} if none), read only: unlike
        `claim_run` it neither creates a run nor joins one. `RunLost` as `check_run`."""
        ...

    # -- health ----------------------------------------------------------------------------------

    def heartbeat(self, process: str, *, ttl_s: float) -> None:
        """`process` is alive for the next `ttl_s` seconds of wall-clock time (`RunLost`, and
        nothing written, if the run this store claimed is lost)."""
        ...

    def alive(self, process: str) -> bool:
        """Did `process` send a heartbeat that has not expired yet?"""
        ...
