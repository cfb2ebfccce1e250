"""The messages of `GET /stream` (pure): the fleet, the open requests and a batch's decisions.

Every message carries the whole current picture (so a client that missed one, or connects late,
is right again with the next), plus what the batch decided:

    {"kind": "snapshot" | "batch" | "orders", "batch_no", "now_s", "clock": {...},
     "vehicles": [{vehicle_id, state, node, lat, lon, time_s, onboard, capacity_seats,
                   next_stops: [{node, lat, lon, request_id, kind}], repositioning}],
      "requests": [{id, status, vehicle_id, time_s, pickup_eta_s, origin, origin_lat, ...}],
     "assigned": {request_id: vehicle_id}, "rejected": [...], "reassigned": {...},
     "orders": [{vehicle_id, from_node, from_lat, from_lon, from_zone,
                 target_node, target_lat, target_lon, target_zone}],
     (a snapshot's orders: the last set applied; a batch message's: none)
     "metrics": {requests, served, served_share, assigned, rejected, picked_up, cancelled,
                 mean_wait_s, mean_planned_wait_s, states: {idle, to_pickup, occupied,
                 repositioning}}}

Node ids are the network's external ids, each with its `lat`/`lon` (CONTRACTS.md's naming:
a field `X` gets `X_lat`, `X_lon`; an object with a `node` gets `lat`, `lon`). `served` is
`GET /metrics`' delivered count; `mean_wait_s` is the mean wait (pick-up minus request time) of
the riders on board now, `mean_planned_wait_s` that of the assigned requests (ETA minus request
time).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dispatcher.api.convert import vehicle_state
from dispatcher.service.events import BatchEvent
from services.network import RoadNetwork
from services.state.records import OrderRecord, RequestRecord, RequestStatus, VehicleRecord

NEXT_STOPS = 3
"""Stops of each vehicle's schedule a message lists (the page draws the next one)."""
STATES = ("idle", "to_pickup", "occupied", "repositioning")


@dataclass(frozen=True, slots=True)
class Picture:
    """What a message is built from, read from the store."""

    clock: Mapping[str, Any]
    vehicles: Sequence[VehicleRecord]
    requests: Sequence[RequestRecord]
    """Pending, assigned and picked-up requests."""
    counts: Mapping[str, int]
    """`Counters` by status (as `GET /metrics`)."""


class MessageBuilder:
    """Messages for one network and zoning."""

    def __init__(self, network: RoadNetwork, zone_of_node: np.ndarray) -> None:
        self._ext = [int(x) for x in network.external_ids]
        self._lat = [float(x) for x in network.lat]
        self._lon = [float(x) for x in network.lon]
        self._zone = [int(z) for z in zone_of_node]

    def node(self, name: str, node: int, base: str | None = None) -> dict[str, Any]:
        """`{name: external id, base_lat, base_lon}`; `base` defaults to `name` ("node" gives
        `node`, `lat`, `lon`)."""
        if name == "node":
            return {"node": self._ext[node], "lat": self._lat[node], "lon": self._lon[node]}
        base = name if base is None else base
        lat, lon = self._lat[node], self._lon[node]
        return {name: self._ext[node], f"{base}_lat": lat, f"{base}_lon": lon}

    def vehicle(self, record: VehicleRecord) -> dict[str, Any]:
        plan = record.plan
        stops = [
            {**self.node("node", s.node), "request_id": int(s.request_id), "kind": s.kind.value}
            for s in plan.schedule[:NEXT_STOPS]
        ]
        leg = None
        if record.repositioning is not None:
            target, arrival_s = record.repositioning
            leg = {**self.node("target_node", target, "target"), "arrival_s": arrival_s}
        return {
            "vehicle_id": int(plan.id),
            "state": vehicle_state(record),
            **self.node("node", plan.node),
            "time_s": plan.time_s,
            "onboard": len(plan.onboard),
            "capacity_seats": plan.capacity_seats,
            "next_stops": stops,
            "repositioning": leg,
        }

    def request(self, record: RequestRecord) -> dict[str, Any]:
        r = record.request
        return {
            "id": int(r.id),
            "status": record.status.value,
            "vehicle_id": None if record.vehicle_id is None else int(record.vehicle_id),
            "time_s": r.time_s,
            "pickup_eta_s": record.pickup_eta_s,
            **self.node("origin", r.origin),
            **self.node("destination", r.destination),
        }

    def order(self, order: OrderRecord, vehicles: Mapping[int, VehicleRecord]) -> dict[str, Any]:
        target = int(order.target_node)
        if order.from_node is not None:
            origin = int(order.from_node)
        else:  # an order from an older answer book: where the vehicle is now
            record = vehicles.get(int(order.vehicle_id))
            origin = target if record is None else int(record.plan.node)
        return {
            "vehicle_id": int(order.vehicle_id),
            **self.node("from_node", origin, "from"),
            "from_zone": self._zone[origin],
            **self.node("target_node", target, "target"),
            "target_zone": self._zone[target],
        }

    def orders(
        self, orders: Sequence[OrderRecord], vehicles: Sequence[VehicleRecord]
    ) -> list[dict[str, Any]]:
        by_id = {int(v.id): v for v in vehicles}
        return [self.order(o, by_id) for o in orders]

    def message(
        self,
        kind: str,
        picture: Picture,
        event: BatchEvent | None,
        orders: Sequence[Mapping[str, Any]] = (),
    ) -> dict[str, Any]:
        """The message of `event` (None: a snapshot) on the `picture` read after it; `orders`
        as `self.orders` gives them (a snapshot: the last tick's)."""
        d = None if event is None else event.decisions
        vehicles = [self.vehicle(v) for v in picture.vehicles]
        msg: dict[str, Any] = {
            "kind": kind,
            "batch_no": None if event is None else event.batch_no,
            "now_s": picture.clock["now_s"] if event is None else event.now_s,
            "clock": dict(picture.clock),
            "vehicles": vehicles,
            "requests": [self.request(r) for r in picture.requests],
            "assigned": {} if d is None else {int(r): int(v) for r, v in d.assigned.items()},
            "rejected": [] if d is None else [int(r) for r in d.rejected],
            "reassigned": {} if d is None else {int(r): int(v) for r, v in d.reassigned.items()},
            "orders": list(orders),
        }
        msg["metrics"] = metrics(picture, [v["state"] for v in vehicles])
        return msg


def metrics(picture: Picture, states: Sequence[str]) -> dict[str, Any]:
    """The side panel's figures (see the module docstring)."""
    counts = picture.counts
    created = counts.get(RequestStatus.PENDING.value, 0)
    served = counts.get(RequestStatus.DELIVERED.value, 0)
    waits, planned = [], []
    for r in picture.requests:
        if r.status is RequestStatus.PICKED_UP:
            at = r.entered_s(RequestStatus.PICKED_UP)
            if at is not None:
                waits.append(at - r.request.time_s)
        elif r.status is RequestStatus.ASSIGNED and r.pickup_eta_s is not None:
            planned.append(r.pickup_eta_s - r.request.time_s)
    return {
        "requests": created,
        "served": served,
        "served_share": served / created if created else None,
        **{s: counts.get(s, 0) for s in ("assigned", "rejected", "picked_up", "cancelled")},
        "mean_wait_s": sum(waits) / len(waits) if waits else None,
        "mean_planned_wait_s": sum(planned) / len(planned) if planned else None,
        "states": {s: sum(1 for x in states if x == s) for s in STATES},
    }
