"""Service rules that differ between the paper's setting and FleetPy's: when a request is
released (and its wait counted from), and how its detour limit is measured.

  - release "request" (the paper's): a request is known at its request time and handed to the
    next batch; its wait counts from the request time.
    release "floored" (FleetPy's): its time is floored to the batch step (FleetPy's simulation
    time step), so the batch at that step sees it and its wait counts from there.
  - detour limit "paper": the drop-off arrives by the pick-up's departure + (1 + detour) × direct
    time. "fleetpy": by the start of boarding + (1 + detour) × (direct time + boarding)
    (TUM-VT/FleetPy, src/fleetctrl/planning/PlanRequest.py, `max_trip_time`, checked against the
    pick-up's boarding start in VehiclePlan.py). A pick-up's departure is always its boarding
    start + `boarding_s` (services/schedule_kernel.py), so FleetPy's limit is the ride time
    (1 + detour) × (direct + boarding) − boarding from the departure, exactly.

Both live in `ServiceParams` (`release`, `detour_limit`) so `kpis.json` records them with the
other parameters; `Request.create` applies them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from services.domain import ServiceParams

RELEASES = ("request", "floored")
DETOUR_LIMITS = ("paper", "fleetpy")


def check_rules(params: ServiceParams) -> None:
    if params.release not in RELEASES:
        raise ValueError(f"release {params.release!r} is unknown; choose one of {list(RELEASES)}")
    if params.detour_limit not in DETOUR_LIMITS:
        raise ValueError(
            f"detour_limit {params.detour_limit!r} is unknown; choose one of {list(DETOUR_LIMITS)}"
        )


def release_time_s(time_s: Any, params: ServiceParams) -> Any:
    """When the request is released to the dispatcher (and its wait starts); a float or a numpy
    array of them (the forward simulation's drawn requests)."""
    if params.release == "floored":
        step = params.batch_interval_s
        return np.floor(time_s / step) * step
    return time_s


def max_ride_time_s(direct_time_s: Any, params: ServiceParams) -> Any:
    """The longest ride from the pick-up's departure to the drop-off's arrival (float or array)."""
    factor = 1.0 + params.max_detour
    if params.detour_limit == "fleetpy":
        return factor * (direct_time_s + params.boarding_s) - params.boarding_s
    return direct_time_s * factor
