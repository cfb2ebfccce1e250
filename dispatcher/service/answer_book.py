"""`AnswerBook`: the batch and tick answers a dispatcher stored, and the step answers made of them.

The answers this process stored are kept (so a step does not read back what it just wrote); the
others (stored by a process that died, or before a restart) are read from the store in one
round trip when a step's span needs them. See `dispatcher.service.answers` for the codec.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from dispatcher.service import answers as codec
from dispatcher.service.answers import BatchAnswer, StepAnswer, TickAnswer
from dispatcher.service.batch_writes import BatchDecisions
from services.domain import Schedule
from services.ids import VehicleId
from services.state.records import OrderRecord

if TYPE_CHECKING:
    from services.state.protocol import FleetStore

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ClockAnswer:
    """The answer of `POST /clock`: what changed, so the client applies it without more calls."""

    now_s: float
    batches: tuple[BatchDecisions, ...]
    schedules: dict[VehicleId, Schedule]
    """The new schedule of every vehicle whose schedule changed (the last batch's, if several)."""
    orders: tuple[OrderRecord, ...]
    """Repositioning orders applied (vehicles still idle, target not their node), in order."""


def finish(acc: StepAnswer, now_s: float) -> ClockAnswer:
    schedules = dict(sorted(acc.schedules.items()))
    return ClockAnswer(now_s, tuple(acc.batches), schedules, tuple(acc.orders))


class AnswerBook:
    """Answers by batch number and tick number; `tick_of(k)` is the tick at batch k, or None."""

    def __init__(self, store: FleetStore, tick_of: Callable[[int], int | None]) -> None:
        self.store, self.tick_of = store, tick_of
        self.batches: dict[int, BatchAnswer] = {}
        self.ticks: dict[int, TickAnswer] = {}

    def tick(self, tick: int) -> TickAnswer | None:
        """Tick `tick`'s answer, None if it is not applied yet (reads the store if need be)."""
        if tick not in self.ticks:
            stored = self.store.answers([], [tick])[1][0]
            if stored is None:
                return None
            self.ticks[tick] = codec.decode_tick(stored)
        return self.ticks[tick]

    def compose(self, span: range, now_s: float) -> ClockAnswer:
        """The answer of the step whose batches are `span` (reads what is missing, once)."""
        ticks = [j for j in map(self.tick_of, span) if j is not None]
        want_b = [k for k in span if k not in self.batches]
        want_t = [j for j in ticks if j not in self.ticks]
        if want_b or want_t:
            got_b, got_t = self.store.answers(want_b, want_t)
            for k, text in zip(want_b, got_b, strict=True):
                if text is not None and text != "1":  # "1": stored by an older dispatcher
                    self.batches[k] = codec.decode_batch(text)
            for j, text in zip(want_t, got_t, strict=True):
                if text is not None:
                    self.ticks[j] = codec.decode_tick(text)
        acc = StepAnswer()
        for k in span:
            batch = self.batches.get(k)
            if batch is None:
                log.warning("batch %d: no stored answer (an older dispatcher?): not answered", k)
                continue
            acc.add_batch(batch)
            at = self.tick_of(k)
            tick = None if at is None else self.ticks.get(at)
            if tick is not None:
                acc.add_tick(k, tick)
        return finish(acc, now_s)

    def one(self, k: int, now_s: float) -> ClockAnswer | None:
        """The answer of a step of batch `k` alone, None if it is not committed or its tick not
        applied yet: what a resuming client replays."""
        answer = self.compose(range(k, k + 1), now_s)
        j = self.tick_of(k)
        return None if not answer.batches or (j is not None and j not in self.ticks) else answer

    def forget_before(self, first_batch: int, first_tick: int) -> None:
        """Drop answers no step will ask for again (a retried step asks for its own span)."""
        for k in [k for k in self.batches if k < first_batch]:
            del self.batches[k]
        for j in [j for j in self.ticks if j < first_tick]:
            del self.ticks[j]
