"""The assignment ILP of eq. 6–10 (paper §4.2), solved with CP-SAT: one bundle per vehicle.

    minimise   Σ_v Σ_m ρ_vm z_vm
    s.t.       Σ_m z_vm ≤ 1   ∀ v   (= 1 if the vehicle has mandatory requests: it keeps them)
               Σ z over bundles holding r ≤ 1   ∀ new request r
               Σ z over bundles holding r = 1   ∀ already-assigned request r
               z_vm ∈ {0, 1}
CP-SAT needs integer coefficients: ρ (seconds) is scaled by `OBJECTIVE_SCALE` and rounded, i.e.
bundle values are compared to 0.1 s. The solver runs with one worker and a fixed seed
(deterministic) and the full LP relaxation (linearization level 2). The limit is a budget of
CP-SAT's deterministic time (its work count, in about-seconds), so where it binds does not depend
on the machine's speed or load; a wall-clock limit `WALL_LIMIT_FACTOR` times larger stays behind
it as the last safety net. Hitting either is reported. A solve that ends with no solution
(UNKNOWN) is tried once more without the hint; a problem the solver still cannot solve
(infeasible, invalid, no solution within the limit) is an ordinary result: every vehicle keeps its
current bundle.

This is the only module of the dispatcher that imports OR-Tools.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from ortools.sat.python import cp_model

from dispatcher.bundles import VehicleBundles
from services.ids import RequestId, VehicleId

OBJECTIVE_SCALE = 10
"""Objective units per second: bundle values are rounded to 0.1 s."""

WALL_LIMIT_FACTOR = 10.0
"""The wall-clock safety net, as a multiple of the deterministic-time budget."""


@dataclass(frozen=True, slots=True)
class IlpSolution:
    chosen: dict[VehicleId, int]
    """Index into each vehicle's `bundles` of its chosen bundle; vehicles absent chose none."""
    status: str
    """CP-SAT status name; "FALLBACK:<status>" when the current bundles were kept instead."""
    hit_time_limit: bool
    objective_s: float
    """Σ ρ of the chosen bundles in seconds (unscaled), over the vehicles in the model."""
    variables: int


def current_choice(per_vehicle: Iterable[VehicleBundles]) -> dict[VehicleId, int]:
    """Every vehicle keeps its current bundle (index of the bundle flagged `is_current`)."""
    out: dict[VehicleId, int] = {}
    for vb in per_vehicle:
        for m, b in enumerate(vb.bundles):
            if b.is_current:
                out[vb.vehicle_id] = m
                break
    return out


def solve_assignment(
    per_vehicle: Sequence[VehicleBundles],
    *,
    new_requests: Sequence[RequestId],
    assigned_requests: Sequence[RequestId],
    time_limit_s: float,
    seed: int = 0,
) -> IlpSolution:
    """Choose at most one bundle per vehicle (eq. 6–10); `per_vehicle` sorted by vehicle id."""
    model = cp_model.CpModel()
    by_request: dict[RequestId, list[cp_model.IntVar]] = {}
    variables: list[tuple[VehicleId, int, cp_model.IntVar, int]] = []
    hint = current_choice(per_vehicle)
    for vb in per_vehicle:
        zs = []
        for m, b in enumerate(vb.bundles):
            z = model.new_bool_var(f"z_{vb.vehicle_id}_{m}")
            cost = round(b.objective_s * OBJECTIVE_SCALE)
            variables.append((vb.vehicle_id, m, z, cost))
            zs.append(z)
            for rid in b.request_ids:
                by_request.setdefault(rid, []).append(z)
            model.add_hint(z, hint.get(vb.vehicle_id) == m)
        if vb.mandatory_ids:
            model.add_exactly_one(zs)
        else:
            model.add_at_most_one(zs)
    for rid in sorted(set(new_requests)):
        if rid in by_request:
            model.add_at_most_one(by_request[rid])
    for rid in sorted(set(assigned_requests)):
        model.add_exactly_one(by_request.get(rid, []))
    model.minimize(sum(cost * z for _, _, z, cost in variables))

    status, solver = _solve(model, time_limit_s, seed)
    if status == cp_model.UNKNOWN:
        # No solution within the budget (the hint included): once more, without the hint.
        model.clear_hints()
        status, solver = _solve(model, time_limit_s, seed)
    name = solver.status_name(status)
    hit_limit = status in (cp_model.FEASIBLE, cp_model.UNKNOWN)
    if status in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        chosen = {v: m for v, m, z, _ in variables if solver.boolean_value(z)}
    else:
        name = f"FALLBACK:{name}"
        chosen = hint
    objective = sum(
        vb.bundles[chosen[v]].objective_s for vb in per_vehicle if (v := vb.vehicle_id) in chosen
    )
    return IlpSolution(chosen, name, hit_limit, objective, len(variables))


def _solve(
    model: cp_model.CpModel, time_limit_s: float, seed: int
) -> tuple[cp_model.CpSolverStatus, cp_model.CpSolver]:
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1
    solver.parameters.random_seed = seed
    # With one worker CP-SAT's default LP (level 1) is too weak for this set-packing model: with
    # reassignment a 1,000-variable batch did not prove optimality in 20 s; level 2 takes 0.1 s.
    solver.parameters.linearization_level = 2
    solver.parameters.max_deterministic_time = max(0.0, time_limit_s)
    solver.parameters.max_time_in_seconds = max(0.0, time_limit_s) * WALL_LIMIT_FACTOR
    # A stray SIGINT must not cut a batch short (the caller's process handles its signals).
    solver.parameters.catch_sigint_signal = False
    return solver.solve(model), solver


__all__ = [
    "OBJECTIVE_SCALE",
    "WALL_LIMIT_FACTOR",
    "IlpSolution",
    "current_choice",
    "solve_assignment",
]
