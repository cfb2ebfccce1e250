"""Batch listeners: what `DispatcherCore.add_batch_listener` callbacks receive (CONTRACTS.md).

A listener is called in the batch's thread after the commit: once per committed batch
(`decisions` set, `orders` empty) and once per applied set of repositioning orders (`decisions`
None), in replay and live mode alike. It must not block (hand the event to a bounded queue);
whatever it raises is logged and ignored, so a listener never fails a batch.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from dispatcher.service.batch_writes import BatchDecisions
from services.state.records import OrderRecord

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class BatchEvent:
    batch_no: int
    """The batch committed; for orders, the last batch committed (-1 before the first)."""
    now_s: float
    """The batch's time; for orders, the clock when they were applied."""
    decisions: BatchDecisions | None
    orders: tuple[OrderRecord, ...]


BatchListener = Callable[[BatchEvent], None]


def notify(listeners: Sequence[BatchListener], event: BatchEvent) -> None:
    """Call each listener with `event`; an exception is logged and the others still run."""
    for fn in listeners:
        try:
            fn(event)
        except Exception:
            log.exception("batch listener %r failed on batch %d; ignored", fn, event.batch_no)


__all__ = ["BatchEvent", "BatchListener", "notify"]
