"""The assignment ILP's eq. 9: every request assigned earlier is served exactly once.

The cases are built so that dropping the assigned request would be *cheaper* (it frees the
vehicle for two new requests: two rewards instead of one), so the constraint, not the objective,
keeps it. With `reassign_unpicked` the unpicked request is an optional member of bundles and only
eq. 9 keeps it; without, it is mandatory in every bundle of its vehicle.

Line of 10 nodes 100 s apart, boarding 30 s, max wait 360 s, max ride 1.4 × direct.
"""

from __future__ import annotations

import pytest
from test_dispatcher import PI, REASSIGN, V2RB, batch, kinds, line, req, trip, veh

from dispatcher.types import AssignmentConfig
from services.ids import VehicleId


def holders(res, vehicles, rid) -> list[int]:
    """Vehicles whose schedule after the batch holds `rid` (new schedule, or the old one)."""
    out = []
    for v in vehicles:
        schedule = res.schedules.get(v.id, v.schedule)
        if any(s.request_id == rid for s in schedule):
            out.append(int(v.id))
    return out


@pytest.fixture
def case():
    tm = line(10)
    # r0: assigned to A (at node 5), not picked up, going left 5 -> 0. r1, r2 go right.
    r0 = req(0, 0.0, 5, 0, tm)
    r1, r2 = req(1, 0.0, 6, 9, tm), req(2, 0.0, 7, 9, tm)
    return tm, r0, r1, r2


@pytest.mark.parametrize("config", [V2RB, REASSIGN], ids=["fixed", "reassign"])
def test_an_assigned_request_is_kept_even_where_dropping_it_would_be_cheaper(case, config):
    tm, r0, r1, r2 = case
    # Dropping r0 would be cheaper: a free A pools r1 and r2 (two rewards instead of one).
    free = batch([veh(1, 5, cap=2)], [r1, r2], tm, config)
    assert free.assigned == {1: 1, 2: 1}
    a = veh(1, 5, cap=2, schedule=trip(r0))
    res = batch([a], [r1, r2], tm, config, old=[r0])
    assert holders(res, [a], 0) == [1]
    assert kinds(res.schedules.get(VehicleId(1), a.schedule)) == [(0, "P"), (0, "D")]
    assert res.assigned == {} and res.rejected == (1, 2)
    assert free.stats.ilp_objective_s < res.stats.ilp_objective_s - 0.5 * PI


def test_an_assigned_request_may_move_but_is_served_exactly_once(case):
    tm, r0, r1, r2 = case
    # B (at node 3) can take r0 (or r1 alone); A then pools r1 and r2: all served, r0 once.
    a = veh(1, 5, cap=2, schedule=trip(r0))
    b = veh(2, 3, cap=2)
    res = batch([a, b], [r1, r2], tm, REASSIGN, old=[r0])
    assert holders(res, [a, b], 0) == [2]
    assert res.reassigned == {0: 2}
    assert res.assigned == {1: 1, 2: 1}


@pytest.mark.parametrize("seed", range(12))
def test_random_batches_serve_every_assigned_request_exactly_once(seed):
    import random

    rnd = random.Random(seed)
    tm = line(10)
    old, vehicles = [], []
    for v in range(3):
        o = rnd.randrange(10)
        d = rnd.choice([n for n in range(10) if n != o])
        r = req(100 + v, 0.0, o, d, tm)
        old.append(r)
        vehicles.append(veh(v + 1, o, cap=rnd.choice([1, 2]), schedule=trip(r)))
    new = []
    for i in range(6):
        o = rnd.randrange(10)
        d = rnd.choice([n for n in range(10) if n != o])
        new.append(req(i, 0.0, o, d, tm))
    for config in (REASSIGN, AssignmentConfig(reassign_unpicked=True, max_bundles_per_vehicle=5)):
        res = batch(vehicles, new, tm, config, old=old)
        for r in old:
            assert len(holders(res, vehicles, r.id)) == 1, f"request {r.id}"
