"""Who takes part in the sampling repositioner's forward simulation (paper §4.3, Algorithm 1).

Idle vehicles are not simulated (they enter through the ILP's V⁰); en-route vehicles are: real
vehicles with schedules, and vehicles on a repositioning leg (idle at their target from their
arrival). Zones A = nodes 0-2 (centroid 1), B = nodes 3-5 (centroid 4), 600 s apart; the
forecast asks for B -> B trips only.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_sampling import NOW, TWO_ZONES, line_context, plan, rates, request, snapshot

from repositioner.forward_sim import simulate_sample
from repositioner.sampling import SamplingRepositioner, build_world
from services.ids import NodeId, VehicleId
from services.schedules import dropoff_stop

SEEDS = range(6)
DEMAND_IN_B = rates(2, {(1, 1): 0.5})


def outcomes(snap, ctx, forecast=DEMAND_IN_B):
    world = build_world(snap, forecast, ctx, horizon_s=2700.0, step_s=60.0)
    return world, [simulate_sample(world, np.random.default_rng(seed)) for seed in SEEDS]


def busy_in_b(ctx, vid: int = 11):
    """A real vehicle in B dropping off a customer at node 5 soon."""
    onboard = request(ctx, 1, NOW - 200.0, 3, 5)
    vehicle = plan(
        vid,
        3,
        onboard=(onboard.id,),
        ride_deadline_s={onboard.id: NOW + 500.0},
        schedule=(dropoff_stop(onboard),),
    )
    return vehicle, {onboard.id: onboard}


def test_idle_vehicles_are_left_out_even_where_the_demand_is():
    ctx = line_context(*TWO_ZONES)
    # idle vehicles at every node of B, where all the demand is
    snap = snapshot([plan(v, v) for v in (3, 4, 5)], idle=(3, 4, 5))
    world, outs = outcomes(snap, ctx)
    assert world.vehicles == ()
    assert sum(o.requests for o in outs) > 0
    for o in outs:
        assert o.pooled == 0  # nobody real to pool with: every request opens or joins a new one
        assert (o.hypothetical > 0) == (o.requests > 0)
        assert not o.idle_gain.any()  # idle vehicles are V⁰, never ΔV


@pytest.mark.parametrize("kind", ["schedule", "repositioning"])
def test_en_route_vehicles_are_simulated_and_pool_the_samples(kind):
    ctx = line_context(*TWO_ZONES)
    idle = plan(1, 0)
    if kind == "schedule":
        vehicle, table = busy_in_b(ctx)
        snap = snapshot([idle, vehicle], idle=(1,), requests=table)
    else:  # on its way to node 4 (B), arriving in a minute
        vehicle = plan(10, 1)
        snap = snapshot([idle, vehicle], idle=(1,), legs={VehicleId(10): (NodeId(4), NOW + 60.0)})
    world, outs = outcomes(snap, ctx)
    assert [v.id for v in world.vehicles] == [vehicle.id]
    assert sum(o.requests for o in outs) > 0
    for o in outs:
        assert (o.pooled, o.hypothetical) == (o.requests, 0)
        # it ends its schedule in B (or after the horizon, if the samples keep it busy)
        assert o.idle_gain[:, 0].sum() == 0 and o.idle_gain.sum() <= 1


def test_a_repositioning_vehicle_counts_at_its_target_from_its_arrival():
    ctx = line_context(*TWO_ZONES)
    vehicle = plan(10, 1)  # in A now, heading for node 4 in B
    snap = snapshot([vehicle], legs={VehicleId(10): (NodeId(4), NOW + 60.0)})
    world = build_world(snap, DEMAND_IN_B, ctx, horizon_s=2700.0, step_s=60.0)
    assert [(v.node, v.time_s) for v in world.vehicles] == [(4, NOW + 60.0)]


def test_the_plan_sends_idle_vehicles_only_where_en_route_ones_fall_short():
    ctx = line_context(*TWO_ZONES)
    vehicle, table = busy_in_b(ctx)
    idle = [plan(1, 0), plan(2, 1)]
    with_busy = snapshot([*idle, vehicle], idle=(1, 2), requests=table)
    without = snapshot(idle, idle=(1, 2))
    rep = SamplingRepositioner()
    # light demand in B: the en-route vehicle there pools it, nothing is sent
    assert rep(with_busy, DEMAND_IN_B, ctx, np.random.default_rng(2)) == []
    # the same demand and no en-route vehicle: an idle vehicle of A goes to B
    assert rep(without, DEMAND_IN_B, ctx, np.random.default_rng(2))
