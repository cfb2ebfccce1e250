"""Choosing the learned forecast's parameters without the day the case study scores.

Two validations, neither reads 2022-05-17's requests when the forecast is fitted on 2022-05-16:
- `poisson_halves`: one day's requests go at random to half A or half B; fitted on A, scored on
  B and back. Both halves share the day's rates, so it judges how the history is smoothed (the
  widths, the destination shrinkage), not how much two days differ (the level corrections: on
  it the best correction is none);
- the reverse direction: fitted on the other day (2022-05-17), scored on the history day
  (2022-05-16). Two different days, as in the case study, so it judges the level corrections.

`forecast_errors` is `repositioner.forecast_error.forecast_mae` with squared errors beside the
absolute ones. The squared error is the score a forecast of rates (means) minimises; the
absolute error per zone pair is minimised by the median, which is 0 for a Poisson count of mean
below ln 2 (nearly every pair and bin: ~0.01 requests each), so it rewards concentrating the
forecast on few pairs, whatever the rates are.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from repositioner.base import recent_since_s
from repositioner.forecasts import zone_pair_totals
from services.domain import Request

if TYPE_CHECKING:
    from repositioner.base import Forecast
    from services.zones import Zoning


def forecast_errors(
    forecast: Forecast,
    day: Sequence[Request],
    zoning: Zoning,
    *,
    start_s: float = 0.0,
    end_s: float = 86_400.0,
    interval_s: float = 900.0,
    horizon_s: float = 2700.0,
    bin_s: float = 900.0,
) -> dict[str, float]:
    """Mean absolute (`pair`, `origin`, `total`) and squared (`pair_mse`, `origin_mse`) error
    per (tick, bin, o, d), per (tick, bin, o) and per (tick, bin), ticks as `forecast_mae`."""
    requests = sorted(day, key=lambda r: r.time_s)
    times = np.array([r.time_s for r in requests])
    errors: dict[str, list[float]] = {k: [] for k in ("pair", "origin", "total")}
    errors |= {"pair_mse": [], "origin_mse": []}
    for t in np.arange(start_s, end_s, interval_s):
        lo, hi = np.searchsorted(times, [recent_since_s(float(t), interval_s), t])
        got = np.asarray(
            forecast.rates(
                float(t), horizon_s=horizon_s, bin_s=bin_s, recent_requests=requests[lo:hi]
            )
        )
        for k in range(got.shape[0]):
            a, b = np.searchsorted(times, [t + k * bin_s, t + (k + 1) * bin_s])
            error = got[k] - zone_pair_totals(requests[a:b], zoning)
            per_origin = error.sum(axis=1)
            errors["pair"].append(float(np.abs(error).mean()))
            errors["origin"].append(float(np.abs(per_origin).mean()))
            errors["total"].append(abs(float(error.sum())))
            errors["pair_mse"].append(float((error**2).mean()))
            errors["origin_mse"].append(float((per_origin**2).mean()))
    return {key: float(np.mean(values)) for key, values in errors.items()}


def poisson_halves(requests: Sequence[Request], seed: int) -> tuple[list[Request], list[Request]]:
    """Each request to half A or half B with probability 1/2 (a Poisson process thinned)."""
    u = np.random.default_rng(seed).random(len(requests))
    return (
        [r for r, x in zip(requests, u, strict=True) if x < 0.5],
        [r for r, x in zip(requests, u, strict=True) if x >= 0.5],
    )
