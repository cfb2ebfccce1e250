"""One batch assignment step: V2RB enumeration + ILP (paper §4.2), or the insertion heuristic.

A new request not assigned in its first batch is rejected. Vehicles and requests are processed in
sorted id order whatever the input order, so the same batch gives the same result.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import combinations

from dispatcher.bundle_kernel import MAX_CANDIDATES
from dispatcher.bundles import Shareability, VehicleBundles, fleet_bundles, unpicked_ids
from dispatcher.candidates import capped_candidate_lists
from dispatcher.ilp import current_choice, solve_assignment
from dispatcher.insertion import assign_by_insertion
from dispatcher.types import AssignmentConfig, BatchInput, BatchResult, BatchStats
from services.domain import Request, Schedule, ServiceParams, VehiclePlan
from services.ids import RequestId, VehicleId
from services.schedules import Timing


def assign_batch(
    inp: BatchInput,
    *,
    timing: Timing,
    params: ServiceParams,
    config: AssignmentConfig,
) -> BatchResult:
    """Assign the batch's new requests to vehicles; see `AssignmentConfig` for the method."""
    _check_config(config)
    vehicles = sorted(inp.vehicles, key=lambda v: v.id)
    new = sorted(inp.new_requests, key=lambda r: r.id)
    unpicked = {v.id: unpicked_ids(v) for v in vehicles}
    owner = _owners(vehicles, unpicked)
    _check_new(new, owner)
    requests: Mapping[RequestId, Request] = inp.requests
    missing = sorted(rid for rid in owner if rid not in requests)
    if missing:
        raise KeyError(f"requests: requests {missing} held by vehicles are missing")
    if any(r.id not in requests for r in new):
        requests = {**requests, **{r.id: r for r in new}}
    if config.method == "insertion":
        schedules, assigned = assign_by_insertion(vehicles, new, requests, timing, params)
        rejected = tuple(r.id for r in new if r.id not in assigned)
        return BatchResult(schedules, assigned, rejected)
    return _assign_v2rb(vehicles, new, owner, unpicked, requests, timing, params, config)


def _assign_v2rb(
    vehicles: Sequence[VehiclePlan],
    new: Sequence[Request],
    owner: Mapping[RequestId, VehicleId],
    unpicked: Mapping[VehicleId, tuple[RequestId, ...]],
    requests: Mapping[RequestId, Request],
    timing: Timing,
    params: ServiceParams,
    config: AssignmentConfig,
) -> BatchResult:
    reassign = config.reassign_unpicked
    pool = list(new)
    known: list[tuple[RequestId, RequestId]] = []
    if reassign:
        pool += [requests[rid] for rid in sorted(rid for ids in unpicked.values() for rid in ids)]
        pool.sort(key=lambda r: r.id)
        for ids in unpicked.values():  # pooled in one schedule now: shareable by evidence
            known += combinations(ids, 2)
    share = Shareability(timing, capacity_seats=params.capacity_seats, known=known)
    always = [[requests[rid] for rid in unpicked[v.id]] if reassign else [] for v in vehicles]
    candidates, bound = capped_candidate_lists(
        vehicles, pool, timing, limit=config.max_candidate_requests, always=always
    )
    candidate_cap_hits = sum(bound)
    per_vehicle: list[VehicleBundles] = fleet_bundles(
        vehicles,
        candidates,
        requests=requests,
        timing=timing,
        params=params,
        shareability=share,
        reassign_unpicked=reassign,
        max_bundles=config.max_bundles_per_vehicle,
        max_schedules=config.max_schedules_per_bundle,
    )
    # A vehicle whose only bundle is its current one, holding only its mandatory requests, has no
    # choice: it keeps that bundle and stays out of the ILP.
    in_model = [vb for vb in per_vehicle if vb.has_choice()]
    chosen = current_choice(per_vehicle)
    status, hit_limit, objective, n_vars = "SKIPPED", False, 0.0, 0
    if in_model:
        modelled = {vb.vehicle_id for vb in in_model}
        sol = solve_assignment(
            in_model,
            new_requests=[r.id for r in new],
            assigned_requests=[rid for rid in sorted(owner) if owner[rid] in modelled],
            time_limit_s=config.ilp_time_limit_s,
            seed=config.ilp_seed,
        )
        for vb in in_model:
            if vb.vehicle_id in sol.chosen:
                chosen[vb.vehicle_id] = sol.chosen[vb.vehicle_id]
            else:
                del chosen[vb.vehicle_id]
        status, hit_limit, objective, n_vars = (
            sol.status,
            sol.hit_time_limit,
            sol.objective_s,
            sol.variables,
        )
    new_ids = {r.id for r in new}
    schedules: dict[VehicleId, Schedule] = {}
    assigned: dict[RequestId, VehicleId] = {}
    reassigned: dict[RequestId, VehicleId] = {}
    for v, vb in zip(vehicles, per_vehicle, strict=True):
        m = chosen.get(v.id)
        if m is None:
            if v.schedule:
                schedules[v.id] = ()
            continue
        if vb.unchanged(m):  # its own plan: its own requests, nothing new or moved
            continue
        bundle = vb.bundles[m]
        if (schedule := bundle.schedule) != v.schedule:
            schedules[v.id] = schedule
        for rid in bundle.request_ids:
            if rid in new_ids:
                assigned[rid] = v.id
            elif owner.get(rid) != v.id:
                reassigned[rid] = v.id
    stats = BatchStats(
        bundles=sum(len(vb.bundles) for vb in per_vehicle),
        ilp_variables=n_vars,
        ilp_status=status,
        ilp_hit_time_limit=hit_limit,
        ilp_objective_s=objective,
        shareable_pairs=share.shareable_pairs,
        bundle_cap_hits=sum(vb.cap_hit for vb in per_vehicle),
        candidate_cap_hits=candidate_cap_hits,
    )
    rejected = tuple(r.id for r in new if r.id not in assigned)
    return BatchResult(
        schedules, dict(sorted(assigned.items())), rejected, stats, dict(sorted(reassigned.items()))
    )


def _owners(
    vehicles: Sequence[VehiclePlan], unpicked: Mapping[VehicleId, tuple[RequestId, ...]]
) -> dict[RequestId, VehicleId]:
    """Request -> vehicle for every request on board or assigned (`unpicked`: each vehicle's
    `unpicked_ids`); rejects inconsistent input."""
    owner: dict[RequestId, VehicleId] = {}
    previous: VehicleId | None = None
    for v in vehicles:
        if previous is not None and v.id == previous:
            raise ValueError(f"vehicles: vehicle id {v.id} appears twice")
        previous = v.id
        for rid in (*v.onboard, *unpicked[v.id]):
            if rid in owner:
                raise ValueError(
                    f"vehicles: request {rid} is held by vehicles {owner[rid]} and {v.id}"
                )
            owner[rid] = v.id
    return owner


def _check_new(new: Sequence[Request], owner: Mapping[RequestId, VehicleId]) -> None:
    seen: set[RequestId] = set()
    for r in new:
        if r.id in seen:
            raise ValueError(f"new_requests: request id {r.id} appears twice")
        if r.id in owner:
            raise ValueError(
                f"new_requests: request {r.id} is already held by vehicle {owner[r.id]}"
            )
        seen.add(r.id)


def _check_config(config: AssignmentConfig) -> None:
    if config.method not in ("v2rb", "insertion"):
        raise ValueError(
            f"AssignmentConfig.method must be 'v2rb' or 'insertion', not {config.method!r}"
        )
    for name in ("max_bundles_per_vehicle", "max_schedules_per_bundle"):
        if getattr(config, name) < 1:
            raise ValueError(f"AssignmentConfig.{name} must be >= 1, not {getattr(config, name)}")
    if not 0 <= config.max_candidate_requests <= MAX_CANDIDATES:
        raise ValueError(
            f"AssignmentConfig.max_candidate_requests must be in 0..{MAX_CANDIDATES}, "
            f"not {config.max_candidate_requests}"
        )


__all__ = ["assign_batch"]
