"""The world on tiny line networks: exact driving, boarding, planning positions, repositioning."""

from __future__ import annotations

import dataclasses

import pytest
from tiny_world import line_network, make_request

from repositioner.base import RepositionOrder
from services.domain import ServiceParams
from services.ids import NodeId, VehicleId
from services.schedules import dropoff_stop, pickup_stop, stop_times
from simulator_client.world.events import (
    Assigned,
    DroppedOff,
    Moved,
    PickedUp,
    RepositioningEnded,
    RepositioningStarted,
    RequestReceived,
    VehicleState,
)
from simulator_client.world.invariants import violations
from simulator_client.world.world import World

PARAMS = ServiceParams()
V0 = VehicleId(0)


def world_at(nodes: list[int], n: int = 6, start_s: float = 0.0) -> World:
    net = line_network(n)
    return World(
        net,
        fleet_size=len(nodes),
        params=PARAMS,
        start_s=start_s,
        seed=1,
        start_nodes=[NodeId(x) for x in nodes],
    )


def test_single_request_exact_times_and_km():
    w = world_at([0])
    r = make_request(7, 0.0, 1, 4, w.network, PARAMS)
    log = w.initial_events()
    log += w.apply_schedules({V0: (pickup_stop(r), dropoff_stop(r))}, {r.id: r})
    log += w.advance(1000.0)
    assert log == [
        VehicleState(0.0, 0, "idle", 0, 0),
        VehicleState(0.0, 0, "to_pickup", 0, 0),
        Moved(100.0, 0, 0, 1, 0.0, 100.0, 1000.0, "empty", 0),
        PickedUp(100.0, 0, 7, 1, 100.0, 130.0),
        VehicleState(100.0, 0, "occupied", 1, 1),
        Moved(430.0, 0, 1, 4, 130.0, 430.0, 3000.0, "occupied", 1),
        DroppedOff(430.0, 0, 7, 4, 430.0, 460.0),
        VehicleState(430.0, 0, "idle", 0, 4),
    ]
    assert w.is_done()
    plan = w.plans()[0]
    assert (plan.node, plan.time_s, plan.schedule, plan.onboard) == (4, 1000.0, (), ())


def test_driven_times_equal_stop_times():
    w = world_at([0], n=8)
    a = make_request(1, 0.0, 2, 7, w.network, PARAMS)
    b = make_request(2, 0.0, 3, 5, w.network, PARAMS)
    rq = {a.id: a, b.id: b}
    sched = (pickup_stop(a), pickup_stop(b), dropoff_stop(b), dropoff_stop(a))
    planned = stop_times(w.plans()[0], sched, rq, w.timing)
    w.apply_schedules({V0: sched}, rq)
    log = w.advance(5000.0)
    served = [e for e in log if isinstance(e, (PickedUp, DroppedOff))]
    assert [(e.time_s, e.arrive_s, e.depart_s) for e in served] == [
        (st.begin_s, st.arrival_s, st.departure_s) for st in planned
    ]


def test_pooled_pair_shares_the_ride():
    w = world_at([0])
    a = make_request(1, 0.0, 1, 5, w.network, PARAMS)
    b = make_request(2, 0.0, 2, 4, w.network, PARAMS)
    rq = {a.id: a, b.id: b}
    w.apply_schedules({V0: (pickup_stop(a), pickup_stop(b), dropoff_stop(b), dropoff_stop(a))}, rq)
    log = w.advance(2000.0)
    legs = [
        (e.from_node, e.to_node, e.depart_s, e.arrive_s, e.leg, e.onboard)
        for e in log
        if isinstance(e, Moved)
    ]
    assert legs == [
        (0, 1, 0.0, 100.0, "empty", 0),
        (1, 2, 130.0, 230.0, "occupied", 1),
        (2, 4, 260.0, 460.0, "occupied", 2),
        (4, 5, 490.0, 590.0, "occupied", 1),
    ]
    stops = [(e.kind, e.request_id, e.time_s) for e in log if isinstance(e, (PickedUp, DroppedOff))]
    assert stops == [
        ("picked_up", 1, 100.0),
        ("picked_up", 2, 230.0),
        ("dropped_off", 2, 460.0),
        ("dropped_off", 1, 590.0),
    ]


def test_same_node_stops_board_together():
    w = world_at([1])
    a = make_request(1, 0.0, 1, 3, w.network, PARAMS)
    b = make_request(2, 0.0, 1, 3, w.network, PARAMS)
    rq = {a.id: a, b.id: b}
    log = w.apply_schedules(
        {V0: (pickup_stop(a), pickup_stop(b), dropoff_stop(a), dropoff_stop(b))}, rq
    )
    # the vehicle stands at the pick-up node: boarding begins at once, both in one 30 s stop
    assert [e for e in log if isinstance(e, PickedUp)] == [
        PickedUp(0.0, 0, 1, 1, 0.0, 30.0),
        PickedUp(0.0, 0, 2, 1, 0.0, 30.0),
    ]
    plan = w.plans()[0]
    assert (plan.node, plan.time_s, plan.onboard) == (1, 30.0, (1, 2))
    log = w.advance(1000.0)
    assert [e for e in log if isinstance(e, DroppedOff)] == [
        DroppedOff(230.0, 0, 1, 3, 230.0, 260.0),
        DroppedOff(230.0, 0, 2, 3, 230.0, 260.0),
    ]


def test_planning_position_mid_link_at_node_and_while_boarding():
    w = world_at([0])
    r = make_request(3, 0.0, 3, 5, w.network, PARAMS)
    w.apply_schedules({V0: (pickup_stop(r), dropoff_stop(r))}, {r.id: r})
    w.advance(100.0)  # exactly at node 1
    assert (w.plans()[0].node, w.plans()[0].time_s) == (1, 100.0)
    w.advance(150.0)  # mid-link 1 -> 2: finishes the link
    plan = w.plans()[0]
    assert (plan.node, plan.time_s, plan.onboard) == (2, 200.0, ())
    assert plan.schedule == (pickup_stop(r), dropoff_stop(r))
    w.advance(320.0)  # boarding at node 3 from 300 to 330
    plan = w.plans()[0]
    assert (plan.node, plan.time_s, plan.onboard) == (3, 330.0, (3,))
    assert plan.ride_deadline_s == {3: 330.0 + 200.0 * 1.4}
    assert plan.schedule == (dropoff_stop(r),)


def test_a_schedule_given_while_boarding_starts_when_the_boarding_ends():
    w = world_at([0])
    r = make_request(1, 0.0, 1, 3, w.network, PARAMS)
    w.apply_schedules({V0: (pickup_stop(r), dropoff_stop(r))}, {r.id: r})
    w.advance(110.0)  # boarding at node 1 from 100 to 130
    q = make_request(2, 110.0, 2, 3, w.network, PARAMS)
    plan = w.plans()[0]
    assert (plan.node, plan.time_s, plan.onboard) == (1, 130.0, (1,))
    w.apply_schedules({V0: (pickup_stop(q), dropoff_stop(r), dropoff_stop(q))}, {q.id: q})
    log = w.advance(1000.0)
    legs = [
        (e.from_node, e.to_node, e.depart_s, e.arrive_s, e.onboard)
        for e in log
        if isinstance(e, Moved)
    ]
    assert legs == [(1, 2, 130.0, 230.0, 1), (2, 3, 260.0, 360.0, 2)]
    stops = [
        (e.request_id, e.time_s, e.depart_s) for e in log if isinstance(e, (PickedUp, DroppedOff))
    ]
    assert stops == [(2, 230.0, 260.0), (1, 360.0, 390.0), (2, 360.0, 390.0)]


def test_new_schedule_starts_at_the_planning_position():
    w = world_at([0])
    first = make_request(1, 0.0, 3, 5, w.network, PARAMS)
    w.apply_schedules({V0: (pickup_stop(first), dropoff_stop(first))}, {first.id: first})
    w.advance(150.0)
    other = make_request(2, 150.0, 1, 0, w.network, PARAMS)
    log = w.apply_schedules({V0: (pickup_stop(other), dropoff_stop(other))}, {other.id: other})
    assert log == []  # still heading to a pick-up: no state change
    log = w.advance(1000.0)
    legs = [
        (e.from_node, e.to_node, e.depart_s, e.arrive_s, e.distance_m)
        for e in log
        if isinstance(e, Moved)
    ]
    assert legs == [
        (0, 2, 0.0, 200.0, 2000.0),
        (2, 1, 200.0, 300.0, 1000.0),
        (1, 0, 330.0, 430.0, 1000.0),
    ]
    assert [e.request_id for e in log if isinstance(e, PickedUp)] == [2]


def test_repositioning_leg_then_an_assignment_cancels_it():
    w = world_at([0])
    log = w.start_repositioning([RepositionOrder(V0, NodeId(5))])
    assert log == [
        RepositioningStarted(0.0, 0, 0, 5, 0.0, 500.0),
        VehicleState(0.0, 0, "repositioning", 0, 0),
    ]
    snap = w.snapshot()
    assert snap.idle == () and snap.repositioning_until == {0: (5, 500.0)}
    w.advance(150.0)
    r = make_request(4, 150.0, 1, 0, w.network, PARAMS)
    log = w.apply_schedules({V0: (pickup_stop(r), dropoff_stop(r))}, {r.id: r})
    assert log == [
        RepositioningEnded(150.0, 0, 2, completed=False),
        VehicleState(150.0, 0, "to_pickup", 0, 2),
    ]
    assert w.snapshot().repositioning_until == {}
    log = w.advance(1000.0)
    assert [e for e in log if isinstance(e, Moved)] == [
        Moved(200.0, 0, 0, 2, 0.0, 200.0, 2000.0, "repositioning", 0),
        Moved(300.0, 0, 2, 1, 200.0, 300.0, 1000.0, "empty", 0),
        Moved(430.0, 0, 1, 0, 330.0, 430.0, 1000.0, "occupied", 1),
    ]


def test_repositioning_leg_completes_and_the_vehicle_idles_there():
    w = world_at([0, 2])
    orders = [RepositionOrder(VehicleId(1), NodeId(2)), RepositionOrder(V0, NodeId(5))]
    log = w.start_repositioning(orders)  # vehicle 1 is there already: nothing happens
    assert [type(e) for e in log] == [RepositioningStarted, VehicleState]
    log = w.advance(600.0)
    assert log == [
        Moved(500.0, 0, 0, 5, 0.0, 500.0, 5000.0, "repositioning", 0),
        RepositioningEnded(500.0, 0, 5, completed=True),
        VehicleState(500.0, 0, "idle", 0, 5),
    ]
    assert w.idle_vehicles() == (0, 1) and w.is_done()


def test_only_idle_vehicles_are_repositioned():
    w = world_at([0])
    r = make_request(1, 0.0, 2, 3, w.network, PARAMS)
    w.apply_schedules({V0: (pickup_stop(r), dropoff_stop(r))}, {r.id: r})
    assert w.start_repositioning([RepositionOrder(V0, NodeId(5))]) == []
    with pytest.raises(KeyError, match="unknown vehicle 9"):
        w.start_repositioning([RepositionOrder(VehicleId(9), NodeId(5))])


def test_a_schedule_that_loses_a_passenger_is_refused():
    w = world_at([1])
    r = make_request(1, 0.0, 1, 3, w.network, PARAMS)
    w.apply_schedules({V0: (pickup_stop(r), dropoff_stop(r))}, {r.id: r})
    with pytest.raises(ValueError, match="on-board request 1 must be dropped off"):
        w.apply_schedules({V0: ()}, {r.id: r})


def test_advance_never_goes_back():
    w = world_at([0], start_s=100.0)
    with pytest.raises(ValueError, match="back from 100"):
        w.advance(50.0)


def test_seeded_fleet_placement_on_access_nodes():
    net = line_network(40, access=list(range(0, 40, 2)))

    def nodes(seed: int) -> list[int]:
        w = World(net, fleet_size=12, params=PARAMS, start_s=0.0, seed=seed)
        return [e.node for e in w.initial_events()]

    assert nodes(5) == nodes(5)
    assert nodes(5) != nodes(6)
    assert all(x % 2 == 0 for x in nodes(5) + nodes(6))


def test_world_log_satisfies_the_invariants_and_a_teleport_is_caught():
    w = world_at([0])
    a = make_request(1, 0.0, 1, 5, w.network, PARAMS)
    b = make_request(2, 0.0, 2, 4, w.network, PARAMS)
    rq = {a.id: a, b.id: b}
    log = w.initial_events() + [RequestReceived.of(a), RequestReceived.of(b)]
    log += [Assigned(0.0, a.id, V0), Assigned(0.0, b.id, V0)]
    log += w.apply_schedules(
        {V0: (pickup_stop(a), pickup_stop(b), dropoff_stop(b), dropoff_stop(a))}, rq
    )
    log += w.advance(2000.0)
    assert violations(log, capacity_seats=4, network=w.network) == []
    moved = [i for i, e in enumerate(log) if isinstance(e, Moved)]
    e = log[moved[2]]
    log[moved[2]] = dataclasses.replace(e, from_node=3)
    bad = violations(log, capacity_seats=1, network=w.network, complete=False)
    assert any("leaves node 3" in s for s in bad)
    assert any("carries 2 > 1" in s for s in bad)
