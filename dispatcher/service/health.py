"""Whether the dispatcher's batches run: `GET /healthz`'s state (ok or degraded, and why)."""

from __future__ import annotations

import threading
from dataclasses import dataclass

DEGRADED_BATCHES = 15
"""A failed batch keeps the dispatcher degraded for this many batches (one repositioning
interval of the clock), so a monitor polling now and then sees it."""


@dataclass(frozen=True, slots=True)
class HealthState:
    status: str
    """"ok" or "degraded"."""
    reason: str | None


class BatchHealth:
    """The last batch failure (if any); thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._failed: tuple[int, str] | None = None
        self._stalled: str | None = None

    def batch_failed(self, batch_no: int, now_s: float, exc: BaseException) -> str:
        """Record the failure; the one-line reason (also what `/healthz` says)."""
        reason = f"batch {batch_no} at {now_s} s failed: {type(exc).__name__}: {exc}"
        with self._lock:
            self._failed = (batch_no, reason)
        return reason

    def loop_failed(self, reason: str | None) -> None:
        """The live loop could not run (the store failing): `reason`, or None once it runs."""
        with self._lock:
            self._stalled = reason

    def state(self, last_batch: int | None) -> HealthState:
        with self._lock:
            if self._stalled is not None:
                return HealthState("degraded", self._stalled)
            failed = self._failed
        if failed is not None and last_batch is not None:
            k, reason = failed
            if last_batch - k < DEGRADED_BATCHES:
                return HealthState("degraded", reason)
        return HealthState("ok", None)
