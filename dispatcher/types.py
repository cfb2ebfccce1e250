"""Inputs and outputs of one batch assignment step (the contract between world and dispatcher)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from services.domain import Request, Schedule, VehiclePlan
from services.ids import RequestId, VehicleId


@dataclass(frozen=True, slots=True)
class AssignmentConfig:
    """Limits that keep a batch fast. Counts, never wall-clock time-outs (determinism)."""

    method: Literal["v2rb", "insertion"] = "v2rb"
    max_candidate_requests: int = 12
    """Per vehicle: the requests (by pick-up reachability) considered for its bundles."""
    max_bundles_per_vehicle: int = 200
    """Per vehicle: V2RBs kept in total (the current bundle always among them)."""
    max_schedules_per_bundle: int = 3
    """Per bundle: best schedules kept to grow the next grade from."""
    reassign_unpicked: bool = True
    """May a request assigned earlier but not yet picked up move to another vehicle? True is the
    paper's eq. 9 (every assigned request exactly once, by any vehicle); False locks it to its
    vehicle (`--lock-assigned`, cheaper: docs/PERFORMANCE.md)."""
    ilp_time_limit_s: float = 30.0
    """Safety net only, in CP-SAT's deterministic seconds (load-independent; the wall-clock net
    is `dispatcher.ilp.WALL_LIMIT_FACTOR` times larger); a batch that hits it is flagged in
    BatchStats.ilp_hit_time_limit."""
    ilp_seed: int = 0
    """CP-SAT's random seed (it runs with one worker: the same seed gives the same solution)."""


@dataclass(frozen=True, slots=True)
class BatchInput:
    now_s: float
    vehicles: Sequence[VehiclePlan]
    """Every vehicle, sorted by id, with its current schedule and planning position."""
    new_requests: Sequence[Request]
    """Requests that arrived since the last batch, sorted by id."""
    requests: Mapping[RequestId, Request]
    """Every request referenced by a vehicle's schedule or on board, plus the new ones."""


@dataclass(frozen=True, slots=True)
class BatchStats:
    bundles: int = 0
    ilp_variables: int = 0
    ilp_status: str = ""
    ilp_hit_time_limit: bool = False
    ilp_objective_s: float = 0.0
    """Σ eq. 5 objective of the chosen bundles of the vehicles in the ILP (0 if none)."""
    shareable_pairs: int = 0
    """Request pairs found shareable (grade-2 condition) among those tested."""
    bundle_cap_hits: int = 0
    """Vehicles whose enumeration reached `max_bundles_per_vehicle`."""
    candidate_cap_hits: int = 0
    """Vehicles that reach more new requests than `max_candidate_requests` (some left out)."""

    def solver_counts(self) -> dict[str, float]:
        """This batch's part of `kpis.json`'s solver block (`services.solver_counts`)."""
        solved = self.ilp_status not in ("", "SKIPPED")
        return {
            "assignment_ilps": int(solved),
            "assignment_time_limit": int(self.ilp_hit_time_limit),
            "assignment_feasible": int(self.ilp_status == "FEASIBLE"),
            "assignment_unknown": int(self.ilp_status.startswith("FALLBACK")),
            "bundle_cap_vehicles": self.bundle_cap_hits,
            "candidate_cap_vehicles": self.candidate_cap_hits,
        }


@dataclass(frozen=True, slots=True)
class BatchResult:
    schedules: dict[VehicleId, Schedule]
    """New schedule of every vehicle whose schedule changed (others keep theirs)."""
    assigned: dict[RequestId, VehicleId]
    """Each new request that was assigned, and to which vehicle."""
    rejected: tuple[RequestId, ...]
    """New requests not assigned in their first batch: rejected (customers are impatient)."""
    stats: BatchStats = field(default_factory=BatchStats)
    reassigned: dict[RequestId, VehicleId] = field(default_factory=dict)
    """Requests assigned before and not yet picked up that moved to another vehicle (only with
    `AssignmentConfig.reassign_unpicked`)."""
