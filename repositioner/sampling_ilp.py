"""Solve the sampling ILP (`repositioner.sampling_model`); the one module here importing OR-Tools.

Method "auto" (default): the LP relaxation first (GLOP, deterministic). Its optimal vertex is
often integral (the constraints are flow-like: prefix chains and availability chains), and an
integral LP optimum that passes an exact integer feasibility check is an optimal ILP solution, so
it is returned as is. Otherwise CP-SAT (one worker, deterministic) solves the integer model,
hinted with the rounded LP solution. Method "cp-sat" skips the LP. Measured on the benchmark city
(~18k variables, a loaded 2-core machine): GLOP 0.3-0.6 s, integral in 3 of 5 steps; where it was
not (a few dozen variables at 0.5), CP-SAT took 4-5 s. CP-SAT with default settings did not
reach the optimum in 60 s.

Time limits are a safety net only (`IlpResult.hit_time_limit` says when one was reached). CP-SAT's
is a budget of its deterministic time, so where it binds does not depend on the machine's load;
a wall-clock limit `WALL_LIMIT_FACTOR` times larger stays behind it, as behind GLOP (which has no
deterministic budget, and takes well under a second here). An empty problem, or one that no
solver solved, gives no moves, not an exception.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from ortools.linear_solver import linear_solver_pb2, pywraplp
from ortools.linear_solver.python import model_builder_helper as mbh
from ortools.sat.python import cp_model

from repositioner.sampling_model import IlpInput, LinearModel, build_model, read_solution

INTEGRAL_TOL = 1e-6
WALL_LIMIT_FACTOR = 10.0
"""The wall-clock safety nets, as a multiple of the time limit."""

__all__ = ["IlpInput", "IlpResult", "solve_sampling_ilp"]


@dataclass(frozen=True, slots=True)
class IlpResult:
    moves: dict[tuple[int, int], int]
    """First-stage moves (o, d) -> vehicles with o != d, sorted by (o, d): the executed part."""
    served: tuple[tuple[int, int, int, int, int], ...]
    """Chosen φ as (sample, vehicle u, cut k, bin T, from zone d), sorted."""
    status: str
    """OPTIMAL, FEASIBLE (time limit), EMPTY (nothing to decide) or the solver's failure status."""
    solver: str
    """"lp" (integral LP optimum), "cp-sat" or "" (not solved)."""
    objective_s: float
    """Objective in seconds (unscaled)."""
    hit_time_limit: bool
    variables: int

    def solver_counts(self) -> dict[str, float]:
        """This solve's part of `kpis.json`'s solver block (`services.solver_counts`)."""
        if self.status == "EMPTY":
            return {}
        return {
            "sampling_ilps": 1,
            "sampling_lp_integral": int(self.solver == "lp"),
            "sampling_cp_sat_optimal": int(self.solver == "cp-sat" and self.status == "OPTIMAL"),
            "sampling_cp_sat_feasible": int(self.solver == "cp-sat" and self.status == "FEASIBLE"),
            "sampling_unsolved": int(self.solver == ""),
        }


def solve_sampling_ilp(
    inp: IlpInput,
    *,
    time_limit_s: float = 60.0,
    method: Literal["auto", "cp-sat"] = "auto",
) -> IlpResult:
    """Build and solve the ILP; an empty or unsolved problem gives no moves."""
    sm = build_model(inp)
    if sm is None:
        return IlpResult({}, (), "EMPTY", "", 0.0, False, 0)
    lm = sm.model
    n_vars = len(lm.lb)
    hint = None
    if method == "auto":
        lp, hit = _solve_lp(lm, time_limit_s)
        if lp is not None:
            rounded = [round(v) for v in lp]
            if max(abs(a - b) for a, b in zip(lp, rounded, strict=True)) <= INTEGRAL_TOL:
                if lm.feasible(rounded):
                    moves, served = read_solution(sm, inp, rounded)
                    objective = lm.objective(rounded) / sm.scale
                    return IlpResult(moves, served, "OPTIMAL", "lp", objective, hit, n_vars)
            hint = rounded
    x, status, hit = _solve_cp(lm, time_limit_s, hint)
    if x is None:
        return IlpResult({}, (), status, "", 0.0, hit, n_vars)
    moves, served = read_solution(sm, inp, x)
    return IlpResult(moves, served, status, "cp-sat", lm.objective(x) / sm.scale, hit, n_vars)


def _solve_lp(lm: LinearModel, time_limit_s: float) -> tuple[list[float] | None, bool]:
    """Optimal LP-relaxation values (None if GLOP did not prove optimality), time limit hit."""
    solver = pywraplp.Solver.CreateSolver("GLOP")
    error = solver.LoadModelFromProto(_lp_proto(lm))  # first: loading may reset the solver
    if error:
        raise RuntimeError(f"sampling LP: OR-Tools did not load the model: {error}")
    solver.SetTimeLimit(int(time_limit_s * WALL_LIMIT_FACTOR * 1000))
    xs = solver.variables()
    status = solver.Solve()
    if status != pywraplp.Solver.OPTIMAL:
        return None, status == pywraplp.Solver.NOT_SOLVED
    return [var.solution_value() for var in xs], False


def _lp_proto(lm: LinearModel) -> linear_solver_pb2.MPModelProto:
    """The LP relaxation, minimised, loaded in bulk (rows and their terms in model order)."""
    # Any: the helper's bundled stub types its arrays as `ndarray[float64, ...]` (malformed)
    helper: Any = mbh.ModelBuilderHelper()
    lo, hi = lm.row_bounds()
    helper.fill_model_from_sparse_data(
        np.asarray(lm.lb, np.float64),
        np.asarray(lm.ub, np.float64),
        np.asarray(lm.cost, np.float64),
        lo,
        hi,
        lm.matrix().astype(np.float64),
    )
    return mbh.to_mpmodel_proto(helper)


def _solve_cp(
    lm: LinearModel, time_limit_s: float, hint: list[int] | None
) -> tuple[list[int] | None, str, bool]:
    """CP-SAT values (None if no solution), status name, time limit hit."""
    m = cp_model.CpModel()
    xs = [m.new_int_var(lo, hi, "") for lo, hi in zip(lm.lb, lm.ub, strict=True)]
    for vs, cs, lo, hi in lm.rows:
        expr = cp_model.LinearExpr.weighted_sum([xs[v] for v in vs], cs)
        if lo is None:
            m.add(expr <= hi)
        elif hi is None:
            m.add(expr >= lo)
        else:
            m.add_linear_constraint(expr, lo, hi)
    m.minimize(cp_model.LinearExpr.weighted_sum(xs, lm.cost))
    if hint is not None:
        for var, value, lo, hi in zip(xs, hint, lm.lb, lm.ub, strict=True):
            m.add_hint(var, min(max(value, lo), hi))
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1
    solver.parameters.max_deterministic_time = float(time_limit_s)
    solver.parameters.max_time_in_seconds = float(time_limit_s) * WALL_LIMIT_FACTOR
    solver.parameters.catch_sigint_signal = False
    # The bound comes from the LP (flow-like model): full linearisation; probing and symmetry
    # detection cost seconds of presolve here and buy nothing.
    solver.parameters.linearization_level = 2
    solver.parameters.cp_model_probing_level = 0
    solver.parameters.symmetry_level = 0
    status = solver.solve(m)
    hit = status in (cp_model.FEASIBLE, cp_model.UNKNOWN)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return None, solver.status_name(status), hit
    return [int(solver.value(v)) for v in xs], solver.status_name(status), hit
