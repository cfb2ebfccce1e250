"""Sampling runs end to end with one and with two sample workers: the same run, to the bit."""

from __future__ import annotations

import numpy as np
import pytest
from test_sampling import PARAMS, line_context, rates, request

from dispatcher.types import AssignmentConfig
from repositioner.sampling import SamplingRepositioner, auto_workers, parse_workers
from services.scenario import Scenario
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import deterministic_kpis
from simulator_client.world.events import RepositioningStarted


def _scenario() -> Scenario:
    ctx = line_context(
        [0, 100, 200, 500, 600, 700, 1000, 1100, 1200], [0, 0, 0, 1, 1, 1, 2, 2, 2], [1, 4, 7]
    )
    rng = np.random.default_rng(3)
    trips = sorted(
        (float(rng.integers(0, 3000)), *map(int, rng.choice([3, 4, 5, 6, 7, 8], 2, replace=False)))
        for _ in range(40)
    )
    requests = tuple(request(ctx, i, t, o, d) for i, (t, o, d) in enumerate(trips))
    return Scenario("line", ctx.network, ctx.zoning, requests, PARAMS)


def _run(sc: Scenario, workers: int | str):
    forecast = rates(3, {(1, 1): 4.0, (2, 2): 3.0, (1, 2): 2.0, (2, 1): 2.0})
    return run_embedded(
        sc,
        fleet_size=4,
        repositioner=SamplingRepositioner(samples=3, workers=workers),
        forecast=forecast,
        assignment_config=AssignmentConfig(),
        start_s=0.0,
        end_s=3600.0,
        seed=2,
        progress=False,
    )


def test_a_sampling_run_has_the_same_events_and_kpis_with_one_and_two_workers():
    sc = _scenario()
    one, two = _run(sc, 1), _run(sc, 2)
    assert any(isinstance(e, RepositioningStarted) for e in one.events)  # the samples matter
    assert one.events == two.events
    assert deterministic_kpis(one.kpis) == deterministic_kpis(two.kpis)
    assert one.kpis["served"] > 0
    assert one.kpis["routing"] == "dense" and one.kpis["peak_memory_mb"] > 0


def test_workers_option_takes_a_count_or_auto():
    assert parse_workers("auto") == "auto"
    assert parse_workers("2") == 2 and parse_workers(3) == 3
    for bad in ("0", "-1", "two", "1.5", None):
        with pytest.raises(ValueError, match="workers"):
            parse_workers(bad)
    assert 1 <= auto_workers(3) <= 3
    assert auto_workers(1) == 1


def test_auto_runs_small_samples_here_and_slow_ones_on_workers(monkeypatch):
    """`workers="auto"` starts worker processes only when the first sample was slow; either way
    every sample's outcome is the one-process outcome."""
    from test_sampling import _three_zone_case

    import repositioner.sampling as sampling
    from repositioner.sampling import build_world, run_samples

    ctx, snap, forecast = _three_zone_case()
    world = build_world(snap, forecast, ctx, horizon_s=2700.0, step_s=60.0)
    serial = [o.tours for o in run_samples(world, seed=9, samples=3, workers=1)]
    pools: list[int] = []
    real_pool = sampling.ProcessPoolExecutor

    def counted_pool(*args, **kwargs):
        pools.append(kwargs["max_workers"])
        return real_pool(*args, **kwargs)

    monkeypatch.setattr(sampling, "ProcessPoolExecutor", counted_pool)
    monkeypatch.setattr(sampling, "auto_workers", lambda samples: samples)  # cores "free"
    monkeypatch.setattr(sampling, "PARALLEL_AFTER_S", float("inf"))  # every sample "fast"
    assert [o.tours for o in run_samples(world, seed=9, samples=3, workers="auto")] == serial
    assert pools == []
    monkeypatch.setattr(sampling, "PARALLEL_AFTER_S", 0.0)  # every sample "slow"
    assert [o.tours for o in run_samples(world, seed=9, samples=3, workers="auto")] == serial
    assert pools == [2]  # samples 1 and 2; sample 0 ran here
