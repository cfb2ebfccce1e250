"""`MemoryFleetStore`: the fleet store of one process (embedded runs, tests), in dicts.

Each method holds a lock for its whole read-check-write, so a write is all or nothing for
threads too; every check runs before the first change. Heartbeats use `monotonic` (wall-clock
seconds, injectable for tests); nothing else reads a clock.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence

from services.ids import RequestId, VehicleId
from services.state import rules
from services.state.protocol import UnknownRequest, UnknownVehicle
from services.state.records import (
    OrderBatch,
    OrderLike,
    RequestRecord,
    RequestStatus,
    StatusUpdate,
    VehicleRecord,
    orders_from_json,
    orders_to_json,
    solver_from_json,
    solver_to_json,
)
from services.state.tokens import MemoryTokenStore


class MemoryFleetStore:
    """A `FleetStore` in this process's memory."""

    def __init__(self, *, monotonic: Callable[[], float] = time.monotonic) -> None:
        self._monotonic = monotonic
        self._lock = threading.RLock()
        self._requests: dict[RequestId, RequestRecord] = {}
        self._by_client: dict[str, RequestId] = {}
        self._request_counter = 0
        self._vehicles: dict[VehicleId, VehicleRecord] = {}
        self._batches: dict[int, str | None] = {}
        """Committed batch -> its stored answer."""
        self._ticks: dict[int, str] = {}
        """Committed tick -> its stored answer."""
        self._step: tuple[float, float] | None = None
        self._clock: float | None = None
        self._acks: dict[str, int] = {}
        self._orders: list[OrderBatch] = []
        self._cursor = rules.START_CURSOR
        self._health: dict[str, float] = {}
        self._run: dict[str, str] | None = None
        self.tokens = MemoryTokenStore()
        self._incarnation: str | None = None
        """The run's incarnation this store joined (claim_run)."""

    def _check(self) -> None:
        """Under the lock: the run joined is still there (always, in one process's memory,
        unless `lose_run` dropped it)."""
        found = None if self._run is None else self._run.get(rules.INCARNATION)
        rules.check_incarnation("memory", found, self._incarnation)

    def lose_run(self) -> None:
        """Forget everything, as a Redis restarted without persistence does (tests)."""
        joined = self._incarnation
        self.__init__(monotonic=self._monotonic)  # type: ignore[misc]
        self._incarnation = joined

    def check_run(self) -> None:
        with self._lock:
            self._check()

    # -- requests --------------------------------------------------------------------------------

    def next_request_id(self) -> RequestId:
        with self._lock:
            self._check()
            self._request_counter += 1
            return RequestId(self._request_counter - 1)

    def next_request_ids(self, count: int) -> list[RequestId]:
        rules.check_count("count", count)
        with self._lock:
            self._check()
            first = self._request_counter
            self._request_counter += count
        return [RequestId(i) for i in range(first, first + count)]

    def add_request(self, record: RequestRecord) -> tuple[RequestRecord, bool]:
        return self.add_requests([record])[0]

    def add_requests(self, records: Sequence[RequestRecord]) -> list[tuple[RequestRecord, bool]]:
        new = [_new_request(r) for r in records]
        with self._lock:
            self._check()
            stored = {
                r.client_request_id: self._requests[self._by_client[r.client_request_id]]
                for r in new
                if r.client_request_id in self._by_client
            }
            results = rules.plan_new_requests(new, stored, self._requests)
            # every check passed: from here on nothing raises
            for record, created in results:
                if created:
                    self._requests[record.id] = record
                    self._by_client[record.client_request_id] = record.id
            return results

    def get_request(self, request_id: RequestId) -> RequestRecord:
        with self._lock:
            record = self._requests.get(request_id)
        if record is None:
            raise UnknownRequest(request_id)
        return record

    def get_requests(self, request_ids: Sequence[RequestId]) -> list[RequestRecord]:
        with self._lock:
            found = [(rid, self._requests.get(rid)) for rid in request_ids]
        records = []
        for rid, record in found:
            if record is None:
                raise UnknownRequest(rid, "get_requests: ")
            records.append(record)
        return records

    def set_request_status(self, update: StatusUpdate) -> RequestRecord:
        with self._lock:
            self._check()
            record = self.get_request(update.request_id)
            new = rules.apply_update(record, update, vehicle_known=self._vehicles.__contains__)
            if new is None:
                return record
            new = _normalized_request(new)
            self._requests[new.id] = new
            return new

    def requests(self, status: RequestStatus) -> list[RequestRecord]:
        status = RequestStatus(status)
        with self._lock:
            return [r for _, r in sorted(self._requests.items()) if r.status is status]

    def find_request(self, client_request_id: str) -> RequestRecord | None:
        with self._lock:
            rid = self._by_client.get(client_request_id)
            return None if rid is None else self._requests[rid]

    # -- vehicles --------------------------------------------------------------------------------

    def upsert_vehicle(self, record: VehicleRecord) -> VehicleRecord:
        with self._lock:
            self._check()
            new = rules.next_revision(
                self._vehicles.get(record.id), _normalized_vehicle(record), create=True
            )
            self._vehicles[new.id] = new
            return new

    def get_vehicle(self, vehicle_id: VehicleId) -> VehicleRecord:
        with self._lock:
            record = self._vehicles.get(vehicle_id)
        if record is None:
            raise UnknownVehicle(vehicle_id)
        return record

    def vehicles(self) -> list[VehicleRecord]:
        with self._lock:
            return [v for _, v in sorted(self._vehicles.items())]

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
        rules.check_count("batch_no", batch_no)
        checked_ack = rules.check_ack(ack)
        with self._lock:
            self._check()
            stored_tick = None if checked_ack is None else self._acks.get(checked_ack[0])
            step = rules.plan_lockstep(self._clock, clock_s, stored_tick, checked_ack)
            first = batch_no not in self._batches
            if first:
                self._commit(vehicles, requests, "commit_batch: ")  # raises before any write
                self._batches[batch_no] = answer
            self._apply_lockstep(step, checked_ack)
            if span is not None:
                self._step = (float(span[0]), float(span[1]))
            return first

    def _apply_lockstep(self, step: rules.LockstepPlan, ack: tuple[str, int] | None) -> None:
        """Write what `rules.plan_lockstep` planned (under the lock; raises nothing)."""
        if step.clock_s is not None:
            self._clock = step.clock_s
        if step.tick is not None and ack is not None:
            self._acks[ack[0]] = step.tick

    def commit_updates(
        self,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        requests: Sequence[StatusUpdate] = (),
    ) -> None:
        with self._lock:
            self._check()
            self._commit(vehicles, requests, "commit_updates: ")

    def commit_tick(
        self,
        tick: int,
        *,
        vehicles: Sequence[VehicleRecord] = (),
        answer: str,
        cursor: str | None = None,
    ) -> bool:
        rules.check_count("tick", tick)
        with self._lock:
            self._check()
            if tick in self._ticks:
                return False
            if cursor is not None:
                self._check_cursor(cursor)
            self._commit(vehicles, (), "commit_tick: ")  # raises before any write
            self._ticks[tick] = answer
            if cursor is not None:
                self._move_cursor(cursor)
            return True

    def answers(
        self, batch_nos: Sequence[int], ticks: Sequence[int]
    ) -> tuple[list[str | None], list[str | None]]:
        with self._lock:
            return [self._batches.get(k) for k in batch_nos], [self._ticks.get(j) for j in ticks]

    def finish_step(self, now_s: float, from_s: float) -> None:
        with self._lock:
            self._check()
            new = rules.next_clock(self._clock, now_s)
            if new is not None:
                self._clock = new
            self._step = (float(from_s), float(now_s))

    def last_step(self) -> tuple[float, float] | None:
        return self._step

    def _commit(
        self, vehicles: Sequence[VehicleRecord], requests: Sequence[StatusUpdate], context: str
    ) -> None:
        vehicle_ids, request_ids = rules.batch_keys(vehicles, requests)
        plan = rules.plan_batch(
            {vid: self._vehicles.get(vid) for vid in vehicle_ids},
            {rid: self._requests.get(rid) for rid in request_ids},
            vehicles,
            requests,
            context=context,
        )
        new_vehicles = [_normalized_vehicle(v) for v in plan.vehicles]
        new_requests = [_normalized_request(r) for _, r in plan.requests]
        # every check passed: from here on nothing raises
        for v in new_vehicles:
            self._vehicles[v.id] = v
        for r in new_requests:
            self._requests[r.id] = r

    # -- clock and lockstep ----------------------------------------------------------------------

    def get_clock(self) -> float | None:
        return self._clock

    def set_clock(self, now_s: float) -> None:
        with self._lock:
            self._check()
            new = rules.next_clock(self._clock, now_s)
            if new is not None:
                self._clock = new

    def ack_tick(self, process: str, tick: int) -> None:
        rules.check_process(process)
        with self._lock:
            self._check()
            new = rules.next_ack(process, self._acks.get(process), tick)
            if new is not None:
                self._acks[process] = new

    def acked_tick(self, process: str) -> int | None:
        return self._acks.get(rules.check_process(process))

    # -- repositioning orders --------------------------------------------------------------------

    def push_orders(
        self,
        tick: int,
        orders: Iterable[OrderLike],
        *,
        solver: Mapping[str, float] | None = None,
        ack: str | None = None,
    ) -> bool:
        stream_id = rules.orders_stream_id(tick)
        # through the codec, so the orders read back are what the Redis store would give
        stored = orders_from_json(orders_to_json(orders))
        counts = solver_from_json(solver_to_json(solver or {}))
        if ack is not None:
            rules.check_process(ack)
        with self._lock:
            self._check()
            last = self._orders[-1].tick if self._orders else None
            new_ack = None if ack is None else rules.next_ack(ack, self._acks.get(ack), tick)
            pushed = not any(b.tick == tick for b in self._orders)
            if pushed:
                rules.check_push_tick(tick, last)
                self._orders.append(OrderBatch(stream_id, tick, stored, counts))
            if ack is not None and new_ack is not None:
                self._acks[ack] = new_ack
            return pushed

    def read_orders(self, after_id: str | None = None) -> list[OrderBatch]:
        with self._lock:
            after = rules.parse_stream_id(self._cursor if after_id is None else after_id)
            return [b for b in self._orders if rules.parse_stream_id(b.stream_id) > after]

    def ack_orders(self, stream_id: str) -> None:
        rules.parse_stream_id(stream_id)
        with self._lock:
            self._check()
            self._check_cursor(stream_id)
            self._move_cursor(stream_id)

    def _check_cursor(self, stream_id: str) -> None:
        rules.parse_stream_id(stream_id)
        if not any(b.stream_id == stream_id for b in self._orders):
            raise ValueError(f"ack_orders: stream_id={stream_id!r} is not in the orders stream")

    def _move_cursor(self, stream_id: str) -> None:
        if rules.parse_stream_id(stream_id) > rules.parse_stream_id(self._cursor):
            self._cursor = stream_id

    def orders_cursor(self) -> str:
        return self._cursor

    # -- the run's settings ----------------------------------------------------------------------

    def claim_run(self, settings: Mapping[str, str]) -> dict[str, str]:
        mine = rules.check_run_settings(settings)
        with self._lock:
            if self._run is None:
                self._run = {**mine, rules.INCARNATION: rules.new_incarnation()}
            else:  # a name claimed first by another process (the worker's algorithm) is added
                self._run = {**mine, **self._run}
            self._incarnation = self._run.get(rules.INCARNATION)
            return dict(self._run)

    def run_settings(self) -> dict[str, str]:
        with self._lock:
            self._check()
            return dict(self._run or {})

    # -- health ----------------------------------------------------------------------------------

    def heartbeat(self, process: str, *, ttl_s: float) -> None:
        rules.check_process(process)
        ttl = rules.check_ttl(ttl_s)
        with self._lock:
            self._check()
            self._health[process] = self._monotonic() + ttl

    def alive(self, process: str) -> bool:
        rules.check_process(process)
        with self._lock:
            expires = self._health.get(process)
            return expires is not None and self._monotonic() < expires


# Stored records go through the JSON codec, as in Redis: the same refusals (non-finite numbers)
# and the same values read back (Python ints and floats, not numpy scalars).


def _new_request(record: RequestRecord) -> RequestRecord:
    """`record` checked as `add_request` checks it, and as it will be stored."""
    rules.check_new_request(record)
    return _normalized_request(record)


def _normalized_request(record: RequestRecord) -> RequestRecord:
    return RequestRecord.from_json(record.to_json())


def _normalized_vehicle(record: VehicleRecord) -> VehicleRecord:
    return VehicleRecord.from_json(record.to_json())
