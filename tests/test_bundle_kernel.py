"""Properties of the compiled V2RB enumeration (`dispatcher.bundle_kernel` via `fleet_bundles`).

Random fleets on a 5 × 5 grid (60 s links, boarding 30 s): idle vehicles, vehicles with an
assigned, unpicked request, vehicles with a request on board; both reassignment modes.
"""

from __future__ import annotations

import random
from dataclasses import replace

import pytest
from test_dispatcher import grid, line, req

from dispatcher.bundles import Shareability, candidate_requests, fleet_bundles, vehicle_bundles
from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import (
    Timing,
    best_insertion,
    check,
    dropoff_stop,
    end_time_s,
    pickup_stop,
)

P = ServiceParams()
SIDE = 5


def trip_nodes(rng: random.Random) -> tuple[int, int]:
    o = rng.randrange(SIDE * SIDE)
    d = rng.choice([x for x in range(SIDE * SIDE) if x != o])
    return o, d


def random_batch(seed: int, tm: Timing, *, reassign: bool):
    """(vehicles, their candidates, every request) of a random batch."""
    rng = random.Random(seed)
    requests: dict[RequestId, Request] = {}
    vehicles = []
    next_id = 100
    for vid in range(6):
        node, t0 = rng.randrange(SIDE * SIDE), rng.uniform(0.0, 60.0)
        v = VehiclePlan(VehicleId(vid), NodeId(node), t0, 4)
        kind = rng.choice(("idle", "assigned", "onboard"))
        if kind == "onboard":
            d = rng.choice([x for x in range(SIDE * SIDE) if x != node])
            r = req(next_id, 0.0, node, d, tm)
            deadline = t0 + r.max_ride_time_s
            v = VehiclePlan(v.id, v.node, t0, 4, (r.id,), {r.id: deadline}, (dropoff_stop(r),))
            requests[r.id], next_id = r, next_id + 1
        elif kind == "assigned":
            o, d = trip_nodes(rng)
            r = req(next_id, t0, o, d, tm)
            ins = best_insertion(v, (), r, requests, tm)
            if ins is not None:
                v = VehiclePlan(v.id, v.node, t0, 4, schedule=ins.schedule)
                requests[r.id] = r
            next_id += 1
        vehicles.append(v)
    new = []
    for rid in range(8):
        o, d = trip_nodes(rng)
        new.append(req(rid, rng.uniform(0.0, 120.0), o, d, tm))
    requests.update({r.id: r for r in new})
    pool = list(new)
    candidates = []
    for v in vehicles:
        unpicked = [requests[s.request_id] for s in v.schedule if s.is_pickup]
        always = unpicked if reassign else []
        if reassign:
            pool_v = sorted(pool + unpicked, key=lambda r: r.id)
        else:
            pool_v = pool
        candidates.append(candidate_requests(v, pool_v, tm, limit=5, always=always))
    return vehicles, candidates, requests


def summary(vb):
    return (
        vb.vehicle_id,
        vb.mandatory_ids,
        vb.cap_hit,
        [
            (b.request_ids, b.optional_ids, b.end_s, b.objective_s, b.is_current, b.schedules)
            for b in vb.bundles
        ],
    )


@pytest.mark.parametrize("reassign", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_a_fleet_enumerated_at_once_equals_each_vehicle_alone(seed: int, reassign: bool):
    tm = grid(SIDE)
    vehicles, candidates, requests = random_batch(seed, tm, reassign=reassign)
    kw = dict(requests=requests, timing=tm, params=P, reassign_unpicked=reassign)
    share_fleet = Shareability(tm, capacity_seats=4)
    fleet = fleet_bundles(vehicles, candidates, shareability=share_fleet, **kw)
    share_one = Shareability(tm, capacity_seats=4)
    alone = [
        vehicle_bundles(v, c, shareability=share_one, **kw)
        for v, c in zip(vehicles, candidates, strict=True)
    ]
    assert [summary(vb) for vb in fleet] == [summary(vb) for vb in alone]
    assert share_fleet.shareable_pairs == share_one.shareable_pairs


def grid_bundles(seed: int, reassign: bool):
    """`random_batch`'s fleet on the grid city, enumerated: (timing, vehicles, requests, bundles
    per vehicle)."""
    tm = grid(SIDE)
    vehicles, candidates, requests = random_batch(seed, tm, reassign=reassign)
    share = Shareability(tm, capacity_seats=4)
    per_vehicle = fleet_bundles(
        vehicles, candidates, requests=requests, timing=tm, params=P, shareability=share,
        reassign_unpicked=reassign,
    )  # fmt: skip
    return tm, vehicles, requests, per_vehicle


@pytest.mark.parametrize("reassign", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_every_kept_schedule_is_feasible_distinct_and_ranked(seed: int, reassign: bool):
    tm, vehicles, requests, per_vehicle = grid_bundles(seed, reassign)
    grown = 0
    for v, vb in zip(vehicles, per_vehicle, strict=True):
        assert vb.bundles[0].is_current and v.schedule in vb.bundles[0].schedules
        for b in vb.bundles:
            ends = [end_time_s(v, s, requests, tm) for s in b.schedules]
            assert len(set(b.schedules)) == len(b.schedules)
            assert ends == sorted(ends) and b.end_s == ends[0]
            assert b.objective_s == (b.end_s - v.time_s) - P.assignment_reward_s * len(
                b.request_ids
            )
            for s in b.schedules:
                assert check(v, s, requests, tm) is None
                assert {x.request_id for x in s} | set(v.onboard) == set(b.request_ids)
            grown += len(b.optional_ids) > 1
    assert grown > 0  # the instances do pool requests


def test_unchanged_says_whether_a_bundles_schedule_is_the_vehicles():
    """`Bundle.unchanged` (from the kernel's arrays) is `schedule == vehicle.schedule`, and the
    columns answer `VehicleBundles.unchanged` / `has_choice` as the bundles do."""
    seen = set()
    for seed in range(8):
        for reassign in (False, True):
            _tm, vehicles, _requests, per_vehicle = grid_bundles(seed, reassign)
            for v, vb in zip(vehicles, per_vehicle, strict=True):
                # read from the columns before any bundle is made, then from the bundles
                lazy = [vb.unchanged(m) for m in range(len(vb.bundles))], vb.has_choice()
                counts = [vb.bundles.optional_count(q) for q in range(len(vb.bundles))]
                assert counts == [len(b.optional_ids) for b in vb.bundles]
                made = replace(vb, bundles=tuple(vb.bundles))
                assert lazy == ([made.unchanged(m) for m in range(len(vb.bundles))],
                                made.has_choice())  # fmt: skip
                assert made.has_choice() == (
                    len(vb.bundles) > 1 or bool(vb.bundles[0].optional_ids)
                )
                for b in vb.bundles:
                    assert b.unchanged == (b.schedule == v.schedule)
                seen.add((bool(v.schedule), vb.bundles[0].unchanged))
    assert seen == {(False, True), (True, True)}
    # a current schedule in a poor order: with reassignment the current bundle's best schedule
    # is another one (changed), without it the schedule as given
    tm = line(12, link_s=10.0)
    far, near = req(1, 0.0, 5, 6, tm), req(2, 0.0, 1, 2, tm)
    poor = (pickup_stop(far), dropoff_stop(far), pickup_stop(near), dropoff_stop(near))
    v = VehiclePlan(VehicleId(1), NodeId(0), 0.0, 4, schedule=poor)
    assert check(v, poor, {1: far, 2: near}, tm) is None
    for reassign, candidates in ((True, [near, far]), (False, [])):
        (vb,) = fleet_bundles(
            [v], [candidates], requests={1: far, 2: near}, timing=tm, params=P,
            shareability=Shareability(tm, capacity_seats=4), reassign_unpicked=reassign,
        )  # fmt: skip
        assert vb.bundles[0].unchanged == (vb.bundles[0].schedule == poor) == (not reassign)
