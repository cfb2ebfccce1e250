"""`DispatcherSettings`: every option of the dispatcher service, from the environment
(`RIDEPOOL_DISPATCHER_*`) or given by `ridepool dispatcher`'s command line."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from dispatcher.types import AssignmentConfig
from services.cli_options import DEFAULT_END_S
from services.scenario_build import FLEETPY_DEMANDS, ScenarioConfig
from services.state.keys import Keys


class DispatcherSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RIDEPOOL_DISPATCHER_", extra="forbid")

    redis_url: str = "redis://127.0.0.1:6379/0"
    run: str = "default"
    """The run's name: its Redis keys are under `ridepool:{run}` (shared with the worker)."""
    scenario: Literal["chicago", "fleetpy-example"] = "chicago"
    trips: Path | None = None
    graphml: Path | None = None
    demand: str = "example_400"
    date: str | None = None
    all_dates: bool = False
    """A trips file of several dates: stack them on one day (else it must hold one date)."""
    subsample: float | None = None
    time_factor: float | None = None
    routing: Literal["dense", "on-demand", "auto"] = "auto"
    seed: int = 0
    start_s: float = Field(default=0.0, allow_inf_nan=False)
    end_s: float | None = Field(default=None, allow_inf_nan=False)
    """The slice end (last request time, exclusive); default 24 h, fleetpy-example 2 h."""
    clock: Literal["replay", "live"] = "replay"
    assignment: Literal["v2rb", "insertion"] = "v2rb"
    lock_assigned: bool = False
    """Keep a request assigned but not yet picked up with its vehicle (default: any vehicle may
    take it, the paper's eq. 9; `AssignmentConfig.reassign_unpicked`)."""
    repositioning: bool = True
    """Wait for the repositioner at every tick; False runs without repositioning."""
    repositioning_interval_s: float = Field(default=900.0, gt=0, allow_inf_nan=False)
    keep_s: float = Field(default=7 * 24 * 3600.0, gt=0, allow_inf_nan=False)
    """How long the keys of a finished run (its last batch committed) are kept (7 days)."""
    auth: bool = True
    """Require a token on every endpoint but /healthz (`dispatcher.api.auth`); False only on a
    loopback address (`ridepool dispatcher --no-auth` checks)."""
    ack_timeout_s: float = Field(default=120.0, gt=0, allow_inf_nan=False)
    """How long `POST /clock` waits for the repositioner's acknowledgement of a tick."""
    max_snap_m: float = Field(default=500.0, gt=0, allow_inf_nan=False)
    """A {lat, lon} farther than this from every access node is refused (422)."""
    max_body_bytes: int = Field(default=1 << 20, gt=0)
    """Largest request body (413 beyond it), but for the bulk calls."""
    max_bulk_body_bytes: int = Field(default=32 << 20, gt=0)
    """Largest body of the bulk calls: POST /requests/bulk, /vehicles/bulk, /vehicles/events
    and /clock (which carries a step's reports and requests)."""
    speed: float = Field(default=1.0, gt=0, le=1e6, allow_inf_nan=False)
    """Live mode: clock seconds per wall second."""
    time_of_day: bool = False
    """Live mode: the clock starts at the current local time of day, not at `start_s`."""
    offline_after_s: float | None = Field(default=600.0, gt=0, allow_inf_nan=False)
    """Live mode: clock seconds without a report after which a vehicle gets no new requests."""

    @field_validator("run")
    @classmethod
    def _run_name(cls, run: str) -> str:
        Keys.for_run(run)  # raises for a name that cannot be a key prefix
        return run

    @field_validator("demand")
    @classmethod
    def _demand(cls, demand: str) -> str:
        if demand not in FLEETPY_DEMANDS:
            raise ValueError(f"demand={demand!r}: choose one of {list(FLEETPY_DEMANDS)}")
        return demand

    @property
    def key_prefix(self) -> str:
        return Keys.for_run(self.run).prefix

    @property
    def slice_end_s(self) -> float:
        return DEFAULT_END_S[self.scenario] if self.end_s is None else self.end_s

    def live_start_s(self, now: datetime | None = None) -> float | None:
        """Where the live clock starts: the local time of day (`time_of_day`), else None (the
        slice start). `ValueError` if the time of day is not before the slice end."""
        if not self.time_of_day:
            return None
        t = now or datetime.now().astimezone()
        tod_s = t.hour * 3600.0 + t.minute * 60.0 + t.second + t.microsecond / 1e6
        if tod_s >= self.slice_end_s:
            raise ValueError(
                f"time_of_day: it is {t:%H:%M:%S}, after the slice end ({self.slice_end_s} s)"
            )
        return tod_s  # before the slice start: the clock runs, the first batch waits for it

    def scenario_config(self) -> ScenarioConfig:
        return ScenarioConfig(
            name=self.scenario,
            trips=self.trips,
            graphml=self.graphml,
            demand=self.demand,
            date=self.date,
            all_dates=self.all_dates,
            subsample=self.subsample,
            seed=self.seed,
            time_factor=self.time_factor,
            routing=self.routing,
        )

    def assignment_config(self) -> AssignmentConfig:
        return AssignmentConfig(method=self.assignment, reassign_unpicked=not self.lock_assigned)
