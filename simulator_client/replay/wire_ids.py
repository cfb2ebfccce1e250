"""The replay's two id spaces: the world's (scenario request ids, dense node ids) and the wire's
(the dispatcher's request ids, the network's external node ids); new requests and vehicle events
encoded for the wire, the dispatcher's answer decoded from it.

The dispatcher allocates request ids in posting order, so the mapping preserves order
(`WireIds.remember` checks that they grow). An answer naming a request this replay never posted,
or a batch at another time than the one asked for, is a `DispatcherFailed`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from services.domain import Request, Schedule, Stop, StopKind
from services.ids import NodeId, RequestId, VehicleId
from services.network import RoadNetwork
from services.solver_counts import merge
from simulator_client.replay.http_client import DispatcherFailed
from simulator_client.world.events import DroppedOff, PickedUp, RepositioningEnded


class WireIds:
    """One replay's id maps; the answer's schedules, orders and assignments in world ids."""

    def __init__(self, network: RoadNetwork) -> None:
        self.network = network
        self.external = [int(x) for x in network.external_ids]
        """Dense node id -> the network's external node id (what the wire carries)."""
        self.service_id: dict[RequestId, int] = {}
        self.scenario_id: dict[int, RequestId] = {}
        self.last_sid = -1

    def remember(self, rids: Sequence[RequestId], answers: Sequence[Mapping[str, Any]]) -> None:
        """Remember the dispatcher's id of each new request (they must grow in posting order)."""
        for rid, answer in zip(rids, answers, strict=True):
            sid = int(answer["id"])
            if sid <= self.last_sid:
                raise DispatcherFailed(
                    f"the dispatcher gave request {rid} the id {sid}, not above the ids before "
                    f"it ({self.last_sid}): its ids must grow in posting order"
                )
            self.last_sid = sid
            self.service_id[rid] = sid
            self.scenario_id[sid] = rid

    def request_items(self, new: Sequence[Request]) -> list[dict[str, Any]]:
        """New requests as the wire takes them, in the given (scenario) order."""
        return [
            {
                "client_request_id": str(int(r.id)),
                "origin": self.external[r.origin],
                "destination": self.external[r.destination],
                "time_s": r.time_s,
            }
            for r in new
        ]

    def event_item(self, e: PickedUp | DroppedOff | RepositioningEnded) -> dict[str, Any] | None:
        """A vehicle event as the wire reports it (None: a leg a schedule interrupted)."""
        if isinstance(e, PickedUp):
            return {
                "kind": "picked_up",
                "request_id": self.service_id[RequestId(e.request_id)],
                "time_s": e.time_s,
                "departure_s": e.depart_s,
            }
        if isinstance(e, DroppedOff):
            return {
                "kind": "dropped_off",
                "request_id": self.service_id[RequestId(e.request_id)],
                "time_s": e.time_s,
            }
        if not e.completed:  # the dispatcher knows: it sent the schedule that interrupted it
            return None
        return {"kind": "repositioning_ended", "node": self.external[e.node], "time_s": e.time_s}

    def rid(self, service_id: Any) -> RequestId:
        """The scenario's id of the dispatcher's request `service_id`."""
        try:
            return self.scenario_id[int(service_id)]
        except KeyError:
            raise DispatcherFailed(
                f"the dispatcher's answer names request {service_id}, which this replay "
                "never posted"
            ) from None

    def batches(
        self, answer: Mapping[str, Any], now_s: float, solver: dict[str, Any]
    ) -> tuple[dict[RequestId, VehicleId], float | None, float | None]:
        """The answer's assignments, batch time and repositioning time (None: not given);
        its solver counts are added to `solver`."""
        batches = answer["batches"]
        if not batches or float(batches[-1]["now_s"]) != now_s:
            raise DispatcherFailed(
                f"POST /clock {{now_s: {now_s}}} ran no batch at {now_s} s (batches: "
                f"{[b.get('now_s') for b in batches]}): is the dispatcher on the same slice "
                "(--start) as the replay?"
            )
        assigned: dict[RequestId, VehicleId] = {}
        batch_s = repo_s = None
        for b in batches:
            for rid, vid in b["assigned"].items():
                assigned[self.rid(rid)] = VehicleId(int(vid))
            if b.get("duration_s") is not None:
                batch_s = (batch_s or 0.0) + float(b["duration_s"])
            if b.get("repositioning_s") is not None:
                repo_s = (repo_s or 0.0) + float(b["repositioning_s"])
            merge(solver, b.get("solver") or {})
        return assigned, batch_s, repo_s

    def schedules(self, raw: Mapping[str, Any]) -> dict[VehicleId, Schedule]:
        node_of = self.network.node_of_external
        out: dict[VehicleId, Schedule] = {}
        for vid, stops in raw.items():
            out[VehicleId(int(vid))] = tuple(
                Stop(node_of(int(s["node"])), self.rid(s["request_id"]), StopKind(s["kind"]))
                for s in stops
            )
        return out

    def orders(self, raw: Sequence[Mapping[str, Any]]) -> list[Any]:
        from repositioner.base import RepositionOrder

        node_of = self.network.node_of_external
        return [
            RepositionOrder(VehicleId(int(o["vehicle_id"])), NodeId(node_of(int(o["target_node"]))))
            for o in raw
        ]


__all__ = ["WireIds"]
