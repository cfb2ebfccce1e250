"""What the dispatcher counts for `GET /metrics` (rendered by `dispatcher.api.metrics`)."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

from services.state.records import RequestStatus

RECENT_BATCHES = 1024
"""Batch durations kept for the summary's quantiles (the sum and count cover every batch)."""


@dataclass(frozen=True, slots=True)
class Snapshot:
    requests: dict[str, int]
    """Requests this process moved into each status (pending: created), by status."""
    batches: int
    batch_seconds_sum: float
    recent_batch_seconds: tuple[float, ...]
    orders_applied: int
    batch_failures: int = 0


@dataclass
class Counters:
    """Monotone counters of this process (they start at 0 when it starts, as Prometheus expects)."""

    _requests: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in RequestStatus})
    _batches: int = 0
    _batch_seconds_sum: float = 0.0
    _recent: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT_BATCHES))
    _orders: int = 0
    _failures: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def request_entered(self, status: RequestStatus, count: int = 1) -> None:
        with self._lock:
            self._requests[RequestStatus(status).value] += count

    def batch_done(self, duration_s: float, *, assigned: int, rejected: int) -> None:
        with self._lock:
            self._batches += 1
            self._batch_seconds_sum += duration_s
            self._recent.append(duration_s)
            self._requests[RequestStatus.ASSIGNED.value] += assigned
            self._requests[RequestStatus.REJECTED.value] += rejected

    def batch_failed(self) -> None:
        with self._lock:
            self._failures += 1

    def orders_applied(self, count: int) -> None:
        with self._lock:
            self._orders += count

    def snapshot(self) -> Snapshot:
        with self._lock:
            return Snapshot(
                dict(self._requests),
                self._batches,
                self._batch_seconds_sum,
                tuple(self._recent),
                self._orders,
                self._failures,
            )
