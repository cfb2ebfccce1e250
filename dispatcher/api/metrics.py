"""`GET /metrics`: the dispatcher's counters in the Prometheus text format (version 0.0.4)."""

from __future__ import annotations

import math

from dispatcher.service.counters import Snapshot

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
QUANTILES = (0.5, 0.9, 0.99)


def render(snap: Snapshot) -> str:
    lines = [
        "# HELP ridepool_dispatcher_requests_total Requests this process moved into each status "
        "(pending: created).",
        "# TYPE ridepool_dispatcher_requests_total counter",
    ]
    for status, count in snap.requests.items():
        lines.append(f'ridepool_dispatcher_requests_total{{status="{status}"}} {count}')
    lines += [
        "# HELP ridepool_dispatcher_batches_total Batches committed.",
        "# TYPE ridepool_dispatcher_batches_total counter",
        f"ridepool_dispatcher_batches_total {snap.batches}",
        "# HELP ridepool_dispatcher_batch_duration_seconds Wall time of the assignment call "
        "(quantiles over the recent batches).",
        "# TYPE ridepool_dispatcher_batch_duration_seconds summary",
    ]
    recent = sorted(snap.recent_batch_seconds)
    for q in QUANTILES:
        value = _quantile(recent, q)
        lines.append(f'ridepool_dispatcher_batch_duration_seconds{{quantile="{q}"}} {_num(value)}')
    lines += [
        f"ridepool_dispatcher_batch_duration_seconds_sum {_num(snap.batch_seconds_sum)}",
        f"ridepool_dispatcher_batch_duration_seconds_count {snap.batches}",
        "# HELP ridepool_dispatcher_orders_applied_total Repositioning orders applied.",
        "# TYPE ridepool_dispatcher_orders_applied_total counter",
        f"ridepool_dispatcher_orders_applied_total {snap.orders_applied}",
        "# HELP ridepool_batch_failures_total Live batches that failed (logged, skipped; their "
        "requests went to the next batch).",
        "# TYPE ridepool_batch_failures_total counter",
        f"ridepool_batch_failures_total {snap.batch_failures}",
    ]
    return "\n".join(lines) + "\n"


def _quantile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank quantile; NaN with no values (Prometheus' convention)."""
    if not sorted_values:
        return math.nan
    rank = max(1, math.ceil(q * len(sorted_values)))
    return sorted_values[rank - 1]


def _num(x: float) -> str:
    return "NaN" if math.isnan(x) else repr(float(x))
