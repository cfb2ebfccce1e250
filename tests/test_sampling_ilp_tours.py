"""The sampling ILP (paper §4.3, eq. 11–17) on hand-built sub-tours and samples, solved by both
methods (LP first, CP-SAT), with exact expectations; the rest of sampling is test_sampling.py."""

from __future__ import annotations

import numpy as np
import pytest

from repositioner.forward_sim import SampleOutcome
from repositioner.sampling_ilp import IlpInput, solve_sampling_ilp
from repositioner.sub_tours import SubTour
from services.domain import ServiceParams

PARAMS = ServiceParams()
PI = PARAMS.assignment_reward_s


# --- the ILP on hand-built tours -------------------------------------------------------------


def tour(u, zone, tau, *, end_zone=None, end_bin=9, value=-PI, k=0):
    return SubTour(
        vehicle=u,
        k=k,
        start_zone=zone,
        latest_start_s=tau,
        value_s=value,
        end_zone=zone if end_zone is None else end_zone,
        end_bin=end_bin,
        served=1,
    )


def outcome(tours, zones, gain=None):
    g = np.zeros((3, zones), dtype=np.int64)
    for (t, z), n in (gain or {}).items():
        g[t, z] = n
    return SampleOutcome(tours=tuple(tours), idle_gain=g, requests=0, pooled=0, hypothetical=0)


@pytest.fixture(params=["auto", "cp-sat"])
def ilp(request):
    """Solve hand-built samples (now = 0, three 900 s bins, γ = 0.5) with either method."""

    def solve(samples, c, idle):
        inp = IlpInput(
            now_s=0.0,
            bin_s=900.0,
            bins=3,
            gamma=0.5,
            zone_time_s=np.asarray(c, dtype=np.float64),
            idle_now=np.asarray(idle),
            samples=samples,
        )
        res = solve_sampling_ilp(inp, method=request.param)
        assert res.solver in ("", "lp" if request.param == "auto" else "cp-sat")
        return res

    return solve


def test_ilp_first_stage_moves_never_exceed_the_largest_sample_need(ilp):
    c = [[0, 300], [300, 0]]
    samples = [outcome([tour(u, 1, 600.0) for u in range(n)], 2) for n in (1, 3, 2)]
    res = ilp(samples, c, [5, 0])
    assert res.moves == {(0, 1): 3}
    assert res.status == "OPTIMAL" and not res.hit_time_limit


def test_ilp_never_chooses_a_tour_no_vehicle_reaches_in_time(ilp):
    c = [[0, 1000], [1000, 0]]
    res = ilp([outcome([tour(0, 1, 999.0)], 2)], c, [3, 0])
    assert (res.moves, res.served, res.status) == ({}, (), "EMPTY")


FAR = 5000.0


def test_ilp_zones_freed_in_different_bins_both_keep_their_vehicles(ilp):
    # X (0) frees a vehicle in bin 0, Y (1) in bin 1. X's vehicle serves a bin-1-only tour that
    # returns it to X in bin 1; at bin 2 both X and Y must still have a vehicle.
    c = [[0, FAR], [FAR, 0]]
    tours = [tour(0, 0, 910.0, end_bin=1), tour(1, 0, 1810.0), tour(2, 1, 1810.0)]
    res = ilp([outcome(tours, 2, gain={(0, 0): 1, (1, 1): 1})], c, [0, 0])
    assert res.served == ((0, 0, 0, 1, 0), (0, 1, 0, 2, 0), (0, 2, 0, 2, 1))


def test_ilp_a_tour_adds_its_vehicle_where_it_ends(ilp):
    # A (0) has one idle vehicle; tour u0 runs A -> C (2) in bin 0. Then C's tour u1 (only from C)
    # is served at bin 1, not A's more valuable u2 (which would need the vehicle back in A).
    c = [[0, FAR, FAR], [FAR, 0, FAR], [FAR, FAR, 0]]
    tours = [
        tour(0, 0, 10.0, end_zone=2, end_bin=0),
        tour(1, 2, 910.0),
        tour(2, 0, 910.0, value=-1.2 * PI),
    ]
    res = ilp([outcome(tours, 3)], c, [1, 0, 0])
    assert res.served == ((0, 0, 0, 0, 0), (0, 1, 0, 1, 2))
    assert res.moves == {}


def test_ilp_vehicles_sent_into_a_zone_count_there_later(ilp):
    # Sample 0 needs the A vehicle in B now; in sample 1 it sits in B unused and serves C at bin 1.
    c = [[0, 1000, 1100], [1000, 0, 100], [1100, 100, 0]]
    s0 = outcome([tour(0, 1, 1000.0)], 3)
    s1 = outcome([tour(0, 2, 1050.0)], 3)
    res = ilp([s0, s1], c, [1, 0, 0])
    assert res.moves == {(0, 1): 1}
    assert res.served == ((0, 0, 0, 0, 0), (1, 0, 0, 1, 1))
