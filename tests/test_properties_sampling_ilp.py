"""Properties of the two-stage sampling ILP (ALGORITHMS.md "Sampling", paper eq. 11-18).

Hand-built samples (now = 0, three bins of 900 s, γ = 0.5), solved by both methods (the LP with
its integrality check, and CP-SAT alone). `violations` re-counts, from the result alone and the
definition of A_sTo in ALGORITHMS.md, the vehicles each zone has in each bin of each sample: no
zone may send more than it has idle now (eq. 11), nor serve more tours in a later bin than the
vehicles it then has (the availability chain: tours end where they end, vehicles sent in count
there, en-route vehicles free up), nor serve a tour twice.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from test_sampling_ilp_tours import PI, outcome, tour

from repositioner.forward_sim import SampleOutcome
from repositioner.sampling_ilp import IlpInput, IlpResult, solve_sampling_ilp
from repositioner.sub_tours import SubTour

BIN_S = 900.0
BINS = 3
FAR = 5000.0


def problem(samples, c, idle) -> IlpInput:
    return IlpInput(
        now_s=0.0,
        bin_s=BIN_S,
        bins=BINS,
        gamma=0.5,
        zone_time_s=np.asarray(c, dtype=np.float64),
        idle_now=np.asarray(idle, dtype=np.int64),
        samples=tuple(samples),
    )


@pytest.fixture(params=["auto", "cp-sat"])
def method(request) -> str:
    return request.param


def solve(inp: IlpInput, method: str) -> IlpResult:
    res = solve_sampling_ilp(inp, method=method)  # type: ignore[arg-type]
    assert res.status in ("OPTIMAL", "EMPTY")
    return res


def violations(inp: IlpInput, res: IlpResult) -> list[str]:
    """Every way `res` uses a vehicle that ALGORITHMS.md's accounting says is not there."""
    bad = []
    z = len(inp.idle_now)
    idle = np.asarray(inp.idle_now, dtype=np.int64)
    out, into = np.zeros(z, np.int64), np.zeros(z, np.int64)
    for (o, d), n in res.moves.items():
        out[o] += n
        into[d] += n
        if o == d or n <= 0:
            bad.append(f"move {o}->{d} of {n}")
    for o in np.flatnonzero(out > idle):
        bad.append(f"zone {o} sends {out[o]} with {idle[o]} idle now (eq. 11)")
    for s, sample in enumerate(inp.samples):
        served = [(u, k, t, d) for s2, u, k, t, d in res.served if s2 == s]
        tours = {(tr.vehicle, tr.k): tr for tr in sample.tours}
        per_tour = Counter(u for u, _, _, _ in served)
        bad += [f"sample {s}: tour {u} served {n} times" for u, n in per_tour.items() if n > 1]
        chosen = [(tours[(u, k)], t, d) for u, k, t, d in served]
        for tr, t, d in chosen:
            if t * inp.bin_s + inp.zone_time_s[d, tr.start_zone] > tr.latest_start_s + 1e-9:
                bad.append(f"sample {s}: tour {tr.vehicle} reached too late from {d} at bin {t}")
        # bin 0: a tour started from d != o rides a first-stage move d -> o; from o, a stay
        at0 = Counter((d, tr.start_zone) for tr, t, d in chosen if t == 0)
        for (d, o), n in at0.items():
            have = res.moves.get((d, o), 0) if d != o else idle[o] - out[o]
            if n > have:
                bad.append(f"sample {s}: {n} tours from {d} into {o} at bin 0, {have} there")
        avail = idle - out + into
        for o in range(z):
            avail[o] -= sum(n for (_, oo), n in at0.items() if oo == o)
        for t in range(1, inp.bins):
            # what became free during bin t-1: en-route vehicles and the tours ending then
            avail += sample.idle_gain[t - 1]
            for tr, _, _ in chosen:
                if tr.end_bin == t - 1:
                    avail[tr.end_zone] += 1
            leaving = Counter(d for tr, tt, d in chosen if tt == t)
            for d, n in leaving.items():
                if n > avail[d]:
                    bad.append(f"sample {s}: {n} vehicles leave {d} at bin {t}, {avail[d]} there")
                avail[d] -= n
    return bad


# --- eq. 11: supply now ------------------------------------------------------------------------


def test_no_zone_sends_more_vehicles_than_it_has_idle_now(method):
    # A has 2 idle vehicles; B and C each offer two tours reachable only now (300 s away)
    c = [[0, 300, 300], [300, 0, 600], [300, 600, 0]]
    tours = [tour(0, 1, 400.0), tour(1, 1, 400.0), tour(2, 2, 400.0), tour(3, 2, 400.0)]
    inp = problem([outcome(tours, 3)], c, [2, 0, 0])
    res = solve(inp, method)
    assert sum(res.moves.values()) == 2 and len(res.served) == 2
    assert violations(inp, res) == []


def test_idle_vehicles_serve_tours_in_their_own_zone_within_their_number(method):
    tours = [tour(u, 0, 400.0) for u in range(3)]
    inp = problem([outcome(tours, 1)], [[0]], [2])
    res = solve(inp, method)
    assert res.moves == {} and len(res.served) == 2
    assert violations(inp, res) == []


# --- the availability chain (constraint 4) ----------------------------------------------------


def test_a_freed_vehicle_serves_one_tour_then_another_where_it_ended(method):
    # Nobody is idle now; an en-route vehicle frees up in B during bin 0. u0 (B, now only) has
    # no vehicle; u1 and u3 compete for the freed one at bin 1; u1 ends in C in bin 1, so the
    # vehicle serves u2 in C at bin 2 (C is 300 s from B: too far for u2 from B at bin 2).
    c = [[0, FAR, FAR], [FAR, 0, 300], [FAR, 300, 0]]
    tours = [
        tour(0, 1, 100.0),
        tour(1, 1, 1000.0, end_zone=2, end_bin=1),
        tour(2, 2, 1850.0),
        tour(3, 1, 1000.0, value=-0.9 * PI),
    ]
    inp = problem([outcome(tours, 3, gain={(0, 1): 1})], c, [0, 0, 0])
    res = solve(inp, method)
    assert res.served == ((0, 1, 0, 1, 1), (0, 2, 0, 2, 2))
    assert violations(inp, res) == []


def test_a_vehicle_serves_at_most_one_tour_per_bin_and_none_while_busy(method):
    # One idle vehicle in A; valuable A tours in every bin, each ending far away and late
    c = [[0, FAR], [FAR, 0]]
    tours = [tour(u, 0, 100.0 + 900.0 * t, end_zone=1, end_bin=5) for u, t in enumerate([0, 1, 2])]
    inp = problem([outcome(tours, 2)], c, [1, 0])
    res = solve(inp, method)
    assert len(res.served) == 1
    assert violations(inp, res) == []


def random_samples(rng: np.random.Generator, zones: int) -> tuple[list[SampleOutcome], list, list]:
    c = rng.uniform(100.0, 1200.0, (zones, zones)).round()
    c = np.minimum(c, c.T)
    np.fill_diagonal(c, 0.0)
    idle = rng.integers(0, 3, zones)
    samples = []
    for _ in range(int(rng.integers(1, 4))):
        tours: list[SubTour] = []
        for u in range(int(rng.integers(2, 9))):
            start = float(rng.uniform(0.0, 2700.0))
            tours.append(
                SubTour(
                    vehicle=u,
                    k=0,
                    start_zone=int(rng.integers(zones)),
                    latest_start_s=start + float(rng.uniform(0.0, 1500.0)),
                    value_s=-float(rng.uniform(0.1, 2.0)) * PI,
                    end_zone=int(rng.integers(zones)),
                    end_bin=int(rng.integers(0, BINS + 1)),
                    served=1,
                )
            )
            if rng.random() < 0.3:  # a suffix of the same tour, later and elsewhere
                first = tours[-1]
                tours.append(
                    SubTour(
                        vehicle=u,
                        k=1,
                        start_zone=int(rng.integers(zones)),
                        latest_start_s=first.latest_start_s + 600.0,
                        value_s=first.value_s / 2,
                        end_zone=first.end_zone,
                        end_bin=first.end_bin,
                        served=1,
                    )
                )
        gain = np.zeros((BINS, zones), dtype=np.int64)
        for _ in range(int(rng.integers(0, 3))):
            gain[int(rng.integers(BINS)), int(rng.integers(zones))] += 1
        samples.append(SampleOutcome(tuple(tours), gain, 0, 0, 0))
    return samples, c.tolist(), idle.tolist()


@pytest.mark.parametrize("seed", range(40))
def test_random_problems_never_use_a_vehicle_that_is_not_there(seed):
    rng = np.random.default_rng(seed)
    samples, c, idle = random_samples(rng, zones=int(rng.integers(2, 5)))
    inp = problem(samples, c, idle)
    auto, cp = solve(inp, "auto"), solve(inp, "cp-sat")
    assert violations(inp, auto) == [] and violations(inp, cp) == []
    assert auto.objective_s == pytest.approx(cp.objective_s, abs=0.02)


def test_random_problems_bind_the_supply():
    # The random check above means something only if vehicles are short: tours go unserved.
    short = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        samples, c, idle = random_samples(rng, zones=int(rng.integers(2, 5)))
        res = solve(problem(samples, c, idle), "auto")
        reachable = sum(len(s.tours) for s in samples)
        short += len(res.served) < reachable
    assert short >= 30


# --- the cost of moves: sign and discount ------------------------------------------------------


def test_the_cheaper_first_stage_move_wins(method):
    # one idle vehicle in A; equal tours in B (300 s) and C (600 s), reachable only now
    c = [[0, 300, 600], [300, 0, 900], [600, 900, 0]]
    inp = problem([outcome([tour(0, 1, 700.0), tour(1, 2, 700.0)], 3)], c, [1, 0, 0])
    res = solve(inp, method)
    assert res.moves == {(0, 1): 1}
    assert res.objective_s == pytest.approx(300.0 - PI)


def test_the_cheaper_future_move_wins(method):
    # A vehicle frees up in A during bin 0; equal tours in B (300 s) and C (600 s), reachable
    # from A at bin 1 only: the future move to B is the cheaper one.
    c = [[0, 300, 600], [300, 0, 900], [600, 900, 0]]
    tours = [tour(0, 1, 1300.0), tour(1, 2, 1600.0)]
    inp = problem([outcome(tours, 3, gain={(0, 0): 1})], c, [0, 0, 0])
    res = solve(inp, method)
    assert res.moves == {} and res.served == ((0, 0, 0, 1, 0),)
    assert res.objective_s == pytest.approx(0.5 * (300.0 - PI))


def test_a_future_move_costs_its_discounted_time(method):
    # A vehicle frees up in A during bin 0. At bin 1 it can serve X in B (600 s away, value
    # -2000 s) or Y in A (no drive, value -1200 s). Discounted by γ = 0.5, X costs
    # 0.5 (600 - 2000) = -700 and Y 0.5 (-1200) = -600: X wins. Undiscounted, the drive to B
    # would cost 600 - 1000 = -400 and Y would win.
    c = [[0, 600], [600, 0]]
    tours = [tour(0, 1, 1600.0, value=-2000.0), tour(1, 0, 1000.0, value=-1200.0)]
    inp = problem([outcome(tours, 2, gain={(0, 0): 1})], c, [0, 0])
    res = solve(inp, method)
    assert res.served == ((0, 0, 0, 1, 0),)
    assert res.objective_s == pytest.approx(-700.0)


def test_a_sample_average_weighs_each_sample_once(method):
    # Two samples: one needs the A vehicle in B, the other in C; the move pays off only where
    # the average gain beats the move's full (first-stage) cost.
    c = [[0, 300, 300], [300, 0, 600], [300, 600, 0]]
    s0 = outcome([tour(0, 1, 400.0, value=-500.0)], 3)
    s1 = outcome([tour(0, 2, 400.0, value=-700.0)], 3)
    res = solve(problem([s0, s1], c, [1, 0, 0]), method)
    # to B: 300 - 500 / 2 = 50 > 0; to C: 300 - 700 / 2 = -50 < 0: C, and only C
    assert res.moves == {(0, 2): 1}
    assert res.objective_s == pytest.approx(-50.0)
