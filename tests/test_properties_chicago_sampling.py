"""The sampling repositioner inside a real simulation: a morning slice of the Chicago day.

It must serve more requests than no repositioning on the same slice, fleet and seed, and every
call's orders must respect the idle supply: only idle vehicles, each at most once, and no zone
sending more vehicles than it has idle (eq. 11 as executed, not only as modelled).
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from dispatcher.types import AssignmentConfig
from repositioner.forecasts import PerfectForecast
from repositioner.sampling import SamplingRepositioner
from services.scenario_build import ScenarioConfig, build_scenario
from simulator_client.run.embedded import run_embedded

pytestmark = pytest.mark.slow

START_S, END_S = 7 * 3600.0, 8 * 3600.0
FLEET = 60
SEED = 4


class Checked:
    """The sampling repositioner, recording each call's snapshot, ILP result and orders."""

    def __init__(self) -> None:
        self.inner = SamplingRepositioner()
        self.calls: list = []

    def __call__(self, snapshot, forecast, context, rng):
        result = self.inner.plan(snapshot, forecast, context, rng)
        self.calls.append((snapshot, result))
        return result.orders


@pytest.fixture(scope="module")
def chicago():
    return build_scenario(ScenarioConfig())


def run(scenario, repositioner):
    return run_embedded(
        scenario,
        fleet_size=FLEET,
        repositioner=repositioner,
        forecast=PerfectForecast(scenario.requests, scenario.zoning),
        assignment_config=AssignmentConfig(),
        start_s=START_S,
        end_s=END_S,
        seed=SEED,
        progress=False,
    )


def test_sampling_beats_no_repositioning_and_sends_only_idle_supply(chicago):
    checked = Checked()
    sampled = run(chicago, checked).kpis
    none = run(chicago, None).kpis
    assert sampled["requests"] == none["requests"] > 400
    # by a margin no seed gives by chance (measured: 232 vs 156 of 497, 239 vs 127 with seed 5)
    assert sampled["served"] > none["served"] + 0.05 * none["requests"]
    assert len(checked.calls) == 4  # 07:00, 07:15, 07:30, 07:45
    sent = 0
    zone_of_node = np.asarray(chicago.zoning.zone_of_node)
    for snapshot, result in checked.calls:
        idle = set(snapshot.idle)
        plans = {v.id: v for v in snapshot.vehicles}
        ids = [o.vehicle_id for o in result.orders]
        assert set(ids) <= idle and len(ids) == len(set(ids))
        # per zone: moves planned out of it, and orders given there, within its idle vehicles
        idle_per_zone = Counter(int(zone_of_node[plans[v].node]) for v in idle)
        out = Counter()
        for (o, _), n in result.ilp.moves.items():
            out[o] += n
        assert all(n <= result.idle_now[o] for o, n in out.items())
        given = Counter(int(zone_of_node[plans[v].node]) for v in ids)
        assert all(n <= idle_per_zone[z] for z, n in given.items())
        assert result.ilp.status in ("OPTIMAL", "EMPTY")
        sent += len(ids)
    assert sent > 0
