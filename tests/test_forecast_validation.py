"""The validation tools of the learned forecast: a Poisson split of one day into two halves, and
the error measure with squared errors beside the absolute ones."""

from __future__ import annotations

import numpy as np
from test_forecast_learned import HISTORY, day
from test_repositioning_simple import FZ

from repositioner.forecast_error import forecast_errors, forecast_mae
from repositioner.forecast_learned import LearnedForecast
from repositioner.forecast_validation import poisson_halves
from repositioner.forecasts import MyopicForecast, PerfectForecast


def test_the_halves_split_the_day_into_two_disjoint_parts_drawn_from_the_seed():
    a, b = poisson_halves(HISTORY, 5)
    assert sorted(r.id for r in a + b) == sorted(r.id for r in HISTORY)
    assert not {r.id for r in a} & {r.id for r in b}
    assert 0.3 < len(a) / len(HISTORY) < 0.7  # 120 requests at probability 1/2
    assert poisson_halves(HISTORY, 5) == (a, b)
    assert poisson_halves(HISTORY, 6) != (a, b)


def test_the_errors_of_a_hand_worked_case_absolute_and_squared():
    # zone 0 -> 1 twice, zone 1 -> 0 and zone 0 -> 0 once a bin
    today = day({b: [(0, 2)] * 2 + [(2, 0), (0, 1)] for b in range(24, 40)})
    maes = forecast_mae(MyopicForecast(FZ), today, FZ, start_s=6 * 3600.0)
    assert sorted(maes) == ["origin", "pair", "total"] and maes["pair"] > 0
    assert forecast_errors(PerfectForecast(today, FZ), today, FZ)["pair_mse"] == 0.0
    # the history's [[0, 4], [2, 0]] a bin against today's [[1, 2], [1, 0]]: pair errors -1, 2,
    # 1, 0 (absolute 1, squared 1.5), origin errors 1 and 1, total 2; in 06:00-09:15, where both
    # see every bin of the horizon
    f = LearnedForecast([HISTORY], FZ, pseudo_count=1e9, origin_pseudo_count=1e9)
    got = forecast_errors(f, today, FZ, start_s=6 * 3600.0, end_s=9.25 * 3600.0)
    np.testing.assert_allclose(
        [got["pair"], got["pair_mse"], got["origin"], got["origin_mse"], got["total"]],
        [1.0, 1.5, 1.0, 1.0, 2.0],
        rtol=1e-6,
    )
