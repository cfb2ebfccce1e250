"""The snapshot's recent requests reach back an hour; each forecast reads the part it needs: the
myopic forecast its last interval, the learned one the whole hour, neither anything older."""

from __future__ import annotations

import numpy as np
from test_repositioning_simple import FZ, req

from repositioner.base import RECENT_WINDOW_S, recent_since_s
from repositioner.forecasts import MyopicForecast

NOW = 7200.0


def test_the_recent_window_is_the_last_hour_or_the_interval_if_longer():
    assert RECENT_WINDOW_S == 3600.0
    assert recent_since_s(NOW, 900.0) == NOW - 3600.0
    assert recent_since_s(NOW, 5400.0) == NOW - 5400.0


def test_the_myopic_forecast_reads_only_its_last_interval_of_the_hour():
    last = [req(0, NOW - 899.0, 0, 2), req(1, NOW - 1.0, 2, 0)]
    earlier = [req(2 + i, NOW - 901.0 - 300.0 * i, 0, 2) for i in range(9)]  # 15 min .. 55 min ago
    f = MyopicForecast(FZ)
    got = f.rates(NOW, horizon_s=1800.0, bin_s=900.0, recent_requests=last + earlier)
    np.testing.assert_array_equal(got, np.stack([[[0, 1.0], [1.0, 0]]] * 2))
    # a longer interval reads more of the hour
    half_hour = MyopicForecast(FZ, interval_s=1800.0)
    got = half_hour.rates(NOW, horizon_s=900.0, bin_s=900.0, recent_requests=last + earlier)
    np.testing.assert_array_equal(got[0], [[0, 2.0], [0.5, 0]])  # 4 + 1 requests in 1800 s
    # nothing at or after now
    later = [req(20, NOW, 0, 2), req(21, NOW + 10.0, 0, 2)]
    np.testing.assert_array_equal(
        f.rates(NOW, horizon_s=900.0, bin_s=900.0, recent_requests=last + later)[0],
        [[0, 1.0], [1.0, 0]],
    )
