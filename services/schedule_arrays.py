"""A schedule as a struct of arrays, the input of the compiled kernels (`services.schedule_kernel`).

Built once per (vehicle, schedule) and reused by every insertion tried into that schedule (the
forward simulation keeps one per simulated vehicle, the bundle enumeration one per kept schedule).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from services.domain import Request, Schedule, StopKind, VehiclePlan
from services.ids import RequestId
from services.objective import best_insertion_cost_kernel, schedule_cost
from services.schedule_kernel import (
    ONBOARD,
    PICKUP,
    best_insertion_kernel,
    stop_times_kernel,
)

if TYPE_CHECKING:
    from services.schedules import Timing


def stop_rows(
    vehicle: VehiclePlan,
    schedule: Schedule,
    requests: Mapping[RequestId, Request],
    nodes: list[int],
    pick_of: list[int],
    rows: list[tuple[float, float, float, float]],
) -> None:
    """Append the schedule's `ScheduleArrays` entries to the three lists (pick-up indices count
    from the schedule's first stop), so that many schedules can be stacked at once."""
    picked_at: dict[RequestId, int] = {}
    for k, stop in enumerate(schedule):
        rid = stop.request_id
        nodes.append(stop.node)
        if stop.kind is StopKind.PICKUP:
            r = requests[rid]
            picked_at[rid] = k
            pick_of.append(PICKUP)
            rows.append((r.time_s, r.latest_pickup_s, 0.0, 0.0))
            continue
        # a drop-off's request time is for the objective's user times (timing ignores it)
        p = picked_at.get(rid)
        if p is None:
            known = requests.get(rid)
            rq_time = known.time_s if known is not None else 0.0
            pick_of.append(ONBOARD)
            rows.append((rq_time, 0.0, 0.0, vehicle.ride_deadline_s[rid]))
        else:
            r = requests[rid]
            pick_of.append(p)
            rows.append((r.time_s, 0.0, r.max_ride_time_s, 0.0))


@dataclass(frozen=True, slots=True)
class ScheduleArrays:
    """`nodes` int64 (m,), `pick_of` int64 (m,), `floats` float64 (m, 4): see the kernel module."""

    nodes: np.ndarray
    pick_of: np.ndarray
    floats: np.ndarray

    @staticmethod
    def of(
        vehicle: VehiclePlan, schedule: Schedule, requests: Mapping[RequestId, Request]
    ) -> ScheduleArrays:
        """The arrays of `schedule` driven by `vehicle` (its on-board requests' ride deadlines)."""
        nodes: list[int] = []
        pick_of: list[int] = []
        rows: list[tuple[float, float, float, float]] = []
        stop_rows(vehicle, schedule, requests, nodes, pick_of, rows)
        return ScheduleArrays(
            np.array(nodes, dtype=np.int64),
            np.array(pick_of, dtype=np.int64),
            np.array(rows, dtype=np.float64).reshape(len(rows), 4),
        )

    @staticmethod
    def of_stops(schedule: Schedule, requests: Mapping[RequestId, Request]) -> ScheduleArrays:
        """Enough for timing only: nodes and pick-up request times (no deadlines)."""
        nodes = [stop.node for stop in schedule]
        pick_of = [PICKUP if s.kind is StopKind.PICKUP else ONBOARD for s in schedule]
        rows = [
            (requests[s.request_id].time_s if s.kind is StopKind.PICKUP else 0.0, 0.0, 0.0, 0.0)
            for s in schedule
        ]
        return ScheduleArrays(
            np.array(nodes, dtype=np.int64),
            np.array(pick_of, dtype=np.int64),
            np.array(rows, dtype=np.float64).reshape(len(rows), 4),
        )

    def __len__(self) -> int:
        return int(self.nodes.shape[0])

    def times(self, vehicle: VehiclePlan, timing: Timing) -> np.ndarray:
        """float64 (3, m): arrival, service begin and departure at every stop."""
        if timing.rows is not None:
            timing.need(np.append(self.nodes, int(vehicle.node)))
        return stop_times_kernel(
            int(vehicle.node),
            float(vehicle.time_s),
            self.nodes,
            self.pick_of,
            self.floats,
            timing.tt_array,
            timing.node_count,
            float(timing.boarding_s),
        )

    def value(self, vehicle: VehiclePlan, timing: Timing) -> float:
        """The objective's value of this schedule driven by `vehicle` (`services.objective`)."""
        o = timing.objective
        if len(self) == 0:
            return 0.0
        return float(
            schedule_cost(
                o.code,
                o.value_of_time_ct_per_s,
                o.distance_cost_ct_per_m,
                int(vehicle.node),
                float(vehicle.time_s),
                self.times(vehicle, timing),
                self.nodes,
                self.pick_of,
                self.floats,
                timing.dist_array,
                timing.node_count,
            )
        )

    def best_insertion(
        self, vehicle: VehiclePlan, request: Request, timing: Timing
    ) -> tuple[int, int, float, float] | None:
        """(pick-up position, drop-off position, end time, objective value) of the best
        insertion, or None. Eq. 5 ranks by the end time (`best_insertion_kernel`), the
        distance-and-user-times objective by its value (`services.objective`)."""
        o = timing.objective
        if timing.rows is not None:
            ends = (int(vehicle.node), int(request.origin), int(request.destination))
            timing.need(np.append(self.nodes, ends))
        schedule = (
            int(vehicle.node),
            float(vehicle.time_s),
            len(vehicle.onboard),
            vehicle.capacity_seats,
            self.nodes,
            self.pick_of,
            self.floats,
        )
        new = (
            int(request.origin),
            int(request.destination),
            request.time_s,
            request.latest_pickup_s,
            request.max_ride_time_s,
        )
        tt, n, boarding_s = timing.tt_array, timing.node_count, float(timing.boarding_s)
        if not o.is_system_time:
            weights = (o.code, o.value_of_time_ct_per_s, o.distance_cost_ct_per_m)
            i, j, end_s, cost = best_insertion_cost_kernel(
                *weights, *schedule, *new, tt, timing.dist_array, n, boarding_s
            )
            return None if i < 0 else (i, j, end_s, cost)
        i, j, end_s = best_insertion_kernel(*schedule, *new, tt, n, boarding_s)
        return None if i < 0 else (i, j, end_s, end_s - float(vehicle.time_s))
