"""Zone-level optimisation models of the comparison algorithms (the OR-Tools module of QT and Hor).

- `qt_flows`: the QT linear program (GLOP), continuous flows between zones;
- `hor_solve` / `hor_moves`: the Hor integer program (SCIP through pywraplp), solved to proven
  optimality or to a stated relative gap, with a time limit as a safety net only.

Both take plain arrays and return arrays; an empty or infeasible problem returns zero flows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ortools.linear_solver import pywraplp

# Hor is a multiple-knapsack problem: on the Chicago zones neither SCIP nor CP-SAT
# proves optimality in minutes (the LP bound stays up to ~1% above the best packing). Measured
# on the 24 calls of 06:00-12:00 of the default day (fleet 200, perfect forecast): a 1% relative
# gap was reached by all 24 in at most 2.8 s each (95 nodes); a 0.5% gap in at most 10.6 s; 0.1%
# not within 20 s for 7 of them. The former limit of 10 nodes stopped at gaps of up to 1.07%.
# A gap limit keeps the result independent of machine speed (SCIP runs single-threaded).
# The price: ε's tie-break (1e-6 per second of move, ~1e-4 of the objective) is below a 1% gap,
# so at the default gap ties in w λ are not guaranteed to go to the shorter move (mip_gap=0 is).
DEFAULT_HOR_GAP = 0.01
DEFAULT_HOR_TIME_LIMIT_S = 60.0
_CAP_SLACK = 1e-9
_PROVEN_GAP = 1e-9
"""A gap at or below this is proven optimality (round-off)."""


@dataclass(frozen=True, slots=True)
class HorSolution:
    moves: np.ndarray
    """Integer β (Z, Z); β_oo counts vehicles that stay (and supply o)."""
    status: str
    """"optimal" (proven), "gap" (stopped at the stated gap), "time_limit" (stopped by the safety
    limit, gap above the stated one), "empty" (nothing to decide) or "unsolved" (no moves)."""
    gap: float
    """Relative gap (bound - value) / value of the answer; 0 if proven or empty."""

    def solver_counts(self) -> dict[str, float]:
        """This solve's part of `kpis.json`'s solver block (`services.solver_counts`)."""
        if self.status == "empty":
            return {}
        return {
            "hor_solves": 1,
            "hor_stopped_at_gap": int(self.status == "gap"),
            "hor_time_limit": int(self.status == "time_limit"),
            "hor_unsolved": int(self.status == "unsolved"),
            "hor_gap_max": self.gap,
        }


def qt_flows(cost_s: np.ndarray, net_outflow: np.ndarray) -> np.ndarray:
    """Continuous β (Z, Z) minimising Σ c_od β_od with Σ_d (β_od − β_do) = net_outflow_o.

    Only arcs o ≠ d with a finite cost exist (the diagonal of the result is 0). The right-hand
    side is shifted to sum exactly to zero (it does analytically; this removes round-off)."""
    cost = np.asarray(cost_s, dtype=np.float64)
    rhs = np.asarray(net_outflow, dtype=np.float64)
    z = rhs.shape[0]
    flows = np.zeros((z, z))
    if z < 2 or not np.any(np.abs(rhs) > 1e-12):
        return flows
    rhs = rhs - rhs.mean()
    solver = pywraplp.Solver.CreateSolver("GLOP")
    arcs = [(o, d) for o in range(z) for d in range(z) if o != d and math.isfinite(cost[o, d])]
    beta = {arc: solver.NumVar(0.0, solver.infinity(), f"b_{arc[0]}_{arc[1]}") for arc in arcs}
    for o in range(z):
        out = [beta[(o, d)] for d in range(z) if (o, d) in beta]
        into = [beta[(d, o)] for d in range(z) if (d, o) in beta]
        solver.Add(solver.Sum(out) - solver.Sum(into) == float(rhs[o]))
    solver.Minimize(solver.Sum([float(cost[o, d]) * var for (o, d), var in beta.items()]))
    if solver.Solve() != pywraplp.Solver.OPTIMAL:
        return flows
    for (o, d), var in beta.items():
        flows[o, d] = max(0.0, var.solution_value())
    return flows


def hor_moves(
    cost_s: np.ndarray,
    idle: np.ndarray,
    demand: np.ndarray,
    *,
    horizon_s: float,
    mu: float,
    epsilon_per_s: float,
    mip_gap: float = DEFAULT_HOR_GAP,
    time_limit_s: float = DEFAULT_HOR_TIME_LIMIT_S,
) -> np.ndarray:
    """The moves of `hor_solve`."""
    return hor_solve(
        cost_s, idle, demand, horizon_s=horizon_s, mu=mu, epsilon_per_s=epsilon_per_s,
        mip_gap=mip_gap, time_limit_s=time_limit_s,
    ).moves  # fmt: skip


def hor_solve(
    cost_s: np.ndarray,
    idle: np.ndarray,
    demand: np.ndarray,
    *,
    horizon_s: float,
    mu: float,
    epsilon_per_s: float,
    mip_gap: float = DEFAULT_HOR_GAP,
    time_limit_s: float = DEFAULT_HOR_TIME_LIMIT_S,
) -> HorSolution:
    """Integer β (Z, Z) of the Hor program, and how it was solved.

    Maximise Σ_od (w_od λ_d − ε c_od) β_od, w_od = 1 − c_od / H, over arcs with c_od ≤ H,
    subject to Σ_d β_od ≤ I_o and Σ_o w_od β_od ≤ μ λ_d. Arcs whose objective coefficient is not
    positive are left out: they could only lower the objective. Vehicles not in any β_od stay.
    SCIP stops at proven optimality or once the relative gap is at most `mip_gap`;
    `time_limit_s` is a safety net (reported as status "time_limit" with the gap reached).
    """
    if not horizon_s > 0:
        raise ValueError(f"horizon_s must be > 0, got {horizon_s!r}")
    if not 0.0 <= mip_gap < 1.0:
        raise ValueError(f"mip_gap must be in [0, 1), got {mip_gap!r}")
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0, got {time_limit_s!r}")
    idle = np.asarray(idle, dtype=np.int64)
    lam = np.asarray(demand, dtype=np.float64)
    cost = np.asarray(cost_s, dtype=np.float64)
    z = idle.shape[0]
    moves = np.zeros((z, z), dtype=np.int64)
    cap = mu * lam
    arcs = _hor_arcs(cost, idle, lam, cap, horizon_s, epsilon_per_s)
    if not arcs:
        return HorSolution(moves, "empty", 0.0)

    solver = _scip()
    beta = {(o, d): solver.IntVar(0, upper, f"b_{o}_{d}") for o, d, _, _, upper in arcs}
    for o in range(z):
        out = [beta[(oo, d)] for oo, d, _, _, _ in arcs if oo == o]
        if out:
            solver.Add(solver.Sum(out) <= int(idle[o]))
    for d in range(z):
        into = [w * beta[(o, dd)] for o, dd, _, w, _ in arcs if dd == d]
        if into:
            solver.Add(solver.Sum(into) <= float(cap[d]) + _CAP_SLACK)
    solver.Maximize(solver.Sum([gain * beta[(o, d)] for o, d, gain, _, _ in arcs]))
    solver.SetSolverSpecificParametersAsString(f"limits/gap = {float(mip_gap)!r}\n")
    solver.SetTimeLimit(int(math.ceil(time_limit_s * 1000)))
    status = solver.Solve()
    if status not in (pywraplp.Solver.OPTIMAL, pywraplp.Solver.FEASIBLE):
        return HorSolution(moves, "unsolved", 0.0)
    for (o, d), var in beta.items():
        moves[o, d] = int(round(var.solution_value()))
    value, bound = solver.Objective().Value(), solver.Objective().BestBound()
    gap = max(0.0, (bound - value) / abs(value)) if value else 0.0
    if status == pywraplp.Solver.FEASIBLE and gap > mip_gap:
        kind = "time_limit"
    else:
        kind = "optimal" if gap <= _PROVEN_GAP else "gap"
    return HorSolution(_within_caps(moves, cost, cap, horizon_s), kind, gap)


def _scip() -> pywraplp.Solver:
    solver = pywraplp.Solver.CreateSolver("SCIP")
    if solver is None:  # an OR-Tools build without SCIP
        raise RuntimeError("OR-Tools was built without SCIP, which the Hor program needs")
    return solver


def _hor_arcs(
    cost: np.ndarray,
    idle: np.ndarray,
    lam: np.ndarray,
    cap: np.ndarray,
    horizon_s: float,
    epsilon_per_s: float,
) -> list[tuple[int, int, float, float, int]]:
    """(o, d, gain, weight w_od, upper bound) of every arc worth a variable."""
    z = idle.shape[0]
    arcs = []
    for o in range(z):
        if idle[o] <= 0:
            continue
        for d in range(z):
            c = float(cost[o, d]) if o != d else 0.0
            if not (math.isfinite(c) and c <= horizon_s):
                continue
            w = 1.0 - c / horizon_s
            gain = w * float(lam[d]) - epsilon_per_s * c
            if gain <= 0 or w <= 0:
                continue
            upper = int(min(idle[o], math.floor((cap[d] + _CAP_SLACK) / w)))
            if upper > 0:
                arcs.append((o, d, gain, w, upper))
    return arcs


def _within_caps(
    moves: np.ndarray, cost: np.ndarray, cap: np.ndarray, horizon_s: float
) -> np.ndarray:
    """Drop the farthest arrivals of any zone the solver's 1e-6 tolerance let exceed μ λ_d."""
    z = moves.shape[0]
    c = cost.copy()
    np.fill_diagonal(c, 0.0)
    weight = np.where(moves > 0, 1.0 - c / horizon_s, 0.0)
    for d in range(z):
        while (weight[:, d] * moves[:, d]).sum() > cap[d] + _CAP_SLACK:
            farthest = max(np.flatnonzero(moves[:, d]), key=lambda o: (c[o, d], o))
            moves[farthest, d] -= 1
    return moves
