"""A fleet's schedules and planning positions as rows of arrays, for `best_vehicle_kernel`.

One row per vehicle; a row is rewritten only when that vehicle's position or schedule changes,
so finding the best vehicle for a request is one compiled call, not one call per vehicle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from services.domain import Request, VehiclePlan
from services.objective import best_vehicle_cost_kernel
from services.schedule_arrays import ScheduleArrays
from services.schedule_kernel import best_vehicle_kernel

if TYPE_CHECKING:
    from services.schedules import Timing


class FleetArrays:
    """Rows 0..size-1 of a fleet (grown on demand; unset rows are never candidates)."""

    def __init__(self, size: int, *, stops: int = 8) -> None:
        self.pos_node = np.zeros(size, dtype=np.int64)
        self.pos_time = np.zeros(size, dtype=np.float64)
        self.load = np.zeros(size, dtype=np.int64)
        self.cap = np.zeros(size, dtype=np.int64)
        self.end_s = np.zeros(size, dtype=np.float64)
        self.lens = np.zeros(size, dtype=np.int64)
        self.nodes = np.zeros((size, stops), dtype=np.int64)
        self.pick_of = np.zeros((size, stops), dtype=np.int64)
        self.floats = np.zeros((size, stops, 4), dtype=np.float64)

    def set_position(self, row: int, plan: VehiclePlan, end_s: float) -> None:
        """Where and when the vehicle of `row` plans from, and when its schedule ends."""
        self.pos_node[row] = plan.node
        self.pos_time[row] = plan.time_s
        self.load[row] = len(plan.onboard)
        self.cap[row] = plan.capacity_seats
        self.end_s[row] = end_s

    def set_schedule(self, row: int, arrays: ScheduleArrays) -> None:
        m = len(arrays)
        if m > self.nodes.shape[1]:
            self._grow(max(m, 2 * self.nodes.shape[1]))
        self.lens[row] = m
        self.nodes[row, :m] = arrays.nodes
        self.pick_of[row, :m] = arrays.pick_of
        self.floats[row, :m] = arrays.floats

    def _grow(self, stops: int) -> None:
        size, old = self.nodes.shape
        for name in ("nodes", "pick_of", "floats"):
            arr = getattr(self, name)
            wider = np.zeros((size, stops, *arr.shape[2:]), dtype=arr.dtype)
            wider[:, :old] = arr
            setattr(self, name, wider)

    def best_vehicle(
        self, candidates: np.ndarray, request: Request, timing: Timing
    ) -> tuple[int, int, int] | None:
        """(row, pick-up position, drop-off position) of the best insertion, or None: the one
        raising its vehicle's objective value least (eq. 5: its end time)."""
        o = timing.objective
        fleet = (
            np.ascontiguousarray(candidates, dtype=np.int64),
            self.pos_node,
            self.pos_time,
            self.load,
            self.cap,
            self.end_s,
            self.lens,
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
            v, i, j = best_vehicle_cost_kernel(
                *weights, *fleet, *new, tt, timing.dist_array, n, boarding_s
            )
        else:
            v, i, j = best_vehicle_kernel(*fleet, *new, tt, n, boarding_s)
        return None if v < 0 else (v, i, j)
