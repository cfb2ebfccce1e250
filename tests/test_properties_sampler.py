"""Properties of the sampling repositioner's request sampler and of its samples' independence.

The sampler (`repositioner.forward_sim.sample_requests`) must draw, per forecast bin and zone
pair, a Poisson count with the forecast mean, a uniform time inside the bin and uniform access
nodes inside the two zones. The statistical checks use fixed seeds (so they are deterministic)
and tolerances of about five standard errors (so a correct sampler passes them with any seed
but a few in a million, and a biased one fails them). `run_samples` must give every sample its
own draws (`default_rng([seed, s])`) and the same draws for the same seed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from test_sampling import NOW, line_context, rates, snapshot

from repositioner import sampling
from repositioner.forward_sim import sample_requests
from repositioner.sampling import SamplingRepositioner, build_world, run_samples

# Zones: 0 = nodes 0-3, 1 = nodes 4-6, 2 = nodes 7-11 (sizes 4, 3, 5), 300 s apart.
X = [0, 20, 40, 60, 300, 320, 340, 600, 620, 640, 660, 680]
ZONES = [0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2]
CENTROIDS = [1, 5, 9]
LAMBDA = np.array(
    [
        [[0.0, 2.0, 0.3], [1.0, 0.0, 4.0], [0.0, 0.7, 1.5]],
        [[3.0, 0.0, 0.0], [0.5, 2.5, 0.0], [0.0, 0.0, 6.0]],
        [[0.0, 0.0, 1.2], [0.0, 0.0, 0.0], [2.2, 0.1, 0.0]],
    ]
)
BIN_S = 900.0


def world_of(lam: np.ndarray = LAMBDA):
    ctx = line_context(X, ZONES, CENTROIDS)
    forecast = rates(3, {}, bins=lam.shape[0])
    forecast.array[:] = lam
    return build_world(snapshot([]), forecast, ctx, horizon_s=lam.shape[0] * BIN_S, step_s=60.0)


def draws(world, reps: int, seed: int) -> list[list]:
    rng = np.random.default_rng(seed)
    return [sample_requests(world, rng, first_id=0) for _ in range(reps)]


def cell_of(world, r) -> tuple[int, int, int]:
    b = int((r.time_s - world.now_s) // world.bin_s)
    return b, int(world.zone_of_node[r.origin]), int(world.zone_of_node[r.destination])


@pytest.fixture(scope="module")
def drawn():
    world = world_of()
    return world, draws(world, 3000, seed=20260517)


def test_counts_per_bin_and_zone_pair_are_poisson_with_the_forecast_mean(drawn):
    world, samples = drawn
    reps = len(samples)
    counts = np.zeros((reps, *LAMBDA.shape))
    for i, sample in enumerate(samples):
        for r in sample:
            counts[(i, *cell_of(world, r))] += 1
    mean, var = counts.mean(axis=0), counts.var(axis=0, ddof=1)
    zero = LAMBDA == 0
    assert not counts[:, zero].any()  # no request where the forecast has none
    lam = LAMBDA[~zero]
    # mean: standard error sqrt(λ / n); variance of a Poisson sample: sqrt((λ + 2 λ²) / n)
    assert np.all(np.abs(mean[~zero] - lam) <= 5 * np.sqrt(lam / reps))
    assert np.all(np.abs(var[~zero] - lam) <= 5 * np.sqrt((lam + 2 * lam**2) / reps))
    # and the shape, not only two moments: P(count = 0) = exp(-λ)
    p0 = (counts[:, ~zero] == 0).mean(axis=0)
    e0 = np.exp(-lam)
    assert np.all(np.abs(p0 - e0) <= 5 * np.sqrt(e0 * (1 - e0) / reps))


def test_request_times_are_uniform_inside_their_bin(drawn):
    world, samples = drawn
    frac: dict[int, list[float]] = {0: [], 1: [], 2: []}
    for sample in samples:
        for r in sample:
            b = int((r.time_s - world.now_s) // world.bin_s)
            frac[b].append((r.time_s - world.now_s) / world.bin_s - b)
    for b, values in frac.items():
        assert len(values) > 1000
        assert stats.kstest(values, "uniform").pvalue > 1e-4, f"bin {b}"
    # sorted by time, as the forward simulation takes them
    assert all([r.time_s for r in s] == sorted(r.time_s for r in s) for s in samples[:50])


def test_nodes_are_uniform_access_nodes_of_the_sampled_zones(drawn):
    world, samples = drawn
    for end in ("origin", "destination"):
        seen = np.zeros(len(X), dtype=np.int64)
        for sample in samples:
            for r in sample:
                seen[getattr(r, end)] += 1
        for z, nodes in enumerate(world.zone_nodes):
            observed = seen[nodes]
            assert observed.sum() > 1000
            # every node of the zone equally likely (chi-square against the uniform)
            assert stats.chisquare(observed).pvalue > 1e-4, f"{end}s in zone {z}: {observed}"


def test_a_forecast_without_demand_samples_nothing():
    world = world_of(np.zeros((3, 3, 3)))
    assert all(s == [] for s in draws(world, 20, seed=1))


def _draws_of_each_sample(monkeypatch, world, *, seed: int, samples: int):
    """What every sample of `run_samples` draws (its forward simulation replaced by the draw)."""
    monkeypatch.setattr(
        sampling,
        "simulate_sample",
        lambda w, rng: tuple((r.time_s, r.origin, r.destination) for r in sample_requests(
            w, rng, first_id=0
        )),
    )  # fmt: skip
    return run_samples(world, seed=seed, samples=samples)


def test_every_sample_draws_its_own_requests_and_a_seed_repeats_them(monkeypatch):
    world = world_of()
    a = _draws_of_each_sample(monkeypatch, world, seed=42, samples=5)
    assert len(set(a)) == 5 and all(a)  # five samples, five different draws
    assert _draws_of_each_sample(monkeypatch, world, seed=42, samples=5) == a
    assert _draws_of_each_sample(monkeypatch, world, seed=43, samples=5) != a
    # a sample's draw depends on its index, not on how many samples there are
    assert _draws_of_each_sample(monkeypatch, world, seed=42, samples=2) == a[:2]


def test_samples_are_independent_draws(monkeypatch):
    # Sizes of samples 0 and 1 over many seeds: independent Poisson(Σλ) draws are uncorrelated
    # (standard error of the correlation 1 / sqrt(400) = 0.05) and equally spread.
    world = world_of()
    sizes = np.array(
        [
            [len(d) for d in _draws_of_each_sample(monkeypatch, world, seed=seed, samples=2)]
            for seed in range(400)
        ]
    )
    assert abs(np.corrcoef(sizes[:, 0], sizes[:, 1])[0, 1]) < 0.2
    assert np.mean(sizes[:, 0] != sizes[:, 1]) > 0.8


def test_a_plan_samples_differently_per_sample_and_identically_per_seed():
    ctx = line_context(X, ZONES, CENTROIDS)
    forecast = rates(3, {}, bins=3)
    forecast.array[:] = LAMBDA
    snap = snapshot([])
    rep = SamplingRepositioner(samples=4)
    one = rep.plan(snap, forecast, ctx, np.random.default_rng(8))
    again = rep.plan(snap, forecast, ctx, np.random.default_rng(8))
    assert len({s.tours for s in one.samples}) == 4
    assert [s.tours for s in one.samples] == [s.tours for s in again.samples]
    assert one.samples[0].requests > 0 and NOW == snap.now_s
