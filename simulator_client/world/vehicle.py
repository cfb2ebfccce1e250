"""One simulated vehicle: drives its plan on fastest paths, boards and alights per `stop_times`.

A vehicle's future is a queue of items: a `_Drive` (leave `origin` at `depart_s` along a fastest
path, passing node x at `depart_s + time_s[origin, x]`) or a `_Visit` (one stop, timed by
`services.schedules.stop_times`). A new plan never moves the vehicle: the drive in progress is
cut at the next node it passes (or the boarding in progress is finished) and the new items start
there, at the planning position the dispatcher was shown.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from services.domain import Request, Schedule, Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import StopTime, Timing, stop_times
from simulator_client.world.events import (
    DroppedOff,
    Event,
    Moved,
    PickedUp,
    RepositioningEnded,
    RepositioningStarted,
    VehicleState,
)

PathFn = Callable[[NodeId, NodeId], list[NodeId]]


@dataclass(frozen=True, slots=True)
class Motion:
    """What a vehicle needs of the network: the planner's timing, distances and fastest paths."""

    timing: Timing
    dist_flat: memoryview[float] | list[float]
    path: PathFn

    def distance_m(self, a: int, b: int) -> float:
        return self.dist_flat[a * self.timing.node_count + b]


@dataclass(slots=True, eq=False)
class _Drive:
    origin: int
    depart_s: float
    path: list[NodeId]
    """Nodes from `origin` (included) to the end of the drive; at least two."""
    repositioning: bool = False


@dataclass(slots=True, eq=False)
class _Visit:
    stop: Stop
    times: StopTime
    request: Request
    begun: bool = False


class SimVehicle:
    """The world's state of one vehicle. Times go forward only through `advance`."""

    def __init__(self, vehicle_id: VehicleId, node: NodeId, capacity_seats: int) -> None:
        self.id = vehicle_id
        self.capacity_seats = capacity_seats
        self.node = int(node)
        """The last node reached."""
        self.items: deque[_Drive | _Visit] = deque()
        self.idx = 0
        """Index in the head drive's path of the last node passed."""
        self.onboard: dict[RequestId, float] = {}
        """On-board requests and their ride deadlines (latest drop-off arrival)."""
        self.repo_drive: _Drive | None = None
        """The repositioning leg in progress, if any."""
        self.stops_left = 0
        self._schedule: Schedule | None = ()
        """Cache of `schedule()`; None when stale."""
        self.state: tuple[str, int, int] | None = None

    # -- the planning view -------------------------------------------------------------------

    def position(self, now_s: float, timing: Timing) -> tuple[int, float, int, int | None]:
        """(node, time, items to keep, cut) of the planning position at `now_s`.

        `cut` is the length the head drive's path is cut to (None: no cut). Call only after
        `advance(now_s)`.
        """
        if not self.items:
            return self.node, now_s, 0, None
        head = self.items[0]
        if isinstance(head, _Drive):
            base = head.origin * timing.node_count
            j = self.idx
            t_j = head.depart_s + timing.tt_flat[base + head.path[j]]
            if t_j >= now_s:  # exactly at node path[j] now (passed nodes have t_j <= now_s)
                return (head.origin, now_s, 0, None) if j == 0 else (head.path[j], now_s, 1, j + 1)
            nxt = head.path[j + 1]
            return nxt, head.depart_s + timing.tt_flat[base + nxt], 1, j + 2
        if head.begun:  # boarding in progress: at this node until it ends
            return self.node, head.times.departure_s, 1, None
        return self.node, now_s, 0, None  # arrived, waiting for the request time

    def schedule(self) -> Schedule:
        """The stops not yet begun, in order."""
        if self._schedule is None:
            self._schedule = tuple(
                it.stop for it in self.items if isinstance(it, _Visit) and not it.begun
            )
        return self._schedule

    def plan(self, now_s: float, timing: Timing) -> VehiclePlan:
        node, time_s, _, _ = self.position(now_s, timing)
        onboard = tuple(sorted(self.onboard))
        return VehiclePlan(
            id=self.id,
            node=NodeId(node),
            time_s=time_s,
            capacity_seats=self.capacity_seats,
            onboard=onboard,
            ride_deadline_s={rid: self.onboard[rid] for rid in onboard},
            schedule=self.schedule(),
        )

    @property
    def is_idle(self) -> bool:
        """No schedule, nobody on board, no repositioning leg: free to be sent somewhere."""
        return self.stops_left == 0 and not self.onboard and self.repo_drive is None

    @property
    def is_done(self) -> bool:
        return not self.items

    def free_at_s(self, now_s: float, timing: Timing) -> float:
        """When everything queued is done (`now_s` if nothing is)."""
        if not self.items:
            return now_s
        last = self.items[-1]
        if isinstance(last, _Visit):
            return last.times.departure_s
        return last.depart_s + timing.tt(last.origin, last.path[-1])

    def drive_origins(self) -> list[int]:
        """Origins of the drives ahead (their travel-time rows are read while driving)."""
        return [it.origin for it in self.items if isinstance(it, _Drive)]

    def repositioning_until(self, timing: Timing) -> tuple[NodeId, float] | None:
        d = self.repo_drive
        if d is None:
            return None
        end = d.path[-1]
        return NodeId(end), d.depart_s + timing.tt_flat[d.origin * timing.node_count + end]

    # -- changing the plan -------------------------------------------------------------------

    def _cut(self, keep: int, cut: int | None) -> None:
        self._schedule = None
        while len(self.items) > keep:
            dropped = self.items.pop()
            if isinstance(dropped, _Visit) and not dropped.begun:
                self.stops_left -= 1
        if cut is not None:
            head = self.items[0]
            assert isinstance(head, _Drive)
            head.path = head.path[:cut]

    def replace(
        self,
        schedule: Schedule,
        requests: Mapping[RequestId, Request],
        now_s: float,
        m: Motion,
        out: list[Event],
    ) -> None:
        """Follow `schedule` from the planning position (a non-empty one ends a repositioning)."""
        if not schedule and self.stops_left == 0:
            return  # nothing assigned before or now: keep idling or repositioning
        self._validate(schedule, requests)
        node, t0, keep, cut = self.position(now_s, m.timing)
        plan = VehiclePlan(self.id, NodeId(node), t0, self.capacity_seats)
        times = stop_times(plan, schedule, requests, m.timing)
        if schedule and self.repo_drive is not None:
            self.repo_drive = None  # the drive keeps its kind: finishing the link is repositioning
            out.append(RepositioningEnded(now_s, self.id, node, completed=False))
        self._cut(keep, cut)
        prev_node, prev_t = node, t0
        self._schedule = None
        for stop, st in zip(schedule, times, strict=True):
            if stop.node != prev_node:
                self.items.append(_Drive(prev_node, prev_t, m.path(NodeId(prev_node), stop.node)))
            self.items.append(_Visit(stop, st, requests[stop.request_id]))
            self.stops_left += 1
            prev_node, prev_t = int(stop.node), st.departure_s
        self.advance(now_s, m, out)
        self._emit_state(now_s, out, node)

    def reposition(self, target: NodeId, now_s: float, m: Motion, out: list[Event]) -> bool:
        """Drive to `target` from the planning position; False (no-op) if already there."""
        node, t0, keep, cut = self.position(now_s, m.timing)
        if int(target) == node:
            return False
        self._cut(keep, cut)
        drive = _Drive(node, t0, m.path(NodeId(node), target), repositioning=True)
        self.items.append(drive)
        self.repo_drive = drive
        arrive_s = t0 + m.timing.tt(node, int(target))
        out.append(RepositioningStarted(now_s, self.id, node, int(target), t0, arrive_s))
        self.advance(now_s, m, out)
        self._emit_state(now_s, out, node)
        return True

    def _validate(self, schedule: Schedule, requests: Mapping[RequestId, Request]) -> None:
        dropoffs: dict[RequestId, int] = {}
        for stop in schedule:
            if stop.request_id not in requests:
                raise KeyError(
                    f"vehicle {self.id}: request {stop.request_id} of its new schedule is "
                    "not in the request table"
                )
            if stop.kind is StopKind.DROPOFF:
                dropoffs[stop.request_id] = dropoffs.get(stop.request_id, 0) + 1
            elif stop.request_id in self.onboard:
                raise ValueError(
                    f"vehicle {self.id}: request {stop.request_id} is on board, "
                    "but the new schedule picks it up again"
                )
        for rid in sorted(self.onboard):
            if dropoffs.get(rid, 0) != 1:
                raise ValueError(
                    f"vehicle {self.id}: on-board request {rid} must be dropped off exactly "
                    f"once by the new schedule, not {dropoffs.get(rid, 0)} times"
                )

    # -- moving ------------------------------------------------------------------------------

    def advance(self, to_s: float, m: Motion, out: list[Event]) -> None:
        """Drive, board and alight everything that happens at or before `to_s`."""
        tt, n = m.timing.tt_flat, m.timing.node_count
        items = self.items
        while items:
            head = items[0]
            if isinstance(head, _Drive):
                path, base, j = head.path, head.origin * n, self.idx
                while j + 1 < len(path) and head.depart_s + tt[base + path[j + 1]] <= to_s:
                    j += 1
                self.idx = j
                if j + 1 < len(path):
                    return
                self._arrive(head, head.depart_s + tt[base + path[-1]], m, out)
                continue
            if not head.begun:
                if head.times.begin_s > to_s:
                    return
                self._begin(head, out)
            nxt = items[1] if len(items) > 1 else None
            merged_next = (
                isinstance(nxt, _Visit)
                and nxt.stop.node == head.stop.node
                and nxt.times.begin_s <= to_s
            )
            if head.times.departure_s > to_s and not merged_next:
                return
            items.popleft()  # leaving changes no state: that changed when the stop began

    def _arrive(self, drive: _Drive, arrive_s: float, m: Motion, out: list[Event]) -> None:
        self.items.popleft()
        self.idx = 0
        end = drive.path[-1]
        onboard = len(self.onboard)
        leg = "repositioning" if drive.repositioning else ("occupied" if onboard else "empty")
        distance_m = m.distance_m(drive.origin, end)
        out.append(
            Moved(
                time_s=arrive_s,
                vehicle_id=self.id,
                from_node=drive.origin,
                to_node=end,
                depart_s=drive.depart_s,
                arrive_s=arrive_s,
                distance_m=distance_m,
                leg=leg,
                onboard=onboard,
            )
        )
        self.node = end
        if drive is self.repo_drive:
            self.repo_drive = None
            out.append(RepositioningEnded(arrive_s, self.id, end, completed=True))
        self._emit_state(arrive_s, out)

    def _begin(self, visit: _Visit, out: list[Event]) -> None:
        visit.begun = True
        self.stops_left -= 1
        self._schedule = None
        rid, st = visit.stop.request_id, visit.times
        if visit.stop.kind is StopKind.PICKUP:
            self.onboard[rid] = st.departure_s + visit.request.max_ride_time_s
            out.append(PickedUp(st.begin_s, self.id, rid, self.node, st.arrival_s, st.departure_s))
        else:
            del self.onboard[rid]
            out.append(
                DroppedOff(st.begin_s, self.id, rid, self.node, st.arrival_s, st.departure_s)
            )
        self._emit_state(st.begin_s, out)

    def _emit_state(self, time_s: float, out: list[Event], at: int | None = None) -> None:
        """Record a state change; `at` is the planning node when the vehicle may be mid-link."""
        if self.onboard:
            state = "occupied"
        elif self.repo_drive is not None:
            state = "repositioning"
        elif self.stops_left:
            state = "to_pickup"
        else:
            state = "idle"
        if state == "idle" and self.items:
            node = self._final_node()  # finishing a link or alighting: it waits there
        else:
            node = self.node if at is None else at
        key = (state, len(self.onboard), node if state == "idle" else -1)
        if key != self.state:
            self.state = key
            out.append(VehicleState(time_s, self.id, state, len(self.onboard), node))

    def _final_node(self) -> int:
        last = self.items[-1]
        return last.path[-1] if isinstance(last, _Drive) else int(last.stop.node)
