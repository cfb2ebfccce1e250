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
from typing import TYPE_CHECKING

from dispatcher.service.batch_writes import BatchDecisions
from services.state.records import OrderRecord

if TYPE_CHECKING:
    from dispatcher.service.lockstep import ClockAnswer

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


class Announcer:
    """The listeners of one dispatcher, told of each batch once (a repeated `POST /clock`
    answer, or one carrying batches told before after a timed-out tick, is not told again)."""

    def __init__(self) -> None:
        self._listeners: list[BatchListener] = []
        self._last_batch: int | None = None
        self._last_answer: ClockAnswer | None = None

    def add(self, fn: BatchListener) -> None:
        self._listeners.append(fn)

    def announce(self, answer: ClockAnswer, last_batch: int | None) -> None:
        """The batches of `answer` not told yet, then its orders (as of `last_batch`)."""
        if answer is self._last_answer:
            return
        self._last_answer = answer
        for d in answer.batches:
            if self._last_batch is not None and d.batch_no <= self._last_batch:
                continue
            self._last_batch = d.batch_no
            notify(self._listeners, BatchEvent(d.batch_no, d.now_s, d, ()))
        if answer.orders:
            k = -1 if last_batch is None else last_batch
            notify(self._listeners, BatchEvent(k, answer.now_s, None, answer.orders))


__all__ = ["Announcer", "BatchEvent", "BatchListener", "notify"]
