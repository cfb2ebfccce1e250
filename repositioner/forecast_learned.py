"""A forecast fitted on history days and corrected by what today shows (`--forecast learned`).

Model (per aligned bin b of `bin_s`, origin zone o, destination zone d):

    λ_bod = L(now) · V_b · S_bod

- V_b: the history days' mean requests in bin b (the time-of-day volume, well estimated);
- S_bod: the share of zone pair (o, d) in bin b, from the history days' counts summed over the
  bins within `window_bins` of b (a triangular kernel): one history day has ~0.1 requests per
  zone pair and bin, too few to read a pair's profile bin by bin (the historical forecast does,
  and its error per pair is mostly noise); pooling neighbouring bins keeps the shape of the day;
- L(now): today's level against the history's, from the requests of the last repositioning
  interval (the snapshot's `recent_requests`): (observed + k) / (expected + k), a ratio shrunk
  towards 1 by the pseudo-count k and clipped to [1/4, 4]. The last interval, not the last hour:
  the snapshot carries only that window (and a forecast must not keep state between calls, or a
  restarted worker would forecast differently);
- `window_bins` = 8 (± 2 h) and k = 10 were chosen on the reverse pair of days (fitted on
  2022-05-17, scored on 2022-05-16: MAE per bin and zone pair 0.01428 against 0.01439 for ± 1 h
  and 0.01559 for no pooling), not on the day the case study scores;
- where the history is blind (V_b = 0: e.g. before the first hour of the history's data) the
  forecast falls back to the myopic one for that bin.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from repositioner.forecasts import (
    DAY_S,
    _PiecewiseRate,
    bin_count,
    zone_pair_counts,
    zone_pair_totals,
)
from services.domain import Request

if TYPE_CHECKING:
    from services.zones import Zoning


class LearnedForecast:
    """`Forecast` of the module docstring, fitted on `history_days` (one request list a day)."""

    def __init__(
        self,
        history_days: Sequence[Sequence[Request]],
        zoning: Zoning,
        *,
        bin_s: float = 900.0,
        interval_s: float = 900.0,
        window_bins: int = 8,
        pseudo_count: float = 10.0,
        day_s: float = DAY_S,
    ) -> None:
        if not history_days:
            raise ValueError("forecast 'learned' needs at least one history day")
        if window_bins < 0:
            raise ValueError(f"window_bins must be >= 0, got {window_bins!r}")
        if not pseudo_count > 0:
            raise ValueError(f"pseudo_count must be > 0, got {pseudo_count!r}")
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s!r}")
        counts = np.mean(
            [zone_pair_counts(day, zoning, bin_s=bin_s, period_s=day_s) for day in history_days],
            axis=0,
        )
        self.zoning = zoning
        self.zone_count = zoning.zone_count
        self.bin_s = float(bin_s)
        self.interval_s = float(interval_s)
        self.pseudo_count = float(pseudo_count)
        self.day_count = len(history_days)
        self.volume = counts.sum(axis=(1, 2))
        """V_b: mean requests per aligned bin."""
        self.blind = self.volume <= 0
        self.profile = _PiecewiseRate(_smoothed(counts, window_bins), bin_s, periodic=True)
        self._volume = _PiecewiseRate(self.volume[:, None, None], bin_s, periodic=True)

    def level(self, now_s: float, recent_requests: Sequence[Request]) -> float:
        """L(now): observed / expected requests over [now - interval, now), shrunk and clipped."""
        observed = float(zone_pair_totals(recent_requests, self.zoning).sum())
        start = now_s - self.interval_s
        expected = float(self._volume.over_bins(start, self.interval_s, self.interval_s).sum())
        k = self.pseudo_count
        return float(np.clip((observed + k) / (expected + k), 0.25, 4.0))

    def rates(
        self,
        now_s: float,
        *,
        horizon_s: float,
        bin_s: float,
        recent_requests: Sequence[Request] = (),
    ) -> np.ndarray:
        """(T, Z, Z): expected requests in [now_s + k bin_s, now_s + (k+1) bin_s)."""
        n = bin_count(horizon_s, bin_s)
        learned = self.profile.over_bins(now_s, horizon_s, bin_s) * self.level(
            now_s, recent_requests
        )
        myopic = zone_pair_totals(recent_requests, self.zoning) * (bin_s / self.interval_s)
        blind = self._blind_bins(now_s, n, bin_s)
        learned[blind] = myopic
        return learned

    def _blind_bins(self, now_s: float, n: int, bin_s: float) -> np.ndarray:
        """Query bins whose middle falls in an aligned bin the history has no request in."""
        mids = now_s + (np.arange(n) + 0.5) * bin_s
        aligned = (np.floor(np.mod(mids, DAY_S) / self.bin_s)).astype(np.int64)
        return self.blind[np.minimum(aligned, self.blind.shape[0] - 1)]


def _smoothed(counts: np.ndarray, window_bins: int) -> np.ndarray:
    """V_b · S_bod: each bin's volume spread over zone pairs as in the bins around it."""
    volume = counts.sum(axis=(1, 2))
    pooled = np.zeros_like(counts)
    for shift in range(-window_bins, window_bins + 1):
        weight = 1.0 - abs(shift) / (window_bins + 1)
        pooled += weight * np.roll(counts, shift, axis=0)  # periodic: the day wraps
    totals = pooled.sum(axis=(1, 2))
    out = np.zeros_like(counts)
    ok = totals > 0
    out[ok] = pooled[ok] * (volume[ok] / totals[ok])[:, None, None]
    return out
