"""Between the wire and the domain: external node ids and WGS84 points <-> dense node ids,
records -> `*Public` (each node named with its coordinates)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from dispatcher.api import models as m
from dispatcher.service import (
    BadInput,
    ClockAnswer,
    ClockState,
    DropoffReport,
    PickupReport,
    PositionReport,
    RepositioningEndReport,
    VehicleEvent,
)
from services.domain import Schedule
from services.ids import NodeId, RequestId
from services.network import RoadNetwork
from services.network.snap import Snapper
from services.state.records import RequestRecord, VehicleRecord

VehicleState = Literal["idle", "to_pickup", "occupied", "repositioning"]
DEFAULT_MAX_SNAP_M = 500.0


class Wire:
    """Converters for one network; a point farther than `max_snap_m` from every access node
    is refused. On a network without a CRS (`geographic` False) points are refused and the
    coordinates answered are null."""

    def __init__(self, network: RoadNetwork, *, max_snap_m: float = DEFAULT_MAX_SNAP_M) -> None:
        self.network = network
        self.max_snap_m = float(max_snap_m)
        self._external = [int(x) for x in network.external_ids]
        n = network.node_count
        geo = network.geographic
        self._lat: list[float | None] = [float(x) for x in network.lat] if geo else [None] * n
        self._lon: list[float | None] = [float(x) for x in network.lon] if geo else [None] * n
        self.snapper = (
            Snapper(network.lat, network.lon, network.access) if network.geographic else None
        )
        """The KD-tree of the access nodes (about a millisecond to build for chicago)."""

    def node_in(self, field: str, value: int | m.LatLon) -> NodeId:
        """The dense node of an external id, or the access node nearest to a point."""
        if isinstance(value, m.LatLon):
            return self.snap(field, value.lat, value.lon)
        try:
            return self.network.node_of_external(value)
        except KeyError:
            raise BadInput(
                f"{field}={value}: unknown node (not in network {self.network.name!r})"
            ) from None

    def snap(self, field: str, lat: float, lon: float) -> NodeId:
        point = f'{field}={{"lat": {lat!r}, "lon": {lon!r}}}'
        if self.snapper is None:
            raise BadInput(
                f"{point}: network {self.network.name!r} has no CRS (its positions are "
                "projected x/y); give the node's external id instead"
            )
        node, distance_m = self.snapper.nearest(lat, lon)
        if distance_m > self.max_snap_m:
            raise BadInput(
                f"{point}: {distance_m:.0f} m from the nearest access node "
                f"({self._external[node]}); the limit is {self.max_snap_m:g} m (--max-snap-m)"
            )
        return node

    def node_out(self, node: int) -> int:
        return self._external[node]

    def lat_lon(self, node: int) -> tuple[float | None, float | None]:
        """(lat, lon) in degrees of a dense node; (None, None) on a network without a CRS."""
        return self._lat[node], self._lon[node]

    def stops(self, schedule: Schedule) -> list[m.StopPublic]:
        ext, lat, lon = self._external, self._lat, self._lon
        return [
            m.StopPublic(
                node=ext[s.node],
                lat=lat[s.node],
                lon=lon[s.node],
                request_id=s.request_id,
                kind=s.kind.value,
            )
            for s in schedule
        ]

    def request(self, record: RequestRecord) -> m.RequestPublic:
        r = record.request
        return m.RequestPublic(
            id=r.id,
            client_request_id=record.client_request_id,
            status=record.status.value,  # type: ignore[arg-type]  # a RequestStatus value
            vehicle_id=record.vehicle_id,
            pickup_eta_s=record.pickup_eta_s,
            time_s=r.time_s,
            origin=self._external[r.origin],
            origin_lat=self._lat[r.origin],
            origin_lon=self._lon[r.origin],
            destination=self._external[r.destination],
            destination_lat=self._lat[r.destination],
            destination_lon=self._lon[r.destination],
            latest_pickup_s=r.latest_pickup_s,
            direct_time_s=r.direct_time_s,
            direct_distance_m=r.direct_distance_m,
            max_ride_time_s=r.max_ride_time_s,
            history=[m.StatusEntry(status=s.value, time_s=t) for s, t in record.history],
        )

    def cancelled(self, record: RequestRecord, vehicle: VehicleRecord | None) -> m.RequestCancelled:
        schedule = None if vehicle is None else self.stops(vehicle.plan.schedule)
        return m.RequestCancelled(**dict(self.request(record)), schedule=schedule)

    def vehicle(self, record: VehicleRecord) -> m.VehiclePublic:
        plan = record.plan
        leg = None
        if record.repositioning is not None:
            target, arrival_s = record.repositioning
            leg = m.RepositioningPublic(
                target_node=self._external[target],
                target_lat=self._lat[target],
                target_lon=self._lon[target],
                arrival_s=arrival_s,
            )
        return m.VehiclePublic(
            vehicle_id=plan.id,
            state=vehicle_state(record),
            node=self._external[plan.node],
            lat=self._lat[plan.node],
            lon=self._lon[plan.node],
            time_s=plan.time_s,
            capacity_seats=plan.capacity_seats,
            onboard=list(plan.onboard),
            ride_deadline_s={int(r): t for r, t in plan.ride_deadline_s.items()},
            schedule=self.stops(plan.schedule),
            repositioning=leg,
            revision=record.revision,
        )

    def events(self, reports: Sequence[m.VehicleEventReport], where: str) -> list[VehicleEvent]:
        out: list[VehicleEvent] = []
        for j, e in enumerate(reports):
            if isinstance(e, m.PositionReport):
                out.append(
                    PositionReport(self.node_in(f"{where}events[{j}].node", e.node), e.time_s)
                )
            elif isinstance(e, m.PickedUpReport):
                out.append(PickupReport(RequestId(e.request_id), e.time_s, e.departure_s))
            elif isinstance(e, m.DroppedOffReport):
                out.append(DropoffReport(RequestId(e.request_id), e.time_s))
            else:
                node = self.node_in(f"{where}events[{j}].node", e.node)
                out.append(RepositioningEndReport(node, e.time_s))
        return out

    def clock(self, state: ClockState) -> m.ClockPublic:
        return m.ClockPublic(
            now_s=state.now_s,
            mode=state.mode,
            batch_no=state.batch_no,
            last_batch_s=state.last_batch_s,
            start_s=state.start_s,
            end_s=state.end_s,
            repositioning_interval_s=state.repositioning_interval_s,
        )

    def clock_answer(self, answer: ClockAnswer) -> m.ClockAnswerPublic:
        batches = [
            m.BatchPublic(
                batch_no=b.batch_no,
                now_s=b.now_s,
                assigned={int(r): int(v) for r, v in b.assigned.items()},
                rejected=list(b.rejected),
                reassigned={int(r): int(v) for r, v in b.reassigned.items()},
                duration_s=b.duration_s,
                repositioning_s=b.repositioning_s,
                solver=dict(b.solver),
            )
            for b in answer.batches
        ]
        return m.ClockAnswerPublic(
            now_s=answer.now_s,
            batches=batches,
            schedules={vid: self.stops(s) for vid, s in answer.schedules.items()},
            orders=[
                m.OrderPublic(
                    vehicle_id=o.vehicle_id,
                    target_node=self._external[o.target_node],
                    target_lat=self._lat[o.target_node],
                    target_lon=self._lon[o.target_node],
                )
                for o in answer.orders
            ],
        )


def vehicle_state(record: VehicleRecord) -> VehicleState:
    """As the world names it: occupied, else repositioning, else to_pickup, else idle."""
    if record.plan.onboard:
        return "occupied"
    if record.repositioning is not None:
        return "repositioning"
    return "to_pickup" if record.plan.schedule else "idle"
