"""Demand forecasts: expected requests per (bin, origin zone, destination zone).

Three forecasts of the paper's §5 and one beyond it:
- `PerfectForecast`: the scenario's own requests, counted per zone pair and aligned bin;
- `MyopicForecast`: the requests of the last interval, repeated for every future bin (it reads
  the last interval of the snapshot's recent requests, which reach back an hour);
- `HistoricalForecast`: the perfect forecast of another day (or the mean of several days),
  applied to this day by time of day.

Counted forecasts treat the rate as constant inside each aligned bin (bins start at multiples of
`bin_s` since midnight), so a query bin that straddles two aligned bins gets the overlapping
fraction of each. Requests whose origin or destination lies in no zone (zone -1) are not counted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from services.domain import Request

if TYPE_CHECKING:
    from services.zones import Zoning

DAY_S = 86_400.0
FORECAST_NAMES = ("perfect", "myopic", "historical", "learned")


def bin_count(horizon_s: float, bin_s: float) -> int:
    """T = ceil(horizon_s / bin_s), at least 1; ValueError names a non-positive argument."""
    if not horizon_s > 0:
        raise ValueError(f"horizon_s must be > 0, got {horizon_s!r}")
    if not bin_s > 0:
        raise ValueError(f"bin_s must be > 0, got {bin_s!r}")
    # round first so that 2700 / 900 is 3 bins even if the division is a hair above 3
    return max(1, math.ceil(round(horizon_s / bin_s, 9)))


def _zone_pairs(
    requests: Sequence[Request], zoning: Zoning
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times_s, origin zones, destination zones) of the requests that lie in zones."""
    if not requests:
        empty = np.zeros(0, dtype=np.int64)
        return np.zeros(0), empty, empty
    times = np.fromiter((r.time_s for r in requests), dtype=np.float64, count=len(requests))
    origins = np.fromiter((r.origin for r in requests), dtype=np.int64, count=len(requests))
    dests = np.fromiter((r.destination for r in requests), dtype=np.int64, count=len(requests))
    zone_of_node = np.asarray(zoning.zone_of_node)
    zo = zone_of_node[origins].astype(np.int64)
    zd = zone_of_node[dests].astype(np.int64)
    keep = (zo >= 0) & (zd >= 0)
    return times[keep], zo[keep], zd[keep]


def zone_pair_totals(requests: Sequence[Request], zoning: Zoning) -> np.ndarray:
    """Number of requests per (origin zone, destination zone), float64 (Z, Z)."""
    z = zoning.zone_count
    _, zo, zd = _zone_pairs(requests, zoning)
    out = np.zeros((z, z))
    np.add.at(out, (zo, zd), 1.0)
    return out


def last_interval(requests: Sequence[Request], now_s: float, interval_s: float) -> list[Request]:
    """The requests with time in [now_s - interval_s, now_s)."""
    start = now_s - interval_s
    return [r for r in requests if start <= r.time_s < now_s]


def zone_pair_counts(
    requests: Sequence[Request],
    zoning: Zoning,
    *,
    bin_s: float = 900.0,
    period_s: float | None = None,
) -> np.ndarray:
    """Requests per (aligned bin, origin zone, destination zone), float64 (B, Z, Z).

    Bin b covers [b * bin_s, (b + 1) * bin_s). With `period_s` (a multiple of bin_s) times are
    taken modulo the period and B = period_s / bin_s; otherwise B covers the last request.
    """
    if not bin_s > 0:
        raise ValueError(f"bin_s must be > 0, got {bin_s!r}")
    times, zo, zd = _zone_pairs(requests, zoning)
    bad = np.flatnonzero(~(times >= 0))
    if bad.size:
        raise ValueError(f"request time_s must be >= 0, got {times[bad[0]]!r}")
    if period_s is not None:
        bins_per_period = _bins_per_period(period_s, bin_s)
        times = np.mod(times, period_s)
        n_bins = bins_per_period
    else:
        n_bins = int(times.max() // bin_s) + 1 if times.size else 0
    idx = np.minimum((times // bin_s).astype(np.int64), max(n_bins - 1, 0))
    z = zoning.zone_count
    out = np.zeros((n_bins, z, z))
    np.add.at(out, (idx, zo, zd), 1.0)
    return out


def _bins_per_period(period_s: float, bin_s: float) -> int:
    ratio = period_s / bin_s
    if not period_s > 0 or abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(f"period_s must be a positive multiple of bin_s={bin_s}, got {period_s!r}")
    return int(round(ratio))


class _PiecewiseRate:
    """Counts per aligned bin read as a rate constant inside each bin (optionally periodic)."""

    def __init__(self, counts: np.ndarray, bin_s: float, *, periodic: bool = False) -> None:
        self.counts = counts
        self.bin_s = float(bin_s)
        self.periodic = periodic
        z = counts.shape[1]
        self.cumulative = np.zeros((counts.shape[0] + 1, z, z))
        np.cumsum(counts, axis=0, out=self.cumulative[1:])

    def _integral_to(self, t_s: np.ndarray) -> np.ndarray:
        """Expected requests in [0, t) per zone pair, for each t: shape (len(t), Z, Z)."""
        n_bins = self.counts.shape[0]
        z = self.counts.shape[1]
        if n_bins == 0:
            return np.zeros((t_s.shape[0], z, z))
        total = self.cumulative[-1]
        periods = np.zeros_like(t_s)
        if self.periodic:
            period_s = n_bins * self.bin_s
            periods = np.floor(t_s / period_s)
            t_s = t_s - periods * period_s
        t_s = np.clip(t_s, 0.0, n_bins * self.bin_s)
        j = np.minimum(np.floor(t_s / self.bin_s).astype(np.int64), n_bins - 1)
        frac = (t_s - j * self.bin_s) / self.bin_s
        out = self.cumulative[j] + frac[:, None, None] * self.counts[j]
        if self.periodic:
            out += periods[:, None, None] * total
        return out

    def over_bins(self, now_s: float, horizon_s: float, bin_s: float) -> np.ndarray:
        n = bin_count(horizon_s, bin_s)
        edges = float(now_s) + bin_s * np.arange(n + 1, dtype=np.float64)
        return np.diff(self._integral_to(edges), axis=0)


class _ProfileForecast:
    """A forecast read off a piecewise-constant profile of zone-pair counts (`self._rate`)."""

    _rate: _PiecewiseRate

    @property
    def counts(self) -> np.ndarray:
        """Requests per (profile bin, origin zone, destination zone)."""
        return self._rate.counts

    def rates(
        self,
        now_s: float,
        *,
        horizon_s: float,
        bin_s: float,
        recent_requests: Sequence[Request] = (),
    ) -> np.ndarray:
        """(T, Z, Z): expected requests in [now_s + k bin_s, now_s + (k+1) bin_s)."""
        return self._rate.over_bins(now_s, horizon_s, bin_s)


class PerfectForecast(_ProfileForecast):
    """The scenario's own requests, counted per zone pair and aligned `bin_s` bin."""

    def __init__(
        self, requests: Sequence[Request], zoning: Zoning, *, bin_s: float = 900.0
    ) -> None:
        self.zone_count = zoning.zone_count
        self.bin_s = float(bin_s)
        self._rate = _PiecewiseRate(zone_pair_counts(requests, zoning, bin_s=bin_s), bin_s)


class MyopicForecast:
    """Requests of the last `interval_s`, per zone pair, assumed again in every future bin."""

    def __init__(self, zoning: Zoning, *, interval_s: float = 900.0) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s!r}")
        self.zoning = zoning
        self.zone_count = zoning.zone_count
        self.interval_s = float(interval_s)

    def rates(
        self,
        now_s: float,
        *,
        horizon_s: float,
        bin_s: float,
        recent_requests: Sequence[Request] = (),
    ) -> np.ndarray:
        """(T, Z, Z): counts of `recent_requests` in [now - interval_s, now) scaled by
        bin_s / interval_s, for every bin (the snapshot carries a longer window: the last hour)."""
        n = bin_count(horizon_s, bin_s)
        window = last_interval(recent_requests, now_s, self.interval_s)
        per_bin = zone_pair_totals(window, self.zoning) * (bin_s / self.interval_s)
        return np.repeat(per_bin[None], n, axis=0)


class HistoricalForecast(_ProfileForecast):
    """Perfect forecast of another day (mean of several), applied to this day by time of day.

    Times are read modulo `day_s`, so a request at 25:00 of the other day counts at 01:00, and a
    query that runs past midnight wraps to the start of the profile."""

    def __init__(
        self,
        requests_of_another_day: Sequence[Request],
        zoning: Zoning,
        *,
        bin_s: float = 900.0,
        day_s: float = DAY_S,
        more_days: Sequence[Sequence[Request]] = (),
    ) -> None:
        days = [requests_of_another_day, *more_days]
        counts = [zone_pair_counts(day, zoning, bin_s=bin_s, period_s=day_s) for day in days]
        self.zone_count = zoning.zone_count
        self.bin_s = float(bin_s)
        self.day_count = len(days)
        self._rate = _PiecewiseRate(np.mean(counts, axis=0), bin_s, periodic=True)


def make_forecast(
    name: str,
    *,
    zoning: Zoning,
    requests: Sequence[Request] = (),
    other_days: Sequence[Sequence[Request]] = (),
    bin_s: float = 900.0,
    interval_s: float = 900.0,
    day_s: float = DAY_S,
) -> Any:
    """Forecast by name: "perfect" (needs `requests`, this day's), "myopic", "historical"
    (needs `other_days`: one request list per other day, averaged) or "learned" (fitted on
    `other_days`, corrected by today's level: `repositioner.forecast_learned`)."""
    key = name.strip().lower()
    if key == "perfect":
        return PerfectForecast(requests, zoning, bin_s=bin_s)
    if key == "myopic":
        return MyopicForecast(zoning, interval_s=interval_s)
    if key == "historical":
        if not other_days:
            raise ValueError("forecast 'historical' needs other_days (one request list per day)")
        first, *more = other_days
        return HistoricalForecast(first, zoning, bin_s=bin_s, day_s=day_s, more_days=more)
    if key == "learned":
        from repositioner.forecast_learned import LearnedForecast  # it builds on this module

        if not other_days:
            raise ValueError("forecast 'learned' needs other_days (one request list per day)")
        return LearnedForecast(other_days, zoning, bin_s=bin_s, interval_s=interval_s, day_s=day_s)
    raise ValueError(f"unknown forecast {name!r}; valid names: {', '.join(FORECAST_NAMES)}")
