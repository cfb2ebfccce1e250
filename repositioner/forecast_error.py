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


def forecast_mae(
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
    """{pair: MAE per (tick, bin, o, d), origin: per (tick, bin, o), total: per (tick, bin)}."""
    requests = sorted(day, key=lambda r: r.time_s)
    times = np.array([r.time_s for r in requests])
    pair, origin, total = [], [], []
    for t in np.arange(start_s, end_s, interval_s):
        lo, hi = np.searchsorted(times, [recent_since_s(float(t), interval_s), t])
        got = np.asarray(
            forecast.rates(
                float(t), horizon_s=horizon_s, bin_s=bin_s, recent_requests=requests[lo:hi]
            )
        )
        for k in range(got.shape[0]):
            a, b = np.searchsorted(times, [t + k * bin_s, t + (k + 1) * bin_s])
            actual = zone_pair_totals(requests[a:b], zoning)
            pair.append(np.abs(got[k] - actual).mean())
            origin.append(np.abs(got[k].sum(axis=1) - actual.sum(axis=1)).mean())
            total.append(abs(got[k].sum() - actual.sum()))
    return {
        "pair": float(np.mean(pair)),
        "origin": float(np.mean(origin)),
        "total": float(np.mean(total)),
    }
