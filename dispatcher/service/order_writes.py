"""What a set of repositioning orders writes to the store (pure): the vehicles they send, as
`World.start_repositioning` does, and the orders applied."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import replace

from services.ids import NodeId, VehicleId
from services.schedules import Timing
from services.state.records import OrderRecord, VehicleRecord

log = logging.getLogger(__name__)


def order_writes(
    records: Iterable[VehicleRecord],
    orders: Sequence[OrderRecord],
    now_s: float,
    *,
    node_count: int,
    timing: Timing,
) -> tuple[list[VehicleRecord], list[OrderRecord]]:
    """The vehicles `orders` send (idle ones, not to where they are, as the world), from the
    `records` read, and the orders applied.

    An order whose vehicle already has exactly that leg (the orders were applied before, in
    live mode by a call whose `ack_orders` failed after) counts as applied again, so the
    world still gets it."""
    by_id = {r.id: r for r in records}
    writes: dict[VehicleId, VehicleRecord] = {}
    applied: list[OrderRecord] = []
    for order in sorted(orders, key=lambda o: o.vehicle_id):
        rec = writes.get(order.vehicle_id) or by_id.get(order.vehicle_id)
        target = int(order.target_node)
        if rec is None or not 0 <= target < node_count:
            log.warning("order %s names an unknown vehicle or node: skipped", order)
            continue
        plan = rec.plan.at(now_s)
        arrival_s = plan.time_s + timing.tt(plan.node, target)
        leg = (NodeId(target), arrival_s)
        if rec.id not in writes and rec.repositioning == leg and not plan.schedule:
            applied.append(OrderRecord(rec.id, NodeId(target), plan.node))  # applied before
            continue
        if not rec.is_idle or target == plan.node:
            continue  # as the world: idle vehicles only, and never to where they are
        writes[rec.id] = replace(rec, repositioning=leg)
        applied.append(OrderRecord(rec.id, NodeId(target), plan.node))
    return list(writes.values()), applied


__all__ = ["order_writes"]
