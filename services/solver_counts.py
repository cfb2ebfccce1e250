"""Counts of the solvers' shortcuts, summed over a run into `kpis.json`'s `solver` block.

Each step (an assignment batch, a repositioning call) reports a small `{name: number}` dict with
names from `SOLVER_KEYS`; `merge` adds them up (the `*_max` keys take the largest value). The
block always holds every key, so two runs compare key by key. A shortcut is a count that means
an answer was not proven optimal within the model as configured (`SHORTCUT_KEYS`); the run's
summary warns when any of them is non-zero (`warning_line`).

Keys:
  assignment_ilps            batches whose assignment ILP was solved (vehicles with a choice)
  assignment_time_limit      ... that hit the ILP's limit (a safety net: 30 s of CP-SAT's
                             deterministic time)
  assignment_feasible        ... answered FEASIBLE (time limit with a solution: not proven)
  assignment_unknown         ... answered UNKNOWN or worse: every vehicle kept its bundle, so
                             the batch's new requests were all rejected
  bundle_cap_vehicles        vehicle-batches whose V2RB enumeration reached the bundle cap
  candidate_cap_vehicles     vehicle-batches with more reachable requests than the candidate cap
  sampling_ilps              sampling ILPs with something to decide
  sampling_lp_integral       ... solved by an integral LP optimum (optimal)
  sampling_cp_sat_optimal    ... solved by CP-SAT to optimality
  sampling_cp_sat_feasible   ... stopped by the time limit with a solution (not proven)
  sampling_unsolved          ... with no solution (no moves were sent)
  hor_solves                 Hor integer programs solved
  hor_stopped_at_gap         ... stopped at the stated relative gap, optimality not proven
  hor_time_limit             ... stopped by the safety time limit (gap above the stated one)
  hor_unsolved               ... with no solution (no moves were sent)
  hor_gap_max                largest relative gap (bound - value) / value of any Hor solve
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

SOLVER_KEYS = (
    "assignment_ilps",
    "assignment_time_limit",
    "assignment_feasible",
    "assignment_unknown",
    "bundle_cap_vehicles",
    "candidate_cap_vehicles",
    "sampling_ilps",
    "sampling_lp_integral",
    "sampling_cp_sat_optimal",
    "sampling_cp_sat_feasible",
    "sampling_unsolved",
    "hor_solves",
    "hor_stopped_at_gap",
    "hor_time_limit",
    "hor_unsolved",
    "hor_gap_max",
)
SHORTCUT_KEYS = (
    "assignment_time_limit",
    "assignment_feasible",
    "assignment_unknown",
    "bundle_cap_vehicles",
    "candidate_cap_vehicles",
    "sampling_cp_sat_feasible",
    "sampling_unsolved",
    "hor_stopped_at_gap",
    "hor_time_limit",
    "hor_unsolved",
)

Counts = dict[str, float]


def empty_block() -> dict[str, Any]:
    """Every key at zero (counts as ints, the gap as a float)."""
    return {k: 0.0 if k.endswith("_max") else 0 for k in SOLVER_KEYS}


def merge(total: dict[str, Any], part: Mapping[str, Any]) -> dict[str, Any]:
    """`total` plus one step's counts, in place (and returned); unknown names are an error."""
    for name, value in part.items():
        if name not in total:
            raise KeyError(f"solver count {name!r} is not one of {', '.join(SOLVER_KEYS)}")
        if name.endswith("_max"):
            total[name] = max(float(total[name]), float(value))
        else:
            total[name] = total[name] + int(value)
    return total


def shortcuts(block: Mapping[str, Any]) -> dict[str, Any]:
    """The non-zero shortcut counts of a block."""
    return {k: block[k] for k in SHORTCUT_KEYS if block.get(k)}


def warning_line(block: Mapping[str, Any] | None) -> str | None:
    """One line naming every non-zero shortcut count, or None when there is none."""
    if not block:
        return None
    found = shortcuts(block)
    if not found:
        return None
    parts = [f"{k}={v}" for k, v in found.items()]
    if any(k.startswith("hor_") for k in found):
        parts.append(f"hor_gap_max={float(block.get('hor_gap_max', 0.0)):.4g}")
    return "warning: solver shortcuts in this run (kpis.json 'solver'): " + ", ".join(parts)
