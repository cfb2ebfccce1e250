"""How far a forecast is from the day it forecasts: mean absolute error per bin and zone pair.

At every repositioning tick t of [start_s, end_s) the forecast is asked, as the repositioner asks
it, for the next `horizon_s` in bins of `bin_s` (with the requests of the snapshot's recent window,
[t - max(interval, 1 h), t), as the recent ones); each forecast bin is compared with the day's
requests counted in that bin.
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
    per (tick, bin, o, d), per (tick, bin, o) and per (tick, bin).

    The squared error is the score a forecast of rates (means) minimises; the absolute error per
    zone pair is minimised by the median, which is 0 for a Poisson count of mean below ln 2
    (nearly every pair and bin: ~0.01 requests each), so it rewards concentrating the forecast
    on few pairs, whatever the rates are."""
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


def forecast_mae(forecast: Forecast, day: Sequence[Request], zoning: Zoning, **window: float):
    """{pair: MAE per (tick, bin, o, d), origin: per (tick, bin, o), total: per (tick, bin)};
    `window` as `forecast_errors`'."""
    errors = forecast_errors(forecast, day, zoning, **window)
    return {key: errors[key] for key in ("pair", "origin", "total")}
