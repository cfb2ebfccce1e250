"""The World: a fleet driving its schedules on the road network, emitting typed events.

Pure of clocks: time moves only through `advance(to_s)`. A vehicle drives on fastest paths
(`RoadNetwork.path`), reaching intermediate node x of a leg from a at `depart + time_s[a, x]`,
and boards and alights exactly as `services.schedules.stop_times` times its schedule, so the
dispatcher's plan and the driven times agree to the last bit. Nobody teleports: a new schedule
or a repositioning order starts at the planning position `plans()` reports (the next node the
vehicle passes, or the stop it is boarding at, when the boarding ends).

Vehicles do not interact, so each one is moved on its own; the events of one `advance` are then
ordered by (time, vehicle id), cause before effect for one vehicle.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from repositioner.base import FleetSnapshot, RepositionOrder
from services.domain import Request, Schedule, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.network import RoadNetwork
from services.rng import derive_rng
from services.schedules import Timing
from simulator_client.world.events import Event, VehicleState
from simulator_client.world.vehicle import Motion, SimVehicle


def initial_nodes(network: RoadNetwork, fleet_size: int, seed: int) -> list[NodeId]:
    """Seeded random access nodes for the fleet (generator from (seed, "fleet"))."""
    access = network.access_nodes
    if access.size == 0:
        raise ValueError(f"network {network.name!r} has no access nodes to place vehicles on")
    rng = derive_rng(seed, "fleet")
    return [NodeId(int(x)) for x in rng.choice(access, size=fleet_size, replace=True)]


class World:
    """The fleet's true state. Vehicle ids are 0 .. fleet_size - 1."""

    def __init__(
        self,
        network: RoadNetwork,
        *,
        fleet_size: int,
        params: ServiceParams,
        start_s: float,
        seed: int,
        start_nodes: Sequence[NodeId] | None = None,
    ) -> None:
        if fleet_size < 0:
            raise ValueError(f"fleet_size must be >= 0, not {fleet_size}")
        nodes = list(start_nodes) if start_nodes is not None else None
        if nodes is None:
            nodes = initial_nodes(network, fleet_size, seed)
        elif len(nodes) != fleet_size:
            raise ValueError(f"start_nodes has {len(nodes)} nodes for a fleet of {fleet_size}")
        self.network = network
        self.params = params
        self.timing = Timing(
            tt_flat=network.tt_flat, node_count=network.node_count, boarding_s=params.boarding_s
        )
        self._motion = Motion(self.timing, network.dist_flat, network.path)
        self.now_s = float(start_s)
        self.start_s = float(start_s)
        self._vehicles = [
            SimVehicle(VehicleId(i), node, params.capacity_seats) for i, node in enumerate(nodes)
        ]
        self._requests: dict[RequestId, Request] = {}
        self._initial = [VehicleState(self.now_s, v.id, "idle", 0, v.node) for v in self._vehicles]
        for v in self._vehicles:
            v.state = ("idle", 0, v.node)

    @property
    def fleet_size(self) -> int:
        return len(self._vehicles)

    def initial_events(self) -> list[Event]:
        """Every vehicle idle at its start node at the start time."""
        return list(self._initial)

    def advance(self, to_s: float) -> list[Event]:
        """Move every vehicle up to `to_s` (everything at or before it happens)."""
        if to_s < self.now_s:
            raise ValueError(f"cannot advance the world back from {self.now_s} s to {to_s} s")
        out: list[Event] = []
        for v in self._vehicles:
            v.advance(to_s, self._motion, out)
        self.now_s = float(to_s)
        out.sort(key=_time)  # stable: ties stay in vehicle-id order, cause before effect
        return out

    def plans(self) -> list[VehiclePlan]:
        """The planning view of every vehicle at the current time, sorted by id."""
        return [v.plan(self.now_s, self.timing) for v in self._vehicles]

    def apply_schedules(
        self, schedules: Mapping[VehicleId, Schedule], requests: Mapping[RequestId, Request]
    ) -> list[Event]:
        """Each given vehicle follows its new schedule from its planning position.

        A non-empty schedule cancels a repositioning leg in progress (the vehicle still finishes
        the link it is on). `requests` must hold every request of the new schedules.
        """
        out: list[Event] = []
        for vid in sorted(schedules):
            v = self._vehicle(vid)
            schedule = schedules[vid]
            for stop in schedule:
                rid = stop.request_id
                if rid in requests:
                    self._requests[rid] = requests[rid]
            v.replace(schedule, self._requests, self.now_s, self._motion, out)
        return out

    def start_repositioning(self, orders: Sequence[RepositionOrder]) -> list[Event]:
        """Send each ordered vehicle that is still idle to its target (others are skipped)."""
        out: list[Event] = []
        for order in sorted(orders, key=lambda o: o.vehicle_id):
            v = self._vehicle(order.vehicle_id)
            target = int(order.target_node)
            if not 0 <= target < self.network.node_count:
                raise ValueError(
                    f"repositioning order for vehicle {order.vehicle_id}: target node {target} "
                    f"is not in network {self.network.name!r}"
                )
            if v.is_idle:
                v.reposition(NodeId(target), self.now_s, self._motion, out)
        return out

    def idle_vehicles(self) -> tuple[VehicleId, ...]:
        return tuple(v.id for v in self._vehicles if v.is_idle)

    def repositioning_until(self) -> dict[VehicleId, tuple[NodeId, float]]:
        out: dict[VehicleId, tuple[NodeId, float]] = {}
        for v in self._vehicles:
            until = v.repositioning_until(self.timing)
            if until is not None:
                out[v.id] = until
        return out

    def active_requests(self) -> dict[RequestId, Request]:
        """Every request on board or in a schedule, by id (sorted)."""
        ids: set[RequestId] = set()
        for v in self._vehicles:
            ids.update(v.onboard)
            ids.update(s.request_id for s in v.schedule())
        self._requests = {rid: self._requests[rid] for rid in sorted(ids)}
        return dict(self._requests)

    def snapshot(
        self,
        *,
        rejected_since_last: Sequence[Request] = (),
        recent_requests: Sequence[Request] = (),
    ) -> FleetSnapshot:
        """What a repositioning algorithm sees now."""
        return FleetSnapshot(
            now_s=self.now_s,
            vehicles=self.plans(),
            idle=self.idle_vehicles(),
            repositioning_until=self.repositioning_until(),
            requests=self.active_requests(),
            rejected_since_last=tuple(sorted(rejected_since_last, key=lambda r: r.id)),
            recent_requests=tuple(sorted(recent_requests, key=lambda r: r.id)),
        )

    def is_done(self) -> bool:
        """Every vehicle finished its schedule and any repositioning leg."""
        return all(v.is_done for v in self._vehicles)

    def busy_vehicles(self) -> int:
        """How many vehicles still have something to do (0 when `is_done`)."""
        return sum(1 for v in self._vehicles if not v.is_done)

    def busy_until_s(self) -> float:
        """When the last vehicle finishes what it has to do (now if none has anything)."""
        end = self.now_s
        for v in self._vehicles:
            end = max(end, v.free_at_s(self.now_s, self.timing))
        return end

    def _vehicle(self, vid: VehicleId) -> SimVehicle:
        if not 0 <= int(vid) < len(self._vehicles):
            raise KeyError(f"unknown vehicle {vid}: the fleet has ids 0..{len(self._vehicles) - 1}")
        return self._vehicles[int(vid)]


def _time(event: Event) -> float:
    return event.time_s
