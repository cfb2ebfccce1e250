"""Travel-time calibration (paper §5): scale free-flow times to match reported trip times."""

from __future__ import annotations

import numpy as np

from services.network.core import RoadNetwork
from services.trips import TripTable


def calibration_factor(trips: TripTable, network: RoadNetwork) -> float:
    """mean(reported_s) / mean(raw_time_s[origin, destination]) over trips with a reported time.

    Use it as `network.with_time_factor(factor)`. Raises ValueError when no trip reports a time
    or a trip's origin-destination pair has no path (an infinite free-flow time).
    """
    has_time = np.isfinite(trips.reported_s)
    if not has_time.any():
        raise ValueError(f"none of the {len(trips)} trips has a reported time to calibrate on")
    raw_s = network.raw_times_s(trips.origin[has_time], trips.destination[has_time])
    raw_s = raw_s.astype(np.float64)
    unreachable = ~np.isfinite(raw_s)
    if unreachable.any():
        i = int(np.flatnonzero(unreachable)[0])
        raise ValueError(
            f"{int(unreachable.sum())} trips have no path in network {network.name!r}, e.g. "
            f"node {int(trips.origin[has_time][i])} -> {int(trips.destination[has_time][i])}"
        )
    mean_raw_s = float(raw_s.mean())
    if mean_raw_s <= 0.0:
        raise ValueError(f"the trips' mean free-flow time is {mean_raw_s} s, not positive")
    return float(trips.reported_s[has_time].mean()) / mean_raw_s
