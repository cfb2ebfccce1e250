"""The candidate table of a whole fleet (`dispatcher.candidates`, vectorised) against the rule
it implements, written out one vehicle and one request at a time."""

from __future__ import annotations

import random

import pytest
from test_dispatcher import line, req, veh

from dispatcher.bundles import reach_s
from dispatcher.candidates import capped_candidate_lists
from services.schedules import TIME_EPS_S


def reference(vehicle, pool, tm, limit, always):
    """The `limit` nearest reachable requests (by arrival, ties by id) plus `always`, by id;
    and whether the cap left a reachable one out."""
    keep = {r.id: r for r in always}
    reachable = [
        r for r in pool
        if r.id not in keep and reach_s(vehicle, r, tm) <= r.latest_pickup_s + TIME_EPS_S
    ]  # fmt: skip
    reachable.sort(key=lambda r: (reach_s(vehicle, r, tm), r.id))
    room = max(0, limit - len(keep))
    for r in reachable[:room]:
        keep[r.id] = r
    return tuple(keep[rid] for rid in sorted(keep)), len(reachable) > room


@pytest.mark.parametrize("seed", range(40))
def test_the_fleet_table_is_the_rule_vehicle_by_vehicle(seed):
    rnd = random.Random(seed)
    tm = line(15, link_s=60.0)  # whole-minute times: many equal arrivals (ties by id)
    ids = rnd.sample(range(100), rnd.randrange(0, 14))  # any order
    pool = [req(i, 60.0 * rnd.randrange(0, 6), *rnd.sample(range(15), 2), tm) for i in ids]
    outside = [req(200 + i, 0.0, *rnd.sample(range(15), 2), tm) for i in range(3)]
    vehicles = [veh(k, rnd.randrange(15), 60.0 * rnd.randrange(0, 8)) for k in range(6)]
    always = [
        rnd.sample(pool + outside, rnd.randrange(0, 3)) if rnd.random() < 0.4 else []
        for _ in vehicles
    ]
    limit = rnd.randrange(0, 9)
    got, bound = capped_candidate_lists(vehicles, pool, tm, limit=limit, always=always)
    want = [reference(v, pool, tm, limit, a) for v, a in zip(vehicles, always, strict=True)]
    assert got == [w[0] for w in want]
    assert bound == [w[1] for w in want]
