"""The dispatcher service over a `FleetStore`: no FastAPI and no Redis here (see `core`).

core            DispatcherCore: requests, vehicles, events, the clock (the public API)
intake          new requests: checked one by one, stored in one transaction per call
lockstep        the batch grid, one batch, one repositioning tick (wait, orders, ack)
batch_writes    a BatchResult -> the store writes and the decisions answered (pure)
vehicle_events  the world's reports -> the VehiclePlan kept per vehicle (pure)
live_plans      live mode: a plan advanced to the batch time along its schedule (pure)
live_batch      live mode: one batch (the live rules, then as the replay's)
live_clock      live mode: the clock (speed, start) and each vehicle's last report
health          ok or degraded (a failed live batch), for /healthz
events          BatchEvent and the batch listeners
errors          the exceptions, each with its HTTP status
"""

from dispatcher.service.batch_writes import BatchDecisions
from dispatcher.service.core import Cancelled, ClockState, DispatcherCore
from dispatcher.service.errors import (
    AckTimeout,
    BadInput,
    Busy,
    Conflict,
    DispatcherError,
    NotFound,
)
from dispatcher.service.events import BatchEvent, BatchListener
from dispatcher.service.lockstep import ClockAnswer, WaitForAck
from dispatcher.service.vehicle_events import (
    DropoffReport,
    PickupReport,
    PositionReport,
    RepositioningEndReport,
    VehicleEvent,
)

__all__ = [
    "AckTimeout",
    "BadInput",
    "BatchDecisions",
    "BatchEvent",
    "BatchListener",
    "Busy",
    "Cancelled",
    "ClockAnswer",
    "ClockState",
    "Conflict",
    "DispatcherCore",
    "DispatcherError",
    "DropoffReport",
    "NotFound",
    "PickupReport",
    "PositionReport",
    "RepositioningEndReport",
    "VehicleEvent",
    "WaitForAck",
]
