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

The model is written straight into CP-SAT's `CpModelProto` (`build_model`: index lists, the
variables as one parsed text block), not one `new_bool_var` / `add_hint` call per variable; it is
the same proto, variable for variable and constraint for constraint (tests/test_ilp_model.py).

This is the only module of the dispatcher that imports OR-Tools.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from ortools.sat.python import cp_model

from dispatcher.bundle_columns import BundleList, VehicleBundles, ilp_columns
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
        if isinstance(vb.bundles, BundleList):  # `fleet_bundles`' order: the current one first
            if len(vb.bundles):
                out[vb.vehicle_id] = 0
            continue
        for m, b in enumerate(vb.bundles):
            if b.is_current:
                out[vb.vehicle_id] = m
                break
    return out


@dataclass(frozen=True, slots=True)
class AssignmentModel:
    """The CP-SAT model of one batch and what its variables stand for."""

    model: cp_model.CpModel
    vehicle_of: list[VehicleId]
    """Variable index → its vehicle."""
    bundle_of: list[int]
    """Variable index → index of its bundle in the vehicle's `bundles`."""
    current: dict[VehicleId, int]
    """Each vehicle's current bundle (`current_choice`): the hint, and the answer of a failed
    solve."""


def build_model(
    per_vehicle: Sequence[VehicleBundles],
    *,
    new_requests: Sequence[RequestId],
    assigned_requests: Sequence[RequestId],
) -> AssignmentModel:
    """Eq. 6–10 as one CP-SAT model, written straight into its `CpModelProto`.

    Variable z_vm (named `z_<vehicle>_<m>`, domain {0, 1}) for every bundle, vehicle by vehicle
    in `per_vehicle`'s order, bundles in their order; then the constraints: one per vehicle
    (exactly one of its z if it has mandatory requests, else at most one), one per new request
    held by some bundle (sorted ids; at most one of the z holding it) and one per
    already-assigned request (sorted ids; exactly one of the z holding it, none: infeasible);
    the objective Σ round(ρ · `OBJECTIVE_SCALE`) z over the non-zero costs, in variable order;
    the hint: every vehicle's current bundle 1, all else 0. This is the proto that one
    `new_bool_var` / `add_hint` / `add_at_most_one` / `add_exactly_one` / `minimize(sum(...))`
    call at a time would build, without a Python object per variable."""
    hint = current_choice(per_vehicle)
    vehicle_of: list[VehicleId] = []
    bundle_of: list[int] = []
    names: list[str] = []
    hints: list[int] = []
    spans: list[tuple[int, int, bool]] = []
    for vb in per_vehicle:
        v, first, n = vb.vehicle_id, len(names), len(vb.bundles)
        vehicle_of += [v] * n
        bundle_of += range(n)
        names += [f"z_{v}_{m}" for m in range(n)]
        hints += [0] * n
        if (current := hint.get(v)) is not None:
            hints[first + current] = 1
        spans.append((first, first + n, bool(vb.mandatory_ids)))
    objective_s, pair_rid, pair_var = ilp_columns(per_vehicle)
    # round(ρ · scale) of each bundle: rint rounds half to even on the same float64, as round()
    costs = np.rint(objective_s * OBJECTIVE_SCALE).astype(np.int64)
    # the variables holding each request, in variable order (pairs sorted by request, variable)
    cut = (np.flatnonzero(np.diff(pair_rid)) + 1).tolist()
    lows, highs = [0, *cut], [*cut, len(pair_rid)]
    holding = pair_var.tolist()
    by_request: dict[RequestId, tuple[int, int]] = {}
    if len(pair_rid):
        spans_of = zip(lows, highs, strict=True)
        by_request = dict(zip(pair_rid[lows].tolist(), spans_of, strict=True))
    model = cp_model.CpModel()
    proto = model.proto
    # The proto's Python wrapper adds sub-messages one call at a time; one text block parsed in
    # C++ is the cheapest way to add a thousand named variables.
    text = "".join([f'variables{{name:"{name}" domain:0 domain:1}}' for name in names])
    if not proto.merge_text_format(text):
        raise RuntimeError("CP-SAT did not parse the assignment model's variables")
    add_constraint = proto.constraints.add
    for first, end, mandatory in spans:
        ct = add_constraint()
        (ct.exactly_one if mandatory else ct.at_most_one).literals.extend(range(first, end))
    for rid in sorted(set(new_requests)):
        if rid in by_request:
            lo, hi = by_request[rid]
            add_constraint().at_most_one.literals.extend(holding[lo:hi])
    for rid in sorted(set(assigned_requests)):
        lo, hi = by_request.get(rid, (0, 0))
        add_constraint().exactly_one.literals.extend(holding[lo:hi])
    proto.objective.scaling_factor = 1.0
    proto.objective.vars.extend(np.flatnonzero(costs).tolist())
    proto.objective.coeffs.extend(costs[costs != 0].tolist())
    if names:  # (touching the hint of an empty model would set an empty one)
        proto.solution_hint.vars.extend(range(len(names)))
        proto.solution_hint.values.extend(hints)
    return AssignmentModel(model, vehicle_of, bundle_of, hint)


def solve_assignment(
    per_vehicle: Sequence[VehicleBundles],
    *,
    new_requests: Sequence[RequestId],
    assigned_requests: Sequence[RequestId],
    time_limit_s: float,
    seed: int = 0,
) -> IlpSolution:
    """Choose at most one bundle per vehicle (eq. 6–10); `per_vehicle` sorted by vehicle id."""
    built = build_model(per_vehicle, new_requests=new_requests, assigned_requests=assigned_requests)
    model = built.model
    status, solver = _solve(model, time_limit_s, seed)
    if status == cp_model.UNKNOWN:
        # No solution within the budget (the hint included): once more, without the hint.
        model.clear_hints()
        status, solver = _solve(model, time_limit_s, seed)
    name = solver.status_name(status)
    hit_limit = status in (cp_model.FEASIBLE, cp_model.UNKNOWN)
    if status in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        values = solver.response_proto.solution
        chosen = {built.vehicle_of[k]: built.bundle_of[k] for k, x in enumerate(values) if x}
    else:
        name = f"FALLBACK:{name}"
        chosen = built.current
    objective = sum(
        vb.bundles[chosen[v]].objective_s for vb in per_vehicle if (v := vb.vehicle_id) in chosen
    )
    return IlpSolution(chosen, name, hit_limit, objective, len(built.vehicle_of))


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
    "AssignmentModel",
    "WALL_LIMIT_FACTOR",
    "IlpSolution",
    "build_model",
    "current_choice",
    "solve_assignment",
]
