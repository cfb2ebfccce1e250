"""Live mode's clock (`--speed`, its start) and when each vehicle was last heard from."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable

from services.ids import VehicleId


class LiveClock:
    """`base_s + speed * (wall - wall at start)`, and each vehicle's last report on it."""

    def __init__(
        self,
        *,
        base_s: float,
        speed: float,
        monotonic: Callable[[], float],
        offline_after_s: float | None,
    ) -> None:
        self.base_s, self.speed, self._monotonic = base_s, speed, monotonic
        self._origin = monotonic()
        self.offline_after_s = offline_after_s
        self._heard_s: dict[VehicleId, float] = {}
        self._lock = threading.Lock()

    def now_s(self) -> float:
        return self.base_s + self.speed * (self._monotonic() - self._origin)

    def wall_s(self, clock_s: float) -> float:
        """Wall seconds that `clock_s` clock seconds take."""
        return clock_s / self.speed

    def heard_from(self, vehicles: Iterable[VehicleId], at_s: float | None = None) -> None:
        """A report (or a registration) of `vehicles` at `at_s` (default: now)."""
        t = self.now_s() if at_s is None else at_s
        with self._lock:
            self._heard_s.update((vid, t) for vid in vehicles)

    def offline(self, now_s: float) -> set[VehicleId]:
        """The vehicles not heard from for `offline_after_s` (none if that is None)."""
        if self.offline_after_s is None:
            return set()
        limit = now_s - self.offline_after_s
        with self._lock:
            return {vid for vid, at_s in self._heard_s.items() if at_s < limit}
