"""The learned forecast: the history's smoothed time-of-day volume, its zone-pair shares pooled
over neighbouring bins, today's level and each origin zone's from the last interval, and the
myopic forecast's volume spread as the last hour's requests where the history is blind, with the
history's late evening standing in for the part of the windows before the day's start. Nothing
after `now` may enter, nothing before the last hour either."""

from __future__ import annotations

import numpy as np
import pytest
from test_repositioning_simple import FZ, req

from repositioner.base import RECENT_WINDOW_S
from repositioner.forecast_error import forecast_mae
from repositioner.forecast_learned import LearnedForecast
from repositioner.forecasts import MyopicForecast, PerfectForecast, make_forecast

# zones 0 (nodes 0, 1) and 1 (nodes 2, 3); node 4 in no zone
BIN = 900.0
NOW = 30 * BIN  # 07:30


def day(per_bin: dict[int, list[tuple[int, int]]]) -> list:
    """Requests at the start of each given aligned bin, one per (origin, destination) node."""
    out, rid = [], 0
    for b, pairs in sorted(per_bin.items()):
        for o, d in pairs:
            out.append(req(rid, b * BIN + 10.0 + rid % 50, o, d))
            rid += 1
    return out


# 05:00-10:00: 4 requests zone 0 -> 1 and 2 requests zone 1 -> 0 in every bin
HISTORY = day({b: [(0, 2)] * 4 + [(2, 0)] * 2 for b in range(20, 40)})


def recent(z0: int, z1: int, *, now: float = NOW) -> list:
    """z0 requests from zone 0 and z1 from zone 1 in [now - 900, now)."""
    pairs = [(0, 2)] * z0 + [(2, 0)] * z1
    return [req(1000 + i, now - 100.0 - i, o, d) for i, (o, d) in enumerate(pairs)]


def test_the_forecast_scales_with_the_level_seen_today():
    f = LearnedForecast([HISTORY], FZ, pseudo_count=1e-9, observe_s=BIN)
    # the history's mix (2/3 from zone 0) at 1, 2 and 1/2 times its volume
    for (z0, z1), level in [((4, 2), 1.0), ((8, 4), 2.0), ((2, 1), 0.5)]:
        seen = recent(z0, z1)
        assert f.level(NOW, seen) == pytest.approx(level)
        got = f.rates(NOW, horizon_s=2700.0, bin_s=BIN, recent_requests=seen)
        assert got.shape == (3, 2, 2)
        np.testing.assert_allclose(got.sum(axis=(1, 2)), [6.0 * level] * 3)
        np.testing.assert_allclose(got[0], [[0, 4 * level], [2 * level, 0]])
    # 10 times and 0 times: clipped to [1/4, 4]
    for seen, level in [(recent(40, 20), 4.0), ([], 0.25)]:
        assert f.level(NOW, seen) == pytest.approx(level)
        got = f.rates(NOW, horizon_s=2700.0, bin_s=BIN, recent_requests=seen)
        np.testing.assert_allclose(got.sum(axis=(1, 2)), [6.0 * level] * 3)


def test_the_level_is_shrunk_towards_the_history():
    f = LearnedForecast([HISTORY], FZ, pseudo_count=6.0, observe_s=BIN)
    assert f.level(NOW, recent(18, 0)) == pytest.approx((18 + 6) / (6 + 6))


def test_a_busier_origin_zone_gets_more_of_the_forecast_and_the_total_stays_at_the_level():
    f = LearnedForecast([HISTORY], FZ, pseudo_count=1e-9, origin_pseudo_count=2.0, observe_s=BIN)
    seen = recent(4, 8)  # zone 1 sends four times its history share, zone 0 as usual
    level = f.level(NOW, seen)
    assert level == pytest.approx(2.0)
    c = f.origin_factors(NOW, seen)
    # (observed + k L) / (expected + k) / L, with expected 4 and 2
    np.testing.assert_allclose(c, [(4 + 4) / (4 + 2) / 2, (8 + 4) / (2 + 2) / 2])
    got = f.rates(NOW, horizon_s=2700.0, bin_s=BIN, recent_requests=seen)
    np.testing.assert_allclose(got.sum(axis=(1, 2)), [6.0 * level] * 3)
    share_z1 = got[0, 1].sum() / got[0].sum()
    assert share_z1 == pytest.approx(2 * c[1] / (4 * c[0] + 2 * c[1]))
    assert share_z1 > 2 / 6
    # a large pseudo-count keeps the history's shares
    flat = LearnedForecast([HISTORY], FZ, pseudo_count=1e-9, origin_pseudo_count=1e9, observe_s=BIN)
    got = flat.rates(NOW, horizon_s=900.0, bin_s=BIN, recent_requests=seen)
    np.testing.assert_allclose(got[0], [[0, 8.0], [4.0, 0]], rtol=1e-6)


def test_the_shares_sum_to_the_forecast_volume_whatever_today_shows():
    f = LearnedForecast([HISTORY], FZ)
    rng = np.random.default_rng(3)
    for _ in range(20):
        z0, z1 = (int(x) for x in rng.integers(0, 30, size=2))
        now = float(rng.uniform(21 * BIN, 36 * BIN))
        seen = recent(z0, z1, now=now)
        got = f.rates(now, horizon_s=2700.0, bin_s=BIN, recent_requests=seen)
        assert (got >= 0).all()
        np.testing.assert_allclose(got.sum(axis=(1, 2)), 6.0 * f.level(now, seen))


def test_the_volume_is_smoothed_over_the_bins_the_history_sees():
    spiky = day({b: [(0, 2)] * (18 if b == 30 else 6) for b in range(20, 40)})
    f = LearnedForecast([spiky], FZ, volume_bins=4)
    # triangular weights 1, .8, .6, .4, .2 on each side: (18 + 6 * 4) / 5
    assert f.volume[30] == pytest.approx(8.4)
    # at the edge only the seen bins count: bin 20's neighbours before 05:00 are blind
    assert f.volume[20] == pytest.approx(6.0)
    assert f.volume[19] == 0.0
    raw = LearnedForecast([spiky], FZ, volume_bins=0)
    assert raw.volume[30] == pytest.approx(18.0)


def test_zone_pair_shares_are_pooled_over_neighbouring_bins_and_keep_each_bins_volume():
    # bin 30: only 0 -> 1 trips; bin 31: only 1 -> 0 trips; 6 requests each
    hist = day({30: [(0, 2)] * 6, 31: [(2, 0)] * 6})
    f = LearnedForecast([hist], FZ, window_bins=1)
    got = f.rates(30 * BIN, horizon_s=1800.0, bin_s=BIN, recent_requests=[])
    np.testing.assert_allclose(got.sum(axis=(1, 2)), [6.0, 6.0])  # the volume of each bin
    # weights 1 (own bin), 1/2 (neighbour): bin 30 is 2/3 of 0 -> 1 and 1/3 of 1 -> 0
    np.testing.assert_allclose(got[0], [[0, 4.0], [2.0, 0]])
    np.testing.assert_allclose(got[1], [[0, 2.0], [4.0, 0]])


def test_the_level_and_the_origin_factors_read_the_whole_last_hour_and_nothing_before():
    f = LearnedForecast([HISTORY], FZ, pseudo_count=1e-9, origin_pseudo_count=1e-9)
    assert f.observe_s == 3600.0
    # the history expects 24 requests in the hour (16 from zone 0, 8 from zone 1)
    spread = [req(1000 + i, NOW - 3599.0 + 150.0 * i, 0, 2) for i in range(24)]  # all zone 0
    assert f.level(NOW, spread) == pytest.approx(1.0)
    np.testing.assert_allclose(f.origin_factors(NOW, spread), [24 / 16, 0.0], atol=1e-6)
    # 12 of them an hour and more before now: they count nowhere
    older = [req(2000 + i, NOW - 3600.0 - 1.0 - i, 0, 2) for i in range(12)]
    assert f.level(NOW, spread[12:] + older) == pytest.approx(0.5)
    # the snapshot's window is the forecast's
    assert LearnedForecast([HISTORY], FZ).observe_s == RECENT_WINDOW_S


def test_where_the_history_is_blind_the_last_intervals_volume_is_spread_as_the_last_hour():
    f = LearnedForecast([HISTORY], FZ)
    myopic = MyopicForecast(FZ)
    for now in (0.0, 3600.0, 4 * 3600.0, 4.5 * 3600.0, 23.5 * 3600.0):  # history: 05:00-10:00
        # only the last interval holds requests: the myopic forecast
        seen = [req(1000, now - 300.0, 0, 2), req(1001, now - 200.0, 2, 3)]
        got = f.rates(now, horizon_s=1800.0, bin_s=BIN, recent_requests=seen)
        want = myopic.rates(now, horizon_s=1800.0, bin_s=BIN, recent_requests=seen)
        np.testing.assert_allclose(got, want)
        # six more earlier in the hour, zone 1 -> 1: they move the shares, not the volume
        earlier = [req(1100 + i, now - 3000.0 + i, 2, 3) for i in range(6)]
        got = f.rates(now, horizon_s=1800.0, bin_s=BIN, recent_requests=seen + earlier)
        np.testing.assert_allclose(got.sum(axis=(1, 2)), [2.0, 2.0])
        np.testing.assert_allclose(got[0], [[0, 2 / 8], [0, 2 * 7 / 8]])
        # requests before the hour count nowhere
        gone = [req(1200 + i, now - 3601.0 - i, 2, 3) for i in range(6)]
        np.testing.assert_allclose(
            f.rates(now, horizon_s=1800.0, bin_s=BIN, recent_requests=seen + gone), want
        )
    # 04:30: the first two bins are blind, the third (05:00) is not
    now = 4.5 * 3600.0
    seen = [req(1000, now - 300.0, 0, 2), req(1001, now - 200.0, 2, 3)]
    got = f.rates(now, horizon_s=2700.0, bin_s=BIN, recent_requests=seen)
    np.testing.assert_allclose(got[:2], [[[0, 1.0], [0, 1.0]]] * 2)
    assert got[2].sum() > 0 and got[2][1, 1] == 0.0


def test_requests_in_a_blind_part_of_the_last_interval_do_not_move_the_level():
    f = LearnedForecast([HISTORY], FZ)
    now = 20 * BIN  # 05:00: the last hour (04:00-05:00) is blind
    busy = [req(1000 + i, now - 100.0 - i, 0, 2) for i in range(40)]
    assert f.level(now, busy) == 1.0
    np.testing.assert_allclose(f.origin_factors(now, busy), [1.0, 1.0])
    got = f.rates(now, horizon_s=900.0, bin_s=BIN, recent_requests=busy)
    np.testing.assert_allclose(got[0], [[0, 4.0], [2.0, 0]])


def test_nothing_after_now_enters_the_forecast():
    rng = np.random.default_rng(7)

    def a_day(seed: int) -> list:
        r = np.random.default_rng(seed)
        nodes = r.integers(0, 4, size=(400, 2))
        times = np.sort(r.uniform(0.0, 86_400.0, size=400))
        pairs = zip(times, nodes, strict=True)
        return [req(i, float(t), int(o), int(d)) for i, (t, (o, d)) in enumerate(pairs)]

    history = [r for r in a_day(1) if r.time_s >= 5 * 3600.0]  # blind before 05:00
    today = a_day(2)
    f = make_forecast("learned", zoning=FZ, other_days=[history], requests=today)
    for now in [3600.0, 4.8 * 3600.0, *rng.uniform(0.0, 86_400.0, size=10)]:
        other = [r for r in today if r.time_s < now] + [
            r for r in a_day(int(now)) if r.time_s >= now
        ]
        # the whole day as the recent requests: only [now - 1 h, now) may count
        a = f.rates(float(now), horizon_s=2700.0, bin_s=BIN, recent_requests=today)
        b = f.rates(float(now), horizon_s=2700.0, bin_s=BIN, recent_requests=other)
        np.testing.assert_array_equal(a, b)
        # and today's requests given to make_forecast are not read
        g = make_forecast("learned", zoning=FZ, other_days=[history], requests=other)
        np.testing.assert_array_equal(
            a, g.rates(float(now), horizon_s=2700.0, bin_s=BIN, recent_requests=today)
        )


def test_the_forecast_is_deterministic():
    f = LearnedForecast([HISTORY], FZ)
    seen = recent(5, 3)
    a = f.rates(NOW, horizon_s=2700.0, bin_s=BIN, recent_requests=seen)
    b = LearnedForecast([HISTORY], FZ).rates(
        NOW, horizon_s=2700.0, bin_s=BIN, recent_requests=list(reversed(seen))
    )
    np.testing.assert_array_equal(a, b)


def test_bad_parameters_name_the_field():
    for kwargs, field in [
        ({"window_bins": -1}, "window_bins"),
        ({"volume_bins": -2}, "volume_bins"),
        ({"pseudo_count": 0.0}, "pseudo_count"),
        ({"origin_pseudo_count": -1.0}, "origin_pseudo_count"),
        ({"observe_s": 0.0}, "observe_s"),
        ({"observe_s": 600.0}, "observe_s"),
        ({"destination_pseudo_count": -1.0}, "destination_pseudo_count"),
        ({"destination_window_bins": -1}, "destination_window_bins"),
        (
            {"destination_window_bins": 4, "window_bins": 8, "destination_pseudo_count": 1.0},
            "destination_window_bins",
        ),
        ({"level_decay_s": 0.0}, "level_decay_s"),
    ]:
        with pytest.raises(ValueError, match=field):
            LearnedForecast([HISTORY], FZ, **kwargs)
    with pytest.raises(ValueError, match="history day"):
        LearnedForecast([], FZ)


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


def test_before_the_days_start_the_history_stands_in_for_the_unseen_part_of_the_windows():
    # the history sees 23:00-24:00 (the evening before the day's start) and 05:00-10:00
    late = day({b: [(0, 2)] * 4 + [(2, 0)] * 2 for b in range(92, 96)})
    f = LearnedForecast([late + HISTORY], FZ)
    # 00:00, nothing seen yet: the history's last interval and last hour speak alone
    got = f.rates(0.0, horizon_s=2700.0, bin_s=BIN, recent_requests=[])
    np.testing.assert_allclose(got, [[[0, 4.0], [2.0, 0]]] * 3)
    np.testing.assert_allclose(f.before_day_start(0.0, 900.0), [[0, 4.0], [2.0, 0]])
    # 00:30: the last interval is today's (2 requests zone 1 -> 1); the hour's first half is
    # the history's (8 zone 0 -> 1, 4 zone 1 -> 0), its second half today's
    now = 1800.0
    seen = [req(1000, now - 300.0, 2, 3), req(1001, now - 200.0, 2, 3)]
    got = f.rates(now, horizon_s=900.0, bin_s=BIN, recent_requests=seen)
    np.testing.assert_allclose(got[0], np.array([[0, 8.0], [4.0, 2.0]]) * (2.0 / 14.0))
    # 01:00 on: the windows lie after the day's start, the history's evening no longer counts
    for now in (3600.0, 4 * 3600.0):
        seen = [req(1000, now - 300.0, 2, 3)]
        np.testing.assert_array_equal(f.before_day_start(now, RECENT_WINDOW_S), np.zeros((2, 2)))
        got = f.rates(now, horizon_s=900.0, bin_s=BIN, recent_requests=seen)
        np.testing.assert_allclose(got[0], [[0, 0], [0, 1.0]])


def test_only_the_part_of_a_window_before_the_days_start_is_read_off_the_history():
    every_bin = LearnedForecast([day({b: [(0, 2)] * 4 + [(2, 0)] * 2 for b in range(96)})], FZ)
    # [-30 min, 30 min): the history's 23:30-24:00 (2 bins of 6), not its 00:00-00:30
    np.testing.assert_allclose(every_bin.before_day_start(1800.0, 3600.0), [[0, 8.0], [4.0, 0]])
    np.testing.assert_allclose(every_bin.before_day_start(900.0, 900.0), np.zeros((2, 2)))


def test_destinations_given_an_origin_are_shrunk_towards_a_wider_window():
    # zone 0 sends 3 requests to zone 1 in bin 30 and 6 to itself in bin 31
    hist = day({30: [(0, 2)] * 3, 31: [(0, 1)] * 6})

    def first_bins(a: float) -> np.ndarray:
        f = LearnedForecast(
            [hist],
            FZ,
            volume_bins=0,
            window_bins=0,
            destination_window_bins=1,
            destination_pseudo_count=a,
        )
        return f.rates(30 * BIN, horizon_s=1800.0, bin_s=BIN, recent_requests=[])

    # the wider window (weights 1, 1/2): bin 30's destinations of zone 0 are 3 and 3, bin 31's
    # 6 and 1.5; (n_bod + a Q(d | o)) / (n_bo + a) with a = 3, times each bin's volume
    np.testing.assert_allclose(first_bins(3.0), [[[0.75, 2.25], [0, 0]], [[5.6, 0.4], [0, 0]]])
    # a = 0: the bin's own destinations; a very large: the wider window's
    np.testing.assert_allclose(first_bins(0.0), [[[0, 3.0], [0, 0]], [[6.0, 0], [0, 0]]])
    np.testing.assert_allclose(
        first_bins(1e12), [[[1.5, 1.5], [0, 0]], [[4.8, 1.2], [0, 0]]], rtol=1e-9
    )


def test_the_destination_shrinkage_keeps_each_bins_volume_and_origin_shares():
    r = np.random.default_rng(11)
    for seed in range(5):
        g = np.random.default_rng(seed)
        n = int(g.integers(20, 300))
        nodes = g.integers(0, 4, size=(n, 2))
        times = g.uniform(5 * 3600.0, 86_400.0, size=n)
        hist = [
            req(i, float(t), int(o), int(d))
            for i, (t, (o, d)) in enumerate(zip(times, nodes, strict=True))
        ]
        window = int(r.integers(0, 6))
        raw = LearnedForecast([hist], FZ, window_bins=window, destination_pseudo_count=0.0)
        shrunk = LearnedForecast(
            [hist],
            FZ,
            window_bins=window,
            destination_window_bins=window + int(r.integers(0, 30)),
            destination_pseudo_count=float(r.uniform(0.1, 3000.0)),
        )
        a, b = raw.profile.counts, shrunk.profile.counts
        assert (b >= 0).all()
        np.testing.assert_allclose(b.sum(axis=2), a.sum(axis=2), atol=1e-9)  # per (bin, origin)
        np.testing.assert_allclose(b.sum(axis=(1, 2)), raw.volume, atol=1e-9)


def test_the_level_reverts_towards_one_over_the_horizon_with_a_decay_time():
    seen = recent(8, 4)  # twice the history's volume
    f = LearnedForecast([HISTORY], FZ, pseudo_count=1e-9, observe_s=BIN, level_decay_s=BIN)
    assert f.level(NOW, seen) == pytest.approx(2.0)
    got = f.rates(NOW, horizon_s=2700.0, bin_s=BIN, recent_requests=seen)
    want = 2.0 ** np.exp(-np.array([0.5, 1.5, 2.5]))  # L ** exp(-t / tau), t the bin's middle
    np.testing.assert_allclose(got.sum(axis=(1, 2)), 6.0 * want)
    assert 2.0 > want[0] > want[1] > want[2] > 1.0
    # by default the level holds over the whole horizon
    flat = LearnedForecast([HISTORY], FZ, pseudo_count=1e-9, observe_s=BIN)
    np.testing.assert_allclose(flat.horizon_levels(NOW, 3, BIN, seen), [2.0] * 3)
