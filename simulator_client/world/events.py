"""Typed event records of a simulation run, and their table form (`events.parquet`).

Every record is a frozen dataclass with a class-level `kind` and a `time_s` (when it happened).
A run's log is in time order; events at the same time keep the order they were emitted in
(for one vehicle: cause before effect). Field names are the column names of the table; a column
a record does not have is null there.

Conventions the records follow:
  - a customer is on board from the *begin* of their pick-up to the *begin* (= arrival) of their
    drop-off; `PickedUp.time_s` is that begin, so the wait is `PickedUp.time_s - request time`,
    and the ride time is `DroppedOff.arrive_s - PickedUp.depart_s` (the rule of the ride deadline);
  - a `Moved` record is one driven stretch along one fastest path at constant occupancy, written
    when the vehicle reaches its end (`time_s == arrive_s`); the legs of a vehicle chain up
    (`from_node` is where the previous leg ended) and their `distance_m` are the fleet km.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Literal

import pandas as pd

from services.domain import Request

LegKind = Literal["empty", "occupied", "repositioning"]
StateName = Literal["idle", "to_pickup", "occupied", "repositioning"]


@dataclass(frozen=True, slots=True)
class RequestReceived:
    kind: ClassVar[str] = "request"
    time_s: float
    request_id: int
    origin: int
    destination: int
    direct_time_s: float
    direct_distance_m: float
    latest_pickup_s: float
    max_ride_time_s: float

    @staticmethod
    def of(request: Request) -> RequestReceived:
        """The arrival record of `request` (at its request time)."""
        return RequestReceived(
            time_s=request.time_s,
            request_id=request.id,
            origin=request.origin,
            destination=request.destination,
            direct_time_s=request.direct_time_s,
            direct_distance_m=request.direct_distance_m,
            latest_pickup_s=request.latest_pickup_s,
            max_ride_time_s=request.max_ride_time_s,
        )


@dataclass(frozen=True, slots=True)
class Assigned:
    kind: ClassVar[str] = "assigned"
    time_s: float
    request_id: int
    vehicle_id: int


@dataclass(frozen=True, slots=True)
class Reassigned:
    """A request not yet picked up moves from `from_vehicle_id` to `vehicle_id`."""

    kind: ClassVar[str] = "reassigned"
    time_s: float
    request_id: int
    vehicle_id: int
    from_vehicle_id: int


@dataclass(frozen=True, slots=True)
class Rejected:
    kind: ClassVar[str] = "rejected"
    time_s: float
    request_id: int


@dataclass(frozen=True, slots=True)
class PickedUp:
    """Boarding begins at `time_s` (the vehicle arrived at `arrive_s`, leaves at `depart_s`)."""

    kind: ClassVar[str] = "picked_up"
    time_s: float
    vehicle_id: int
    request_id: int
    node: int
    arrive_s: float
    depart_s: float


@dataclass(frozen=True, slots=True)
class DroppedOff:
    """Alighting begins at `time_s` (= `arrive_s`); the vehicle leaves at `depart_s`."""

    kind: ClassVar[str] = "dropped_off"
    time_s: float
    vehicle_id: int
    request_id: int
    node: int
    arrive_s: float
    depart_s: float


@dataclass(frozen=True, slots=True)
class RepositioningStarted:
    """Ordered at `time_s`; the leg leaves `from_node` (the planning position) for `target_node`."""

    kind: ClassVar[str] = "repositioning_started"
    time_s: float
    vehicle_id: int
    from_node: int
    target_node: int
    depart_s: float
    arrive_s: float


@dataclass(frozen=True, slots=True)
class RepositioningEnded:
    """Reached `node` (`completed`), or cancelled by an assignment at `time_s`; the vehicle then
    still drives on to `node`, its planning position, and those km count as repositioning."""

    kind: ClassVar[str] = "repositioning_ended"
    time_s: float
    vehicle_id: int
    node: int
    completed: bool


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The vehicle's state from `time_s` on; `node` is where it is (idle: where it waits)."""

    kind: ClassVar[str] = "vehicle_state"
    time_s: float
    vehicle_id: int
    state: str
    onboard: int
    node: int


@dataclass(frozen=True, slots=True)
class Moved:
    kind: ClassVar[str] = "moved"
    time_s: float
    vehicle_id: int
    from_node: int
    to_node: int
    depart_s: float
    arrive_s: float
    distance_m: float
    leg: str
    onboard: int


Event = (
    RequestReceived
    | Assigned
    | Reassigned
    | Rejected
    | PickedUp
    | DroppedOff
    | RepositioningStarted
    | RepositioningEnded
    | VehicleState
    | Moved
)

EVENT_TYPES: tuple[type, ...] = (
    RequestReceived,
    Assigned,
    Reassigned,
    Rejected,
    PickedUp,
    DroppedOff,
    RepositioningStarted,
    RepositioningEnded,
    VehicleState,
    Moved,
)
BY_KIND: dict[str, type] = {cls.kind: cls for cls in EVENT_TYPES}  # type: ignore[attr-defined]

COLUMNS: dict[str, str] = {
    "seq": "int64",
    "kind": "string",
    "time_s": "float64",
    "vehicle_id": "Int64",
    "from_vehicle_id": "Int64",
    "request_id": "Int64",
    "node": "Int64",
    "from_node": "Int64",
    "to_node": "Int64",
    "target_node": "Int64",
    "origin": "Int64",
    "destination": "Int64",
    "depart_s": "float64",
    "arrive_s": "float64",
    "distance_m": "float64",
    "leg": "string",
    "state": "string",
    "onboard": "Int64",
    "completed": "boolean",
    "direct_time_s": "float64",
    "direct_distance_m": "float64",
    "latest_pickup_s": "float64",
    "max_ride_time_s": "float64",
}
"""The table's schema: the same columns and types whatever the log holds (also when empty)."""

_FIELDS: dict[type, tuple[str, ...]] = {
    cls: tuple(f.name for f in fields(cls)) for cls in EVENT_TYPES
}


NODE_COLUMNS = ("node", "from_node", "to_node", "target_node", "origin", "destination")
"""Columns holding node numbers: dense indices in the records, external ids in the files."""


def events_frame(events: Sequence[Event], *, external_ids: Any = None) -> pd.DataFrame:
    """The log as a table: one row per event in log order, columns `COLUMNS`; node columns as
    `external_ids[node]` when given (the network's own node numbers)."""
    data: dict[str, list[Any]] = {name: [None] * len(events) for name in COLUMNS}
    data["seq"] = list(range(len(events)))
    kinds = data["kind"]
    for i, event in enumerate(events):
        kinds[i] = event.kind
        for name in _FIELDS[type(event)]:
            data[name][i] = getattr(event, name)
    if external_ids is not None:
        ids = [int(x) for x in external_ids]
        for name in NODE_COLUMNS:
            data[name] = [None if v is None else ids[v] for v in data[name]]
    return pd.DataFrame({name: pd.array(data[name], dtype=dt) for name, dt in COLUMNS.items()})


def frame_events(frame: pd.DataFrame, *, network: Any = None) -> list[Event]:
    """The records back from a table written by `events_frame` (in `seq` order); node columns
    mapped back to dense indices through `network.node_of_external` when given."""
    out: list[Event] = []
    rows = frame.sort_values("seq", kind="stable")
    records = rows.to_dict("records")
    if network is not None:
        for row in records:
            for name in NODE_COLUMNS:
                if not pd.isna(row[name]):
                    row[name] = network.node_of_external(int(row[name]))
    for row in records:
        cls = BY_KIND.get(str(row["kind"]))
        if cls is None:
            raise ValueError(f"unknown event kind {row['kind']!r} at seq {row['seq']}")
        out.append(cls(**{name: _plain(row[name]) for name in _FIELDS[cls]}))
    return out


def _plain(value: Any) -> Any:
    """numpy / pandas scalars as Python ones, so records compare equal after a round trip."""
    return value.item() if hasattr(value, "item") else value


def write_events(
    events: Sequence[Event], out_dir: Path, *, csv: bool = False, external_ids: Any = None
) -> list[Path]:
    """Write `events.parquet` (and `events.csv` when asked) into `out_dir`; the paths written.
    Node columns hold `external_ids[node]` when given."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    frame = events_frame(events, external_ids=external_ids)
    paths = [out_dir / "events.parquet"]
    frame.to_parquet(paths[0], index=False)
    if csv:
        paths.append(out_dir / "events.csv")
        frame.to_csv(paths[1], index=False)
    return paths


def read_events(path: Path, *, network: Any = None) -> list[Event]:
    """The records of an `events.parquet`; with the run's `network`, node columns (external ids
    in the file) become dense indices again, as the records had them."""
    return frame_events(pd.read_parquet(path), network=network)


def of_kind(events: Iterable[Event], cls: type) -> list[Any]:
    """The events of one record type, in log order."""
    return [e for e in events if type(e) is cls]
