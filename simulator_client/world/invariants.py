"""Invariants of a run's event log: each check returns the violations it found, as sentences.

Run them on any log (embedded or replay): `violations(events, ...)` collects all of them,
`assert_invariants(...)` raises with the first few. The checks:
  - requests: one request event each; assigned or rejected exactly once, never both; picked up
    and dropped off only after being assigned, by the vehicle it was (re)assigned to, once each;
    and (for a complete run) every assigned request is picked up and dropped off;
  - time windows: pick-up begins no earlier than the request time and by its latest pick-up;
    drop-off arrives by the pick-up's departure + max ride time;
  - capacity: never more than `capacity_seats` on board;
  - continuity: every leg starts where the vehicle is (its start node, or the end of its previous
    leg) and not before the previous leg ended; boarding and alighting happen where the vehicle
    is; with a network, a leg's time and distance are those of the fastest path;
  - km: the KPIs' km equal the km of the legs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from services.ids import NodeId
from services.network import RoadNetwork
from services.schedules import TIME_EPS_S
from simulator_client.world.events import (
    Assigned,
    DroppedOff,
    Event,
    Moved,
    PickedUp,
    Reassigned,
    Rejected,
    RequestReceived,
    VehicleState,
)


def check_requests(events: Sequence[Event], *, complete: bool = True) -> list[str]:
    """Life cycle and time windows of every request."""
    bad: list[str] = []
    received: dict[int, RequestReceived] = {}
    decided: dict[int, str] = {}
    vehicle_of: dict[int, int] = {}
    picked: dict[int, PickedUp] = {}
    dropped: set[int] = set()
    for e in events:
        if type(e) is RequestReceived:
            if e.request_id in received:
                bad.append(f"request {e.request_id} arrives twice")
            received[e.request_id] = e
        elif type(e) is Assigned or type(e) is Rejected:
            rid = e.request_id
            if rid not in received:
                bad.append(f"request {rid} is {e.kind} before it arrives")
            if rid in decided:
                bad.append(f"request {rid} is {e.kind} after being {decided[rid]}")
            decided[rid] = e.kind
            if type(e) is Assigned:
                vehicle_of[rid] = e.vehicle_id
        elif type(e) is Reassigned:
            rid = e.request_id
            if decided.get(rid) != "assigned" or rid in picked:
                bad.append(f"request {rid} is reassigned but is not waiting for a pick-up")
            elif vehicle_of[rid] != e.from_vehicle_id:
                was = vehicle_of[rid]
                bad.append(f"request {rid} is reassigned from {e.from_vehicle_id}, was with {was}")
            vehicle_of[rid] = e.vehicle_id
        elif type(e) is PickedUp:
            bad.extend(_check_pickup(e, received, decided, vehicle_of, picked))
            picked[e.request_id] = e
        elif type(e) is DroppedOff:
            bad.extend(_check_dropoff(e, received, picked, dropped))
            dropped.add(e.request_id)
    if complete:
        bad.extend(
            f"request {rid} is never decided" for rid in sorted(set(received) - set(decided))
        )
        missing = sorted(set(picked) - dropped)
        bad.extend(f"request {rid} is picked up but never dropped off" for rid in missing)
        waiting = sorted(set(vehicle_of) - set(picked))
        bad.extend(f"request {rid} is assigned but never picked up" for rid in waiting)
    return bad


def _check_pickup(
    e: PickedUp,
    received: Mapping[int, RequestReceived],
    decided: Mapping[int, str],
    vehicle_of: Mapping[int, int],
    picked: Mapping[int, PickedUp],
) -> list[str]:
    rid = e.request_id
    if decided.get(rid) != "assigned":
        return [f"request {rid} is picked up at {e.time_s:.1f} s without being assigned"]
    bad = []
    if rid in picked:
        bad.append(f"request {rid} is picked up twice")
    if vehicle_of[rid] != e.vehicle_id:
        bad.append(
            f"request {rid} is picked up by vehicle {e.vehicle_id}, "
            f"assigned to vehicle {vehicle_of[rid]}"
        )
    r = received[rid]
    if e.time_s < r.time_s:
        bad.append(f"request {rid} is picked up at {e.time_s:.1f} s, before its request time")
    if e.time_s > r.latest_pickup_s + TIME_EPS_S:
        bad.append(
            f"request {rid} is picked up at {e.time_s:.3f} s, after its latest pick-up "
            f"{r.latest_pickup_s:.3f} s"
        )
    if e.node != r.origin:
        bad.append(f"request {rid} is picked up at node {e.node}, not at its origin {r.origin}")
    return bad


def _check_dropoff(
    e: DroppedOff,
    received: Mapping[int, RequestReceived],
    picked: Mapping[int, PickedUp],
    dropped: set[int],
) -> list[str]:
    rid = e.request_id
    p = picked.get(rid)
    if p is None:
        return [f"request {rid} is dropped off at {e.time_s:.1f} s before it is picked up"]
    bad = []
    if rid in dropped:
        bad.append(f"request {rid} is dropped off twice")
    if p.vehicle_id != e.vehicle_id:
        bad.append(f"request {rid} leaves vehicle {e.vehicle_id}, boarded {p.vehicle_id}")
    r = received.get(rid)
    if r is None:
        return [*bad, f"request {rid} is dropped off but never arrived"]
    deadline = p.depart_s + r.max_ride_time_s
    if e.arrive_s > deadline + TIME_EPS_S:
        bad.append(
            f"request {rid} arrives at {e.arrive_s:.3f} s, after its ride deadline {deadline:.3f} s"
        )
    if e.node != r.destination:
        bad.append(f"request {rid} is dropped off at node {e.node}, not at {r.destination}")
    return bad


def check_capacity(events: Sequence[Event], *, capacity_seats: int) -> list[str]:
    """Never more than `capacity_seats` on board of any vehicle."""
    load: dict[int, int] = {}
    bad: list[str] = []
    for e in events:
        if type(e) is PickedUp:
            load[e.vehicle_id] = load.get(e.vehicle_id, 0) + 1
            if load[e.vehicle_id] > capacity_seats:
                bad.append(
                    f"vehicle {e.vehicle_id} carries {load[e.vehicle_id]} > {capacity_seats} "
                    f"at {e.time_s:.1f} s"
                )
        elif type(e) is DroppedOff:
            load[e.vehicle_id] = load.get(e.vehicle_id, 0) - 1
        elif type(e) is Moved and e.onboard != load.get(e.vehicle_id, 0):
            bad.append(
                f"vehicle {e.vehicle_id}: leg arriving {e.arrive_s:.1f} s says {e.onboard} "
                f"on board, the stops say {load.get(e.vehicle_id, 0)}"
            )
    return bad


def check_continuity(events: Sequence[Event], *, network: RoadNetwork | None = None) -> list[str]:
    """Legs chain up, stops happen where the vehicle is; with `network`, legs are fastest paths."""
    where: dict[int, tuple[int, float]] = {}  # vehicle -> (node, time it got there)
    bad: list[str] = []
    for e in events:
        if type(e) is VehicleState:
            where.setdefault(e.vehicle_id, (e.node, e.time_s))  # the first record: start node
        elif type(e) is Moved:
            node, since = where.get(e.vehicle_id, (e.from_node, e.depart_s))
            if e.from_node != node:
                bad.append(
                    f"vehicle {e.vehicle_id} leaves node {e.from_node} at {e.depart_s:.1f} s, "
                    f"but it is at node {node}"
                )
            if e.depart_s < since or e.arrive_s < e.depart_s:
                bad.append(
                    f"vehicle {e.vehicle_id}: leg {e.from_node}->{e.to_node} goes back in time"
                )
            if e.from_node == e.to_node:
                bad.append(f"vehicle {e.vehicle_id}: empty leg at node {e.to_node}")
            if network is not None:
                bad.extend(_check_leg(e, network))
            where[e.vehicle_id] = (e.to_node, e.arrive_s)
        elif type(e) is PickedUp or type(e) is DroppedOff:
            node, since = where.get(e.vehicle_id, (e.node, e.arrive_s))
            if e.node != node:
                bad.append(
                    f"vehicle {e.vehicle_id} serves request {e.request_id} at node {e.node}, "
                    f"but it is at node {node}"
                )
    return bad


def _check_leg(e: Moved, network: RoadNetwork) -> list[str]:
    bad = []
    a, b = NodeId(e.from_node), NodeId(e.to_node)
    expected_s = e.depart_s + network.travel_time_s(a, b)
    if e.arrive_s != expected_s:
        bad.append(
            f"vehicle {e.vehicle_id}: leg {e.from_node}->{e.to_node} arrives {e.arrive_s!r} s, "
            f"the network says {expected_s!r} s"
        )
    if e.distance_m != network.path_distance_m(a, b):
        bad.append(f"vehicle {e.vehicle_id}: leg {e.from_node}->{e.to_node} has a wrong distance")
    return bad


def check_km(
    kpis: Mapping[str, Any], events: Sequence[Event], *, rel_tol: float = 1e-9
) -> list[str]:
    """The KPIs' km (total, empty share, repositioning share) equal the km of the legs."""
    km = {"empty": 0.0, "occupied": 0.0, "repositioning": 0.0}
    for e in events:
        if type(e) is Moved:
            km[e.leg] += e.distance_m / 1000.0
    total = sum(km.values())
    bad = []
    if not math.isclose(kpis["vkm"], total, rel_tol=rel_tol, abs_tol=1e-9):
        bad.append(f"KPI vkm {kpis['vkm']} != {total} km of legs")
    if total > 0:
        for key, value in (
            ("empty_vkm_share", (km["empty"] + km["repositioning"]) / total),
            ("repositioning_vkm_share", km["repositioning"] / total),
        ):
            if not math.isclose(kpis[key], value, rel_tol=rel_tol, abs_tol=1e-12):
                bad.append(f"KPI {key} {kpis[key]} != {value} from the legs")
    return bad


def violations(
    events: Sequence[Event],
    *,
    capacity_seats: int,
    network: RoadNetwork | None = None,
    kpis: Mapping[str, Any] | None = None,
    complete: bool = True,
) -> list[str]:
    """Every invariant violation of the log (and of `kpis`, if given)."""
    bad = check_requests(events, complete=complete)
    bad += check_capacity(events, capacity_seats=capacity_seats)
    bad += check_continuity(events, network=network)
    if kpis is not None:
        bad += check_km(kpis, events)
    return bad


def assert_invariants(
    events: Sequence[Event],
    *,
    capacity_seats: int,
    network: RoadNetwork | None = None,
    kpis: Mapping[str, Any] | None = None,
    complete: bool = True,
    show: int = 10,
) -> None:
    """Raise AssertionError listing the first `show` violations, if there are any."""
    bad = violations(
        events, capacity_seats=capacity_seats, network=network, kpis=kpis, complete=complete
    )
    if bad:
        more = f"\n... and {len(bad) - show} more" if len(bad) > show else ""
        raise AssertionError(f"{len(bad)} invariant violations:\n" + "\n".join(bad[:show]) + more)
