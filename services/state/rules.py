"""The checks both stores make, as pure functions: one rule book, two storages.

A store reads what a write touches, asks these functions what to write (they raise if the write
is refused), then writes it all at once.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Container, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

from services.ids import RequestId, VehicleId
from services.state.protocol import (
    ClockError,
    DuplicateRequest,
    IllegalTransition,
    RunLost,
    StaleWrite,
    UnknownRequest,
    UnknownVehicle,
)
from services.state.records import (
    LEGAL_TRANSITIONS,
    RequestRecord,
    RequestStatus,
    StatusUpdate,
    VehicleRecord,
)

_PROCESS = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_STREAM_ID = re.compile(r"(\d+)-(\d+)")
MAX_CLIENT_ID_CHARS = 256
START_CURSOR = "0-0"


def check_process(process: str) -> str:
    if not isinstance(process, str) or not _PROCESS.fullmatch(process):
        raise ValueError(f"process={process!r}: use 1-64 of A-Z a-z 0-9 _ . -")
    return process


def check_count(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{name}={value!r}: must be an int >= 0")
    return value


def check_ttl(ttl_s: float) -> float:
    if not (math.isfinite(ttl_s) and ttl_s >= 0.001):
        raise ValueError(f"ttl_s={ttl_s!r}: must be a finite number of seconds >= 0.001")
    return float(ttl_s)


def check_new_request(record: RequestRecord) -> None:
    cid = record.client_request_id
    if not isinstance(cid, str) or not 0 < len(cid) <= MAX_CLIENT_ID_CHARS:
        raise ValueError(f"client_request_id={cid!r}: must be 1-{MAX_CLIENT_ID_CHARS} characters")
    if record.status is not RequestStatus.PENDING:
        raise ValueError(
            f"add_request: request {record.id} has status={record.status.value!r}, "
            "a new request must be 'pending'"
        )
    check_count("request_id", int(record.id))


def plan_new_requests(
    records: Sequence[RequestRecord],
    stored_by_client: Mapping[str, RequestRecord],
    stored_ids: Container[RequestId],
) -> list[tuple[RequestRecord, bool]]:
    """`add_requests`' answer: `(record, True)` for each record to write, `(stored, False)` else.

    `records` are checked (`check_new_request`) and as they will be stored; `stored_by_client`
    holds the stored record of each of their client ids that is stored, `stored_ids` the stored
    request ids. Each record is taken as one `add_request` after the ones before it: a client id
    already stored, or created earlier in the call, gives that record and False; an id stored or
    created earlier under another client id raises `DuplicateRequest` (the whole call refused).
    """
    by_client = dict(stored_by_client)
    created_ids: set[RequestId] = set()
    results = []
    for record in records:
        cid = record.client_request_id
        known = by_client.get(cid)
        if known is not None:
            results.append((known, False))
            continue
        if record.id in created_ids or record.id in stored_ids:
            raise DuplicateRequest(record.id, cid)
        by_client[cid] = record
        created_ids.add(record.id)
        results.append((record, True))
    return results


def next_clock(
    current: float | None, now_s: float, *, context: str = "set_clock: ", name: str = "now_s"
) -> float | None:
    """The clock value to write, or None if `now_s` is the current value.

    `context` starts the messages, `name` is the argument's name in them."""
    now = float(now_s)
    if not math.isfinite(now):
        raise ClockError(f"{context}{name}={now_s!r} is not finite")
    if current is not None and now < current:
        raise ClockError(f"{context}{name}={now!r} is before the clock {current!r}")
    return None if current == now else now


def next_ack(
    process: str, current: int | None, tick: int, *, context: str = "ack_tick: "
) -> int | None:
    """The tick to write, or None if `tick` is already acknowledged."""
    check_count("tick", tick)
    if current is not None and tick < current:
        raise ClockError(f"{context}process {process!r} tick={tick} is below its ack {current}")
    return None if current == tick else tick


def check_ack(ack: tuple[str, int] | None) -> tuple[str, int] | None:
    """`commit_batch`'s `ack`: None, or a (process, tick) pair with both checked."""
    if ack is None:
        return None
    if not isinstance(ack, tuple) or len(ack) != 2:
        raise ValueError(f"ack={ack!r}: expected a (process, tick) pair")
    process, tick = ack
    return check_process(process), check_count("tick", tick)


@dataclass(frozen=True, slots=True)
class LockstepPlan:
    """The clock and ack a `commit_batch` writes with its batch; None leaves that key as is."""

    clock_s: float | None
    """The clock to write."""
    tick: int | None
    """The tick to write as the ack of the call's process."""

    @property
    def writes(self) -> bool:
        return self.clock_s is not None or self.tick is not None


def plan_lockstep(
    stored_clock_s: float | None,
    clock_s: float | None,
    stored_tick: int | None,
    ack: tuple[str, int] | None,
    *,
    context: str = "commit_batch: ",
) -> LockstepPlan:
    """What `commit_batch(..., clock_s=, ack=)` writes to the clock and the ack, by the rules of
    `set_clock` and `ack_tick` (`next_clock`, `next_ack`): never back (`ClockError`), the stored
    value again is no write. `stored_tick` is the stored ack of `ack`'s process (`check_ack`ed).
    """
    new_clock = None
    if clock_s is not None:
        new_clock = next_clock(stored_clock_s, clock_s, context=context, name="clock_s")
    new_tick = None
    if ack is not None:
        new_tick = next_ack(ack[0], stored_tick, ack[1], context=f"{context}ack ")
    return LockstepPlan(new_clock, new_tick)


def orders_stream_id(tick: int) -> str:
    return f"{check_count('tick', tick)}-1"


def parse_stream_id(stream_id: str) -> tuple[int, int]:
    m = _STREAM_ID.fullmatch(stream_id) if isinstance(stream_id, str) else None
    if m is None:
        raise ValueError(f"stream_id={stream_id!r}: expected '<int>-<int>' such as '15-1'")
    return int(m.group(1)), int(m.group(2))


def check_push_tick(tick: int, last_tick: int | None) -> None:
    if last_tick is not None and tick < last_tick:
        raise ClockError(f"push_orders: tick={tick} is below the last tick pushed, {last_tick}")


def apply_update(
    record: RequestRecord,
    update: StatusUpdate,
    *,
    vehicle_known: Callable[[VehicleId], bool],
) -> RequestRecord | None:
    """`record` after `update`, or None if the record has made that change already."""
    to = RequestStatus(update.status)
    at_s = float(update.at_s)
    if not math.isfinite(at_s):
        raise ValueError(f"request {record.id}: at_s={update.at_s!r} is not finite")
    vehicle_id: VehicleId | None
    eta: float | None
    if to is RequestStatus.ASSIGNED:
        if update.vehicle_id is None:
            raise ValueError(f"request {record.id}: status 'assigned' needs a vehicle_id")
        vehicle_id = VehicleId(int(update.vehicle_id))
        eta = None if update.pickup_eta_s is None else float(update.pickup_eta_s)
    else:
        if update.pickup_eta_s is not None:
            raise ValueError(
                f"request {record.id}: pickup_eta_s={update.pickup_eta_s!r} is only for 'assigned'"
            )
        if update.vehicle_id is not None and update.vehicle_id != record.vehicle_id:
            raise IllegalTransition(
                record.id,
                record.status,
                to,
                f"vehicle_id={update.vehicle_id}, the request is with vehicle {record.vehicle_id}",
            )
        vehicle_id, eta = record.vehicle_id, record.pickup_eta_s
    if to is record.status and vehicle_id == record.vehicle_id and eta == record.pickup_eta_s:
        return None  # a retried update: the first one stands
    if to not in LEGAL_TRANSITIONS[record.status]:
        raise IllegalTransition(record.id, record.status, to)
    if vehicle_id is not None and to is RequestStatus.ASSIGNED and not vehicle_known(vehicle_id):
        raise UnknownVehicle(vehicle_id, f"request {record.id} assigned to ")
    return replace(
        record,
        status=to,
        vehicle_id=vehicle_id,
        pickup_eta_s=eta,
        history=(*record.history, (to, at_s)),
    )


def next_revision(
    stored: VehicleRecord | int | None,
    record: VehicleRecord,
    *,
    create: bool,
    context: str = "",
) -> VehicleRecord:
    """`record` as it is to be written (revision + 1), or `StaleWrite` / `UnknownVehicle`.

    `stored` is the stored record, or only its revision (None: no such vehicle)."""
    if stored is None:
        if not create or record.revision != 0:
            raise UnknownVehicle(record.id, context)
        return replace(record, revision=1)
    stored_revision = stored if isinstance(stored, int) else stored.revision
    if record.revision != stored_revision:
        raise StaleWrite(record.id, record.revision, stored_revision)
    return replace(record, revision=stored_revision + 1)


@dataclass(frozen=True, slots=True)
class BatchPlan:
    vehicles: tuple[VehicleRecord, ...]
    """Vehicle records to write (revisions set), in id order."""
    requests: tuple[tuple[RequestStatus, RequestRecord], ...]
    """(stored status, record to write) of every request that changes, in id order."""


def batch_keys(
    vehicles: Sequence[VehicleRecord], requests: Sequence[StatusUpdate]
) -> tuple[list[VehicleId], list[RequestId]]:
    """Sorted ids of the vehicles a batch writes or assigns to, and of the requests it changes."""
    vehicle_ids = {v.id for v in vehicles}
    vehicle_ids |= {u.vehicle_id for u in requests if u.vehicle_id is not None}
    return sorted(vehicle_ids), sorted({u.request_id for u in requests})


def plan_batch(
    stored_vehicles: Mapping[VehicleId, VehicleRecord | int | None],
    stored_requests: Mapping[RequestId, RequestRecord | None],
    vehicles: Sequence[VehicleRecord],
    requests: Sequence[StatusUpdate],
    *,
    context: str = "commit_batch: ",
) -> BatchPlan:
    """What a batch writes, given the stored records of every id in `batch_keys`.

    `stored_vehicles` may hold only each vehicle's stored revision (None: not stored).
    `context` starts the messages (the store method that writes: commit_batch, commit_updates).
    """
    seen: set[VehicleId] = set()
    for v in vehicles:
        if v.id in seen:
            raise ValueError(f"{context}vehicle_id={v.id} appears twice")
        seen.add(v.id)
    new_vehicles = tuple(
        next_revision(stored_vehicles.get(v.id), v, create=False, context=context)
        for v in sorted(vehicles, key=lambda v: v.id)
    )

    def known(vid: VehicleId) -> bool:
        return stored_vehicles.get(vid) is not None

    current: dict[RequestId, RequestRecord] = {}
    for u in requests:
        record = current.get(u.request_id) or stored_requests.get(u.request_id)
        if record is None:
            raise UnknownRequest(u.request_id, context)
        new = apply_update(record, u, vehicle_known=known)
        if new is not None:
            current[u.request_id] = new
    changed = []
    for rid in sorted(current):
        stored = stored_requests[rid]
        assert stored is not None
        changed.append((stored.status, current[rid]))
    return BatchPlan(new_vehicles, tuple(changed))


def settings_mismatch(
    stored: Mapping[str, str],
    mine: Mapping[str, str],
    keys: Iterable[str] | None = None,
    *,
    who: str = "this process",
    theirs: str = "the run",
) -> str | None:
    """None if `mine` agrees with the run's `stored` settings, else what differs.

    Only the keys both sides name are compared (of `keys`, default all of `mine`'s, in that
    order); the message names each differing key with both values, e.g.
    "start_s: this worker has 0.0, the run has 21600.0" (`who`, `theirs`), several joined by
    "; ".
    """
    names = list(mine) if keys is None else list(keys)
    differ = [
        f"{name}: {who} has {mine[name]}, {theirs} has {stored[name]}"
        for name in names
        if name in stored and name in mine and stored[name] != mine[name]
    ]
    return "; ".join(differ) if differ else None


INCARNATION = "incarnation"
"""The run's identity in its settings: a random id the first `claim_run` stores."""


def new_incarnation() -> str:
    """A fresh random run identity (16 hex digits)."""
    import secrets

    return secrets.token_hex(8)


def check_incarnation(run: str, found: str | None, mine: str | None) -> None:
    """`RunLost` if the stored incarnation `found` (None: the run's keys are gone) is not the
    one this store joined (`mine`; None: it joined none, nothing to check)."""
    if mine is not None and found != mine:
        raise RunLost(run, found=found, mine=mine)


def run_name(prefix: str) -> str:
    """The run's name in messages: the key prefix without `ridepool:`."""
    return prefix.removeprefix("ridepool:")


def check_run_settings(settings: Mapping[str, str]) -> dict[str, str]:
    """`claim_run`'s argument as stored: a non-empty mapping of non-empty str names to str
    (not `incarnation`: the store sets it)."""
    if not settings:
        raise ValueError("claim_run: settings={}: name at least one setting")
    if INCARNATION in settings:
        raise ValueError(f"claim_run: setting {INCARNATION!r}: the store sets it, not a process")
    for name, value in settings.items():
        if not isinstance(name, str) or not name or not isinstance(value, str):
            raise ValueError(
                f"claim_run: setting {name!r}={value!r}: names and values must be str "
                "(names not empty)"
            )
    return dict(settings)


def encode_step(from_s: float, now_s: float) -> str:
    """The stored span of the last lockstep step: both floats' repr."""
    return f"{float(from_s)!r} {float(now_s)!r}"


def decode_step(text: str) -> tuple[float, float]:
    from_s, now_s = text.split()
    return float(from_s), float(now_s)
