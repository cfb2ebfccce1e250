"""Choosing the learned forecast's parameters without the day the case study scores.

Two validations, neither reads 2022-05-17's requests when the forecast is fitted on 2022-05-16:
- `poisson_halves`: one day's requests go at random to half A or half B; fitted on A, scored on
  B and back. Both halves share the day's rates, so it judges how the history is smoothed (the
  widths, the destination shrinkage), not how much two days differ (the level corrections: on
  it the best correction is none);
- the reverse direction: fitted on the other day (2022-05-17), scored on the history day
  (2022-05-16). Two different days, as in the case study, so it judges the level corrections.

Both are scored by `repositioner.forecast_error.forecast_errors` (absolute and squared errors).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.domain import Request


def poisson_halves(requests: Sequence[Request], seed: int) -> tuple[list[Request], list[Request]]:
    """Each request to half A or half B with probability 1/2 (a Poisson process thinned)."""
    u = np.random.default_rng(seed).random(len(requests))
    return (
        [r for r, x in zip(requests, u, strict=True) if x < 0.5],
        [r for r, x in zip(requests, u, strict=True) if x >= 0.5],
    )
