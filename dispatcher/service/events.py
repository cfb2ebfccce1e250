"""`BatchEvent`: what a batch listener (`DispatcherCore.add_batch_listener`) is told."""

from __future__ import annotations

from dataclasses import dataclass

from dispatcher.service.batch_writes import BatchDecisions
from services.state.records import OrderRecord


@dataclass(frozen=True, slots=True)
class BatchEvent:
    """One committed batch (`decisions` set, `orders` empty) or one applied set of repositioning
    orders (`decisions` None), in replay and live mode alike."""

    batch_no: int
    now_s: float
    decisions: BatchDecisions | None
    orders: tuple[OrderRecord, ...]
