"""kpis.json's `solver` block: each shortcut is counted where it happens and reaches the block,
embedded and through the services' orders stream; the run's summary warns when any is non-zero."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest
from test_dispatcher import _city, batch, line, req, veh
from test_sampling import TWO_ZONES, line_context, plan, rates, snapshot
from test_sampling_ilp_tours import outcome, tour
from tiny_world import line_network, make_request, one_zone

from dispatcher.bundles import candidate_requests
from dispatcher.candidates import capped_candidate_lists
from dispatcher.types import AssignmentConfig
from repositioner import zone_lp
from repositioner.base import call_counted
from repositioner.registry import make_repositioner
from repositioner.sampling_ilp import IlpInput, solve_sampling_ilp
from repositioner.simple import Hor, NoRepositioning
from services.domain import ServiceParams
from services.scenario import Scenario
from services.solver_counts import SOLVER_KEYS, empty_block, merge, warning_line
from simulator_client.run.embedded import run_embedded
from simulator_client.run.simulate import write_and_show

P = ServiceParams()


# --- the assignment ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(30))
def test_the_candidate_cap_is_seen_exactly_and_changes_nothing(seed):
    rnd = random.Random(seed)
    tm = line(12)
    pool = [req(i, float(rnd.randrange(0, 300)), rnd.randrange(12), 11, tm) for i in range(9)]
    pool = [r for r in pool if r.origin != r.destination]
    always = pool[:2] if seed % 2 else []
    v = veh(1, rnd.randrange(12))
    limit = rnd.randrange(0, 8)
    (got,), (bound,) = capped_candidate_lists([v], pool, tm, limit=limit, always=[always])
    assert got == candidate_requests(v, pool, tm, limit=limit, always=always)
    unlimited = candidate_requests(v, pool, tm, limit=100, always=always)
    assert bound == (len(unlimited) > max(limit, len(always)))


def test_a_batch_counts_the_vehicles_whose_caps_bound():
    tm = line(10)
    new = [req(i, 0.0, 1, 5, tm) for i in range(1, 4)]  # three requests one vehicle reaches
    capped = batch([veh(1, 0), veh(2, 9)], new, tm, AssignmentConfig(max_candidate_requests=2))
    assert capped.stats.solver_counts()["candidate_cap_vehicles"] == 1
    bundles = batch([veh(1, 0)], new, tm, AssignmentConfig(max_bundles_per_vehicle=2))
    assert bundles.stats.solver_counts()["bundle_cap_vehicles"] == 1
    free = batch([veh(1, 0), veh(2, 9)], new, tm).stats.solver_counts()
    assert free == {
        "assignment_ilps": 1, "assignment_time_limit": 0, "assignment_feasible": 0,
        "assignment_unknown": 0, "bundle_cap_vehicles": 0, "candidate_cap_vehicles": 0,
    }  # fmt: skip


def test_a_batch_that_hits_the_time_limit_is_counted():
    tm, fleet, old, new = _city()
    res = batch(fleet, new, tm, AssignmentConfig(ilp_time_limit_s=0.0), old=old, now=60.0)
    counts = res.stats.solver_counts()
    assert counts["assignment_time_limit"] == 1 and counts["assignment_unknown"] == 1
    assert batch(fleet, [], tm, old=old).stats.solver_counts()["assignment_ilps"] == 0


# --- the repositioning models ------------------------------------------------------------------


def test_sampling_ilps_are_counted_by_how_they_were_solved():
    inp = IlpInput(
        now_s=0.0, bin_s=900.0, bins=3, gamma=0.5,
        zone_time_s=np.array([[0.0, 300.0], [300.0, 0.0]]), idle_now=np.array([2, 0]),
        samples=(outcome([tour(0, 1, 600.0), tour(1, 1, 600.0)], 2),),
    )  # fmt: skip
    assert solve_sampling_ilp(inp).solver_counts() == {
        "sampling_ilps": 1, "sampling_lp_integral": 1, "sampling_cp_sat_optimal": 0,
        "sampling_cp_sat_feasible": 0, "sampling_unsolved": 0,
    }  # fmt: skip
    cp = solve_sampling_ilp(inp, method="cp-sat").solver_counts()
    assert cp["sampling_cp_sat_optimal"] == 1 and cp["sampling_lp_integral"] == 0
    empty = IlpInput(0.0, 900.0, 3, 0.5, np.zeros((2, 2)), np.array([1, 0]), (outcome([], 2),))
    assert solve_sampling_ilp(empty).solver_counts() == {}


def test_the_sampling_repositioner_reports_its_counts_with_its_orders():
    ctx = line_context(*TWO_ZONES)
    snap = snapshot([plan(1, 0), plan(2, 2)], idle=(1, 2))
    rep = make_repositioner("sampling")
    orders, counts = call_counted(
        rep, snap, rates(2, {(1, 1): 20.0}), ctx, np.random.default_rng(7)
    )
    assert orders == rep(snap, rates(2, {(1, 1): 20.0}), ctx, np.random.default_rng(7))
    assert counts["sampling_ilps"] == 1 and counts["sampling_unsolved"] == 0
    assert call_counted(NoRepositioning(), snap, None, ctx, np.random.default_rng(7)) == ([], {})


def test_hor_is_solved_to_proven_optimality_or_its_stated_gap():
    cost = np.array([[0, 300, 900], [300, 0, 600], [900, 600, 0]], dtype=float)
    sol = zone_lp.hor_solve(
        cost, np.array([5, 0, 0]), np.array([0.0, 20.0, 10.0]),
        horizon_s=1800.0, mu=0.1, epsilon_per_s=1e-6,
    )  # fmt: skip
    assert sol.status == "optimal" and sol.gap <= 1e-9
    assert sol.solver_counts() == {
        "hor_solves": 1, "hor_stopped_at_gap": 0, "hor_time_limit": 0, "hor_unsolved": 0,
        "hor_gap_max": sol.gap,
    }  # fmt: skip
    # a loose stated gap on a larger problem: SCIP may stop before proving, never beyond it
    rng = np.random.default_rng(3)
    z = 14
    big = rng.uniform(60.0, 1700.0, (z, z))
    big = np.minimum(big, big.T)
    np.fill_diagonal(big, 0.0)
    loose = zone_lp.hor_solve(
        big, rng.integers(0, 4, z), rng.uniform(0.0, 30.0, z),
        horizon_s=1800.0, mu=0.1, epsilon_per_s=1e-6, mip_gap=0.2,
    )  # fmt: skip
    assert loose.status in ("optimal", "gap") and loose.gap <= 0.2
    assert (loose.status == "gap") == (loose.gap > 1e-9)
    with pytest.raises(ValueError, match="mip_gap"):
        Hor(mip_gap=1.5)(
            snapshot([plan(1, 0)], idle=(1,)), rates(2, {}), line_context(*TWO_ZONES),
            np.random.default_rng(0),
        )  # fmt: skip


# --- the block, embedded and through the orders stream -----------------------------------------


def tiny_run(repositioner, **kw):
    net = line_network(8)
    zoning = one_zone(net, zones=2)
    requests = tuple(make_request(i, 30.0 * i, i % 4, 7 - i % 4, net, P) for i in range(30))
    sc = Scenario(name="line", network=net, zoning=zoning, requests=requests, params=P)
    from repositioner.forecasts import PerfectForecast

    return run_embedded(
        sc, fleet_size=2, repositioner=repositioner,
        forecast=PerfectForecast(requests, zoning), assignment_config=AssignmentConfig(**kw),
        start_s=0.0, end_s=900.0, seed=1, repositioning_interval_s=300.0, progress=False,
    )  # fmt: skip


def test_an_embedded_run_sums_every_count_into_its_solver_block():
    kpis = tiny_run(make_repositioner("hor", mu=1.0), max_candidate_requests=1).kpis
    solver = kpis["solver"]
    assert tuple(solver) == SOLVER_KEYS
    assert solver["assignment_ilps"] > 0 and solver["candidate_cap_vehicles"] > 0
    assert solver["hor_solves"] >= 1  # ticks at 0, 300, 600 s with idle vehicles
    assert tiny_run(None).kpis["solver"]["hor_solves"] == 0


def test_the_workers_counts_travel_with_its_orders(store):
    from services.state.records import OrderRecord

    counts = {"hor_solves": 1, "hor_stopped_at_gap": 1, "hor_gap_max": 0.0042}
    assert store.push_orders(0, [OrderRecord(1, 5)], solver=counts)
    assert store.push_orders(1, [])
    first, second = store.read_orders()
    assert first.solver == counts and first.orders == (OrderRecord(1, 5),)
    assert second.solver == {}
    with pytest.raises(ValueError, match="hor_gap_max"):
        store.push_orders(2, [], solver={"hor_gap_max": float("nan")})


def test_the_summary_warns_of_every_shortcut(tmp_path, capsys):
    assert warning_line(empty_block()) is None and warning_line(None) is None
    block = merge(empty_block(), {"assignment_ilps": 9, "bundle_cap_vehicles": 2})
    merge(block, {"hor_solves": 1, "hor_stopped_at_gap": 1, "hor_gap_max": 0.004})
    merge(block, {"hor_solves": 1, "hor_gap_max": 0.001})
    assert block["hor_gap_max"] == 0.004 and block["hor_solves"] == 2
    line_ = warning_line(block)
    assert line_ == (
        "warning: solver shortcuts in this run (kpis.json 'solver'): bundle_cap_vehicles=2, "
        "hor_stopped_at_gap=1, hor_gap_max=0.004"
    )
    with pytest.raises(KeyError, match="no_such_count"):
        merge(empty_block(), {"no_such_count": 1})
    result = tiny_run(None, max_candidate_requests=1)
    assert write_and_show(result, tmp_path / "run", as_json=False) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1].startswith("warning: solver shortcuts") and "candidate_cap_vehicles=" in out[-1]
    written = json.loads((tmp_path / "run" / "kpis.json").read_text())
    assert written["solver"] == result.kpis["solver"]
    write_and_show(tiny_run(None), tmp_path / "clean", as_json=True)
    assert "warning" not in capsys.readouterr().err


def test_the_dispatcher_answers_with_the_workers_counts_as_the_embedded_run_counts(store):
    from dispatch_harness import CoreApi, play, random_trips, tiny_scenario

    from dispatcher.service import DispatcherCore
    from repositioner.forecasts import PerfectForecast
    from repositioner.worker import RepositionerWorker

    end_s, interval_s = 1800.0, 300.0
    sc = tiny_scenario(12, random_trips(30, 12, seed=11, until_s=end_s), zones=3)
    forecast = PerfectForecast(sc.requests, sc.zoning)
    hor = Hor(mu=1.0)
    worker = RepositionerWorker(
        store, sc, algorithm=hor, forecast=forecast, seed=7, start_s=0.0, end_s=end_s,
        interval_s=interval_s,
    )  # fmt: skip

    def run_the_tick(tick: int, timeout_s: float) -> bool:
        worker.run_tick(tick)
        return True

    core = DispatcherCore(
        store, sc, assignment_config=AssignmentConfig(), start_s=0.0, end_s=end_s,
        repositioning_interval_s=interval_s, wait_for_ack=run_the_tick,
    )  # fmt: skip
    per_tick = round(interval_s / sc.params.batch_interval_s)
    got = play(sc, CoreApi(core), fleet=3, seed=7, start_s=0.0, end_s=end_s,
               ticks=lambda k, t: k % per_tick == 0 and t < end_s)  # fmt: skip
    expected = run_embedded(
        sc, fleet_size=3, repositioner=hor, forecast=forecast,
        assignment_config=AssignmentConfig(), start_s=0.0, end_s=end_s, seed=7,
        repositioning_interval_s=interval_s, progress=False,
    )  # fmt: skip
    assert got.events == expected.events
    assert got.kpis["solver"] == expected.kpis["solver"]
    assert expected.kpis["solver"]["hor_solves"] > 0
