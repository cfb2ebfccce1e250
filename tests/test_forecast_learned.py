"""The learned forecast: the history's time-of-day volume, its zone-pair shares pooled over
neighbouring bins, today's level from the last interval, and the myopic one where history is
blind."""

from __future__ import annotations

import numpy as np
import pytest
from test_repositioning_simple import FZ, req

from repositioner.forecast_error import forecast_mae
from repositioner.forecast_learned import LearnedForecast
from repositioner.forecasts import PerfectForecast, make_forecast

# zones 0 (nodes 0, 1) and 1 (nodes 2, 3); node 4 in no zone
BIN = 900.0


def day(per_bin: dict[int, list[tuple[int, int]]]) -> list:
    """Requests at the start of each given aligned bin, one per (origin, destination) node."""
    out, rid = [], 0
    for b, pairs in sorted(per_bin.items()):
        for o, d in pairs:
            out.append(req(rid, b * BIN + 10.0 + rid, o, d))
            rid += 1
    return out


HISTORY = day({b: [(0, 2)] * 4 + [(2, 0)] * 2 for b in range(20, 40)})  # 05:00-10:00, 6 a bin


def test_the_forecast_is_the_history_volume_at_the_level_seen_today():
    f = LearnedForecast([HISTORY], FZ, pseudo_count=1e-9)
    now = 30 * BIN
    expected_recent = 6.0  # the history's requests in [now - 900, now)
    for seen, level in [(6, 1.0), (12, 2.0), (3, 0.5), (60, 4.0), (0, 0.25)]:
        recent = [req(1000 + i, now - 100.0, 0, 2) for i in range(seen)]
        assert f.level(now, recent) == pytest.approx(level)
        got = f.rates(now, horizon_s=2700.0, bin_s=BIN, recent_requests=recent)
        assert got.shape == (3, 2, 2)
        np.testing.assert_allclose(got.sum(axis=(1, 2)), [expected_recent * level] * 3)
        np.testing.assert_allclose(got[0], [[0, 4 * level], [2 * level, 0]])


def test_the_level_is_shrunk_towards_the_history():
    f = LearnedForecast([HISTORY], FZ, pseudo_count=6.0)
    recent = [req(1000 + i, 30 * BIN - 100.0, 0, 2) for i in range(18)]
    assert f.level(30 * BIN, recent) == pytest.approx((18 + 6) / (6 + 6))


def test_zone_pair_shares_are_pooled_over_neighbouring_bins_and_keep_each_bins_volume():
    # bin 30: only 0 -> 1 trips; bin 31: only 1 -> 0 trips; 6 requests each
    hist = day({30: [(0, 2)] * 6, 31: [(2, 0)] * 6})
    f = LearnedForecast([hist], FZ, window_bins=1, pseudo_count=1e-9)
    recent = [req(1000 + i, 30 * BIN - 10.0, 0, 2) for i in range(6)]  # level 1 needs 6 seen
    f_level = f.level(30 * BIN, recent)
    got = f.rates(30 * BIN, horizon_s=1800.0, bin_s=BIN, recent_requests=recent) / f_level
    np.testing.assert_allclose(got.sum(axis=(1, 2)), [6.0, 6.0])  # the volume of each bin
    # weights 1 (own bin), 1/2 (neighbour): bin 30 is 2/3 of 0 -> 1 and 1/3 of 1 -> 0
    np.testing.assert_allclose(got[0], [[0, 4.0], [2.0, 0]])
    np.testing.assert_allclose(got[1], [[0, 2.0], [4.0, 0]])


def test_where_the_history_is_blind_the_forecast_is_myopic():
    f = LearnedForecast([HISTORY], FZ)
    now = 4 * 3600.0  # 04:00: the history starts at 05:00
    recent = [req(1000, now - 300.0, 0, 2), req(1001, now - 200.0, 2, 3)]
    got = f.rates(now, horizon_s=2700.0, bin_s=BIN, recent_requests=recent)
    for k in range(3):
        np.testing.assert_allclose(got[k], [[0, 1.0], [0, 1.0]])
    # 04:45: the first two bins are blind, the third (05:15) is not
    got = f.rates(now + 2700.0, horizon_s=2700.0, bin_s=BIN, recent_requests=recent)
    np.testing.assert_allclose(got[0], [[0, 1.0], [0, 1.0]])
    assert got[2].sum() > 0 and got[2][1, 1] == 0.0


def test_make_forecast_builds_it_from_other_days():
    f = make_forecast("learned", zoning=FZ, other_days=[HISTORY])
    assert isinstance(f, LearnedForecast) and f.day_count == 1
    with pytest.raises(ValueError, match="other_days"):
        make_forecast("learned", zoning=FZ)


def test_the_error_measure_is_zero_for_the_day_itself_and_positive_otherwise():
    today = day({b: [(0, 2)] * 3 for b in range(24, 40)})
    assert forecast_mae(PerfectForecast(today, FZ), today, FZ)["pair"] == 0.0
    learned = forecast_mae(LearnedForecast([HISTORY], FZ), today, FZ)
    assert learned["pair"] > 0 and learned["total"] > 0
