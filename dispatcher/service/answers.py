"""What a lockstep step answers, as stored with the writes that made it (pure codec).

A batch's answer (its decisions and the schedules it changed) is stored by `commit_batch` with
the batch, a tick's (the repositioning orders applied) by `commit_tick` with the vehicles it
sent: no crash falls between a write and its answer. A step's answer (`ClockAnswer`) is then
put together from the stored answers of the batches and ticks in its span, so a step retried
after any crash answers the same. JSON (orjson): floats round-trip exactly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import orjson

from dispatcher.service.batch_writes import BatchDecisions
from services.domain import Schedule, Stop, StopKind
from services.ids import NodeId, RequestId, VehicleId
from services.state.records import OrderRecord


@dataclass(frozen=True, slots=True)
class BatchAnswer:
    """What `POST /clock` says of one batch."""

    decisions: BatchDecisions
    schedules: dict[VehicleId, Schedule]
    """The new schedule of each vehicle the batch changed."""


@dataclass(frozen=True, slots=True)
class TickAnswer:
    """What `POST /clock` says of one repositioning tick."""

    orders: tuple[OrderRecord, ...]
    """The orders applied, in order."""
    waited_s: float | None = None
    """Wall time the dispatcher waited for the repositioner (timing only)."""
    solver: Mapping[str, float] = field(default_factory=dict)
    """The worker's solver counts of this tick (`services.solver_counts`), added to the tick's
    batch in the step's answer."""


@dataclass(slots=True)
class StepAnswer:
    """A step's answer as it is put together: batches and ticks in order."""

    batches: list[BatchDecisions] = field(default_factory=list)
    schedules: dict[VehicleId, Schedule] = field(default_factory=dict)
    orders: list[OrderRecord] = field(default_factory=list)

    def add_batch(self, answer: BatchAnswer) -> None:
        self.batches.append(answer.decisions)
        self.schedules.update(answer.schedules)

    def add_tick(self, batch_no: int, answer: TickAnswer) -> None:
        self.orders.extend(answer.orders)
        self.batches = [
            replace(
                b,
                repositioning_s=b.repositioning_s if answer.waited_s is None else answer.waited_s,
                solver={**b.solver, **answer.solver},
            )
            if b.batch_no == batch_no
            else b
            for b in self.batches
        ]


def encode_batch(answer: BatchAnswer) -> str:
    d = answer.decisions
    return orjson.dumps(
        {
            "batch_no": d.batch_no,
            "now_s": d.now_s,
            "assigned": [[int(r), int(v)] for r, v in d.assigned.items()],
            "rejected": [int(r) for r in d.rejected],
            "reassigned": [[int(r), int(v)] for r, v in d.reassigned.items()],
            "duration_s": d.duration_s,
            "solver": dict(d.solver),
            "schedules": [[int(v), _stops(s)] for v, s in answer.schedules.items()],
        }
    ).decode()


def decode_batch(text: str) -> BatchAnswer:
    raw = orjson.loads(text)
    decisions = BatchDecisions(
        batch_no=int(raw["batch_no"]),
        now_s=float(raw["now_s"]),
        assigned=_pairs(raw["assigned"]),
        rejected=tuple(RequestId(int(r)) for r in raw["rejected"]),
        reassigned=_pairs(raw["reassigned"]),
        duration_s=None if raw["duration_s"] is None else float(raw["duration_s"]),
        solver=dict(raw.get("solver", {})),
    )
    schedules = {VehicleId(int(v)): _schedule(stops) for v, stops in raw["schedules"]}
    return BatchAnswer(decisions, schedules)


def encode_tick(answer: TickAnswer) -> str:
    orders = [
        [int(o.vehicle_id), int(o.target_node)]
        + ([] if o.from_node is None else [int(o.from_node)])
        for o in answer.orders
    ]
    return orjson.dumps(
        {"orders": orders, "waited_s": answer.waited_s, "solver": dict(answer.solver)}
    ).decode()


def decode_tick(text: str) -> TickAnswer:
    raw = orjson.loads(text)
    orders = tuple(
        OrderRecord(VehicleId(int(o[0])), NodeId(int(o[1])), _from_node(o)) for o in raw["orders"]
    )
    waited = raw.get("waited_s")
    return TickAnswer(orders, None if waited is None else float(waited), raw.get("solver", {}))


def _from_node(order: Sequence[int]) -> NodeId | None:
    """An applied order's origin (books written before it was kept have none)."""
    return NodeId(int(order[2])) if len(order) > 2 else None


def _stops(schedule: Schedule) -> list[list[Any]]:
    return [[int(s.node), int(s.request_id), s.kind.value] for s in schedule]


def _schedule(raw: Sequence[Sequence[Any]]) -> Schedule:
    return tuple(Stop(NodeId(int(n)), RequestId(int(r)), StopKind(k)) for n, r, k in raw)


def _pairs(raw: Sequence[Sequence[int]]) -> dict[RequestId, VehicleId]:
    return {RequestId(int(r)): VehicleId(int(v)) for r, v in raw}
