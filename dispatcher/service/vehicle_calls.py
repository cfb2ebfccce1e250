"""The dispatcher's vehicle calls (`VehicleCalls`, the base class of `DispatcherCore`): register a
vehicle, read vehicles, apply vehicles' reports (every vehicle of a call in one atomic write, or
none; the event rules are `dispatcher.service.vehicle_events`)."""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from dispatcher.service.counters import Counters
from dispatcher.service.errors import BadInput, Conflict, NotFound
from dispatcher.service.intake import check_node, finite_s
from dispatcher.service.live_clock import LiveClock
from dispatcher.service.lockstep import STALE_RETRIES
from dispatcher.service.vehicle_events import VehicleEvent, apply_events, check_times
from services.domain import ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.state.protocol import FleetStore, StaleWrite, UnknownRequest, UnknownVehicle
from services.state.records import RequestRecord, StatusUpdate, VehicleRecord

if TYPE_CHECKING:
    from services.network import RoadNetwork


class VehicleCalls(ABC):
    """The vehicle calls; `DispatcherCore` sets the attributes below and keeps the clock."""

    store: FleetStore
    network: RoadNetwork
    params: ServiceParams
    start_s: float
    end_s: float
    counters: Counters
    live: LiveClock
    _lock: threading.RLock

    @abstractmethod
    def now_s(self) -> float:
        """The dispatcher's clock (a vehicle registered without a time is there now)."""

    # -- vehicles --------------------------------------------------------------------------------

    def register_vehicle(
        self,
        vehicle_id: VehicleId,
        node: NodeId,
        *,
        time_s: float | None = None,
        capacity_seats: int | None = None,
    ) -> VehicleRecord:
        """A new idle vehicle at `node` (time: the clock; seats: the scenario's capacity)."""
        if vehicle_id < 0:
            raise BadInput(f"vehicle_id={vehicle_id}: must be >= 0")
        seats = self.params.capacity_seats if capacity_seats is None else capacity_seats
        if seats < 1:
            raise BadInput(f"capacity_seats={seats}: must be >= 1")
        t = self.now_s() if time_s is None else finite_s("time_s", time_s)
        plan = VehiclePlan(VehicleId(vehicle_id), self._node("node", node), t, seats)
        try:
            stored = self.store.upsert_vehicle(VehicleRecord(plan))
        except StaleWrite:
            raise Conflict(f"vehicle_id={vehicle_id}: already registered") from None
        self.live.heard_from([stored.id])
        return stored

    def get_vehicle(self, vehicle_id: VehicleId) -> VehicleRecord:
        try:
            return self.store.get_vehicle(vehicle_id)
        except UnknownVehicle:
            raise NotFound(f"vehicle_id={vehicle_id}: unknown vehicle") from None

    def vehicles(self) -> list[VehicleRecord]:
        return self.store.vehicles()

    def apply_events(
        self,
        reports: Sequence[tuple[VehicleId, Sequence[VehicleEvent]]],
        *,
        labels: Sequence[str] | None = None,
    ) -> list[VehicleRecord]:
        """Apply each vehicle's reports in order; every vehicle in one atomic write, or none.

        `labels` prefix the field names in messages (default "vehicles[i]."). Returns the stored
        record of each vehicle named, in the order given.
        """
        names = self._labels(reports) if labels is None else list(labels)
        self._check_reports(reports, names)
        with self._lock:
            return self._apply_events_locked(reports, names)[0]

    @staticmethod
    def _labels(reports: Sequence[object]) -> list[str]:
        return [f"vehicles[{i}]." for i in range(len(reports))]

    def _check_reports(
        self, reports: Sequence[tuple[VehicleId, Sequence[VehicleEvent]]], names: Sequence[str]
    ) -> None:
        seen: set[VehicleId] = set()
        for name, (vid, events) in zip(names, reports, strict=True):
            if vid in seen:
                raise BadInput(f"{name}vehicle_id={vid}: named twice in one call")
            seen.add(vid)
            for j, e in enumerate(events):
                check_times(e, f"{name}events[{j}]", self.start_s, self.end_s)
                node = getattr(e, "node", None)
                if node is not None:
                    self._node(f"{name}events[{j}].node", node)

    def _apply_events_locked(
        self,
        reports: Sequence[tuple[VehicleId, Sequence[VehicleEvent]]],
        names: Sequence[str] | None = None,
    ) -> tuple[list[VehicleRecord], list[VehicleRecord] | None]:
        """`apply_events` under the lock; also the whole fleet as stored after the write, in id
        order, when it was read (more than one vehicle named), else None."""
        names = self._labels(reports) if names is None else names
        for _ in range(STALE_RETRIES):
            stored, whole = self._vehicles_named([vid for vid, _ in reports])
            requests = self._requests_named(reports, names)
            writes: dict[VehicleId, VehicleRecord] = {}
            updates: list[StatusUpdate] = []
            for name, (vid, events) in zip(names, reports, strict=True):
                if vid not in stored:
                    raise BadInput(f"{name}vehicle_id={vid}: unknown vehicle")
                new, ups = apply_events(stored[vid], events, requests, where=name)
                if new != stored[vid]:
                    writes[vid] = new
                updates += ups
            try:
                self.store.commit_updates(vehicles=list(writes.values()), requests=updates)
            except StaleWrite:
                continue
            self.live.heard_from(vid for vid, _ in reports)
            for u in updates:
                self.counters.request_entered(u.status)
            # as stored: the store set each written record's revision to the one read + 1
            stored.update(
                (vid, replace(w, revision=stored[vid].revision + 1)) for vid, w in writes.items()
            )
            fleet = [stored[vid] for vid in sorted(stored)] if whole else None
            return [stored[vid] for vid, _ in reports], fleet
        raise Conflict("vehicles: they kept changing while the events were applied; retry")

    def _vehicles_named(
        self, ids: Sequence[VehicleId]
    ) -> tuple[dict[VehicleId, VehicleRecord], bool]:
        """The stored vehicles `ids` name (or more), and whether that is the whole fleet."""
        if len(ids) == 1:
            try:
                return {ids[0]: self.store.get_vehicle(ids[0])}, False
            except UnknownVehicle:
                return {}, False
        return {v.id: v for v in self.store.vehicles()}, True

    def _requests_named(
        self, reports: Sequence[tuple[VehicleId, Sequence[VehicleEvent]]], names: Sequence[str]
    ) -> dict[RequestId, RequestRecord]:
        """The stored record of every request the reports name, in one read."""
        where: dict[RequestId, str] = {}  # the first field naming each request
        for name, (_, events) in zip(names, reports, strict=True):
            for j, e in enumerate(events):
                rid = getattr(e, "request_id", None)
                if rid is not None and rid not in where:
                    where[rid] = f"{name}events[{j}].request_id"
        if not where:
            return {}
        try:
            records = self.store.get_requests(list(where))
        except UnknownRequest as exc:
            rid = RequestId(exc.request_id)
            raise BadInput(f"{where[rid]}={rid}: unknown request") from None
        return dict(zip(where, records, strict=True))

    def _node(self, name: str, node: int) -> NodeId:
        return check_node(self.network, name, node)
