"""Benchmark: the assignment ILP alone, this checkout's `dispatcher/ilp.py` next to another's.

    python benchmarks/bench_ilp.py capture --out /tmp/ilp.pkl simulate --trips <csv> --fleet 460
        --start 16h --end 17h --repositioning sampling --forecast perfect --workers 1 --out /tmp/x
    python benchmarks/bench_ilp.py compare --old /tmp/old-checkout --batches /tmp/ilp.pkl [--reps 3]
    python benchmarks/bench_ilp.py lp --batches /tmp/ilp.pkl
    python benchmarks/bench_ilp.py floor --batches /tmp/ilp.pkl [--json /tmp/floor.json]
    python benchmarks/bench_ilp.py highs --batches /tmp/ilp.pkl [--every 10]

`capture` runs `ridepool simulate` with the given arguments in this process and saves every
`solve_assignment` call's input (the bundles without their schedule tables, which the ILP does
not read) and answer. `compare` loads the other checkout's `dispatcher/ilp.py` as a second module
(its other imports are this checkout's) and calls both `solve_assignment`s on every saved batch,
alternating which goes first; it fails if the two answers differ (chosen bundles, status,
objective, variable count, limit flag) or differ from the captured answer, and prints CPU seconds
(`time.process_time`) per call: median, p95, sum, for old and new.

`floor` measures what the ILP costs however fast the rest of a batch gets: per saved batch, the
wall and CPU time of `build_model` and of CP-SAT's solve call alone (`_solve`, the model built),
and CP-SAT's own `wall_time` in its response, with the answer checked against the captured one.
The solve is the same proto with the same parameters as in the run, so its time is a floor for a
batch whose choices must stay CP-SAT's.

`highs` asks whether another free exact solver is faster on the same models: every `--every`-th
saved batch's model, as `lp_arrays` reads it, solved as a 0/1 program by HiGHS (scipy's `milp`,
`mip_rel_gap=0`: proven optimal) and by CP-SAT as the dispatcher calls it, alternating which goes
first; wall seconds of each solve (HiGHS's includes reading the proto), and in how many batches
the two reach the same objective and choose the same variables. The dispatcher does not use HiGHS.

`lp` (a measurement of "the LP relaxation first, CP-SAT only if it is fractional"; the dispatcher
does not do this) solves every saved batch twice: with this checkout's `solve_assignment`
(CP-SAT) and as the LP relaxation of the very model `build_model` writes (its variables in
[0, 1], its at-most-one / exactly-one rows, its scaled integer objective), loaded in bulk into an
MPModelProto (`model_builder_helper.fill_model_from_sparse_data`, as
`repositioner.sampling_ilp` does) and solved by GLOP. Per batch: CPU of each side (the LP's is
`build_model` + reading its proto + loading + GLOP), whether GLOP's optimum is integral (every
value within `LP_INTEGRAL_TOL` of 0 or 1) and exactly feasible, whether its scaled objective
equals CP-SAT's (and its Σ ρ in seconds, unrounded), whether it chooses the same bundles; the
CPU of "LP first" (the LP, plus CP-SAT where the LP is not integral). Prints a table and a JSON
summary.
"""

from __future__ import annotations

import argparse
import atexit
import importlib.util
import json
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from ortools.linear_solver import pywraplp
from ortools.linear_solver.python import model_builder_helper as mbh

import dispatcher.batch as batch
import dispatcher.ilp as new_ilp
from dispatcher.bundles import Bundle, VehicleBundles


def light(per_vehicle) -> list[VehicleBundles]:
    """The bundles as the ILP reads them: ids, values, current flags; no schedules."""
    return [
        VehicleBundles(vb.vehicle_id, tuple(
            Bundle(b.vehicle_id, b.request_ids, b.optional_ids, b.end_s, b.objective_s,
                   b.is_current)
            for b in vb.bundles
        ), vb.mandatory_ids, vb.cap_hit)
        for vb in per_vehicle
    ]  # fmt: skip


def capture(out: Path, argv: list[str]) -> int:
    saved: list = []
    solve = batch.solve_assignment

    def recording(per_vehicle, **kw):
        sol = solve(per_vehicle, **kw)
        saved.append((light(per_vehicle), {k: list(v) if isinstance(v, list) else v
                                           for k, v in kw.items()}, sol))  # fmt: skip
        return sol

    batch.solve_assignment = recording
    atexit.register(lambda: out.write_bytes(pickle.dumps(saved)))
    from simulator_client.cli.main import main as cli

    return int(cli(argv) or 0)


def answer(sol) -> tuple:
    return (sol.chosen, sol.status, sol.objective_s, sol.variables, sol.hit_time_limit)


def compare(old_checkout: Path, batches: Path, reps: int) -> int:
    spec = importlib.util.spec_from_file_location("old_ilp", old_checkout / "dispatcher" / "ilp.py")
    assert spec is not None and spec.loader is not None
    old_ilp = importlib.util.module_from_spec(spec)
    sys.modules["old_ilp"] = old_ilp
    spec.loader.exec_module(old_ilp)
    saved = pickle.loads(batches.read_bytes())
    times: dict[str, list[float]] = {"old": [], "new": []}
    for rep in range(reps):
        for i, (per_vehicle, kw, sol) in enumerate(saved):
            sides = [("old", old_ilp), ("new", new_ilp)]
            got = {}
            for name, module in sides if (i + rep) % 2 == 0 else sides[::-1]:
                t0 = time.process_time()
                got[name] = module.solve_assignment(per_vehicle, **kw)
                times[name].append(time.process_time() - t0)
            if not answer(got["old"]) == answer(got["new"]) == answer(sol):
                print(f"batch {i}: the answers differ", file=sys.stderr)
                return 1
    variables = [sol.variables for _, _, sol in saved]
    print(f"{len(saved)} batches x {reps}, variables median {np.median(variables):.0f} max "
          f"{max(variables)}: identical answers")  # fmt: skip
    for name, values in times.items():
        v = np.array(values)
        print(f"{name}: median {np.median(v) * 1e3:.1f} ms p95 {np.percentile(v, 95) * 1e3:.1f} "
              f"ms sum {v.sum():.2f} s")  # fmt: skip
    print(f"ratio of sums (old / new): {sum(times['old']) / sum(times['new']):.2f}")
    return 0


LP_INTEGRAL_TOL = 1e-9
"""An LP value counts as integral within this distance of 0 or 1."""


def lp_arrays(proto) -> tuple[np.ndarray, np.ndarray, np.ndarray, sp.csr_matrix]:
    """The LP relaxation of an assignment `CpModelProto`: scaled integer costs, row bounds and
    the 0/1 row matrix (rows in the proto's order). Only the constraint kinds `build_model`
    writes (at-most-one, exactly-one over plain literals) are read; any other fails."""
    n = len(proto.variables)
    cost = np.zeros(n, np.float64)
    cost[list(proto.objective.vars)] = list(proto.objective.coeffs)
    rows: list[list[int]] = []
    lo: list[float] = []
    for ct in proto.constraints:
        if ct.has_at_most_one():
            rows.append(list(ct.at_most_one.literals))
            lo.append(-np.inf)
        elif ct.has_exactly_one():
            rows.append(list(ct.exactly_one.literals))
            lo.append(1.0)
        else:
            raise ValueError("not an assignment model: a constraint other than at/exactly one")
    indptr = np.zeros(len(rows) + 1, np.int64)
    np.cumsum([len(r) for r in rows], out=indptr[1:])
    indices = np.fromiter((k for r in rows for k in r), np.int64, int(indptr[-1]))
    if indices.size and indices.min() < 0:
        raise ValueError("not an assignment model: a negated literal")
    matrix = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(len(rows), n))
    return cost, np.array(lo, np.float64), np.ones(len(rows), np.float64), matrix


def solve_lp(per_vehicle, *, new_requests, assigned_requests, time_limit_s: float, **_) -> dict:
    """GLOP on the LP relaxation of `build_model`'s model; its values, status and arrays."""
    built = new_ilp.build_model(
        per_vehicle, new_requests=new_requests, assigned_requests=assigned_requests
    )
    cost, lo, hi, matrix = lp_arrays(built.model.proto)
    n = cost.size
    helper = mbh.ModelBuilderHelper()
    helper.fill_model_from_sparse_data(np.zeros(n), np.ones(n), cost, lo, hi, matrix)
    solver = pywraplp.Solver.CreateSolver("GLOP")
    error = solver.LoadModelFromProto(mbh.to_mpmodel_proto(helper))
    if error:
        raise RuntimeError(f"assignment LP: OR-Tools did not load the model: {error}")
    solver.SetTimeLimit(int(max(0.0, time_limit_s) * new_ilp.WALL_LIMIT_FACTOR * 1000))
    status = solver.Solve()
    x = np.array([v.solution_value() for v in solver.variables()], np.float64)
    return {"status": status, "x": x, "cost": cost, "lo": lo, "hi": hi, "matrix": matrix,
            "built": built, "objective": solver.Objective().Value() if n else 0.0}  # fmt: skip


def lp_first(batches: Path, out_json: Path | None) -> int:
    saved = pickle.loads(batches.read_bytes())
    rows: list[dict] = []
    for i, (per_vehicle, kw, sol) in enumerate(saved):
        t0 = time.process_time()
        cp = new_ilp.solve_assignment(per_vehicle, **kw)
        cp_s = time.process_time() - t0
        t0 = time.process_time()
        lp = solve_lp(per_vehicle, **kw)
        lp_s = time.process_time() - t0
        x, cost, built = lp["x"], lp["cost"], lp["built"]
        optimal = lp["status"] == pywraplp.Solver.OPTIMAL
        rounded = np.rint(x)
        deviation = float(np.abs(x - rounded).max()) if x.size else 0.0
        integral = optimal and deviation <= LP_INTEGRAL_TOL
        z = rounded.astype(np.int64)
        sums = lp["matrix"] @ z
        feasible = integral and bool(np.all(sums >= lp["lo"]) and np.all(sums <= lp["hi"]))
        cp_z = np.zeros(cost.size, np.int64)
        pairs = zip(built.vehicle_of, built.bundle_of, strict=True)
        index = {(v, m): k for k, (v, m) in enumerate(pairs)}
        for v, m in cp.chosen.items():
            cp_z[index[v, m]] = 1
        cp_scaled = int(cost.astype(np.int64) @ cp_z)
        lp_chosen = {built.vehicle_of[k]: built.bundle_of[k] for k in np.flatnonzero(z == 1)}
        by_vehicle = {vb.vehicle_id: vb for vb in per_vehicle}
        lp_objective_s = sum(by_vehicle[v].bundles[m].objective_s for v, m in lp_chosen.items())
        rows.append({
            "batch": i, "variables": int(cost.size), "rows": int(lp["lo"].size),
            "cp_status": cp.status, "cp_same_as_captured": answer(cp) == answer(sol),
            "cp_cpu_s": cp_s, "lp_cpu_s": lp_s, "lp_optimal": optimal,
            "lp_max_deviation": deviation, "lp_fractional_values": int(
                np.count_nonzero(np.abs(x - rounded) > LP_INTEGRAL_TOL)),
            "integral": integral, "integral_feasible": feasible,
            "cp_objective_scaled": cp_scaled, "lp_objective_scaled": float(lp["objective"]),
            "same_objective": feasible and int(cost.astype(np.int64) @ z) == cp_scaled,
            "same_choice": feasible and lp_chosen == cp.chosen,
            "same_objective_s": feasible and abs(lp_objective_s - cp.objective_s) <= 1e-6,
        })  # fmt: skip
    print(f"{'batch':>5} {'vars':>5} {'CP-SAT ms':>9} {'LP ms':>7} {'integral':>8} "
          f"{'frac':>4} {'same obj':>8} {'same choice':>11} {'LP bound gap':>12}")  # fmt: skip
    for r in rows:
        gap = r["cp_objective_scaled"] - r["lp_objective_scaled"]
        print(f"{r['batch']:>5} {r['variables']:>5} {r['cp_cpu_s'] * 1e3:>9.1f} "
              f"{r['lp_cpu_s'] * 1e3:>7.1f} {r['integral']!s:>8} {r['lp_fractional_values']:>4} "
              f"{r['same_objective']!s:>8} {r['same_choice']!s:>11} {gap:>12.3f}")  # fmt: skip
    cp_cpu = np.array([r["cp_cpu_s"] for r in rows])
    lp_cpu = np.array([r["lp_cpu_s"] for r in rows])
    # "LP first": the LP everywhere, CP-SAT where it is not integral (or not feasible).
    first_cpu = lp_cpu + np.array([0.0 if r["integral_feasible"] else r["cp_cpu_s"] for r in rows])

    def stats(v: np.ndarray) -> dict:
        return {"median_s": float(np.median(v)), "p95_s": float(np.percentile(v, 95)),
                "sum_s": float(v.sum())}  # fmt: skip

    summary = {
        "batches": len(rows),
        "variables_median": float(np.median([r["variables"] for r in rows])),
        "cp_status": {s: sum(r["cp_status"] == s for r in rows) for s in
                      sorted({r["cp_status"] for r in rows})},  # fmt: skip
        "cp_same_as_captured": sum(r["cp_same_as_captured"] for r in rows),
        "lp_optimal": sum(r["lp_optimal"] for r in rows),
        "integral": sum(r["integral"] for r in rows),
        "integral_feasible": sum(r["integral_feasible"] for r in rows),
        "same_objective": sum(r["same_objective"] for r in rows),
        "same_choice": sum(r["same_choice"] for r in rows),
        "same_objective_s": sum(r["same_objective_s"] for r in rows),
        "lp_bound_equals_optimum": sum(
            abs(r["cp_objective_scaled"] - r["lp_objective_scaled"]) < 1e-6 for r in rows),
        "cpu": {"cp_sat": stats(cp_cpu), "lp": stats(lp_cpu), "lp_first": stats(first_cpu)},
        "ratio_of_sums_cp_sat_over_lp_first": float(cp_cpu.sum() / first_cpu.sum()),
    }  # fmt: skip
    print(json.dumps(summary, indent=2))
    if out_json is not None:
        out_json.write_text(json.dumps({"summary": summary, "batches": rows}, indent=1))
    return 0


def floor(batches: Path, out_json: Path | None) -> int:
    saved = pickle.loads(batches.read_bytes())
    rows = []
    for i, (per_vehicle, kw, sol) in enumerate(saved):
        w0, c0 = time.perf_counter(), time.process_time()
        built = new_ilp.build_model(
            per_vehicle, new_requests=kw["new_requests"], assigned_requests=kw["assigned_requests"]
        )
        w1, c1 = time.perf_counter(), time.process_time()
        status, solver = new_ilp._solve(built.model, kw["time_limit_s"], kw.get("seed", 0))
        w2, c2 = time.perf_counter(), time.process_time()
        if solver.status_name(status) != sol.status:
            print(f"batch {i}: status {solver.status_name(status)}, captured {sol.status}",
                  file=sys.stderr)  # fmt: skip
            return 1
        rows.append({
            "variables": len(built.vehicle_of), "build_wall_s": w1 - w0, "build_cpu_s": c1 - c0,
            "solve_wall_s": w2 - w1, "solve_cpu_s": c2 - c1, "cp_sat_wall_s": solver.wall_time,
        })  # fmt: skip
    summary: dict = {"batches": len(rows), "load_1min": os.getloadavg()[0]}
    for key in ("variables", "build_wall_s", "build_cpu_s", "solve_wall_s", "solve_cpu_s",
                "cp_sat_wall_s"):  # fmt: skip
        v = np.array([r[key] for r in rows], dtype=float)
        summary[key] = {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
                        "max": float(v.max()), "sum": float(v.sum())}  # fmt: skip
    print(json.dumps(summary, indent=2))
    if out_json is not None:
        out_json.write_text(json.dumps({"summary": summary, "batches": rows}, indent=1))
    return 0


def highs(batches: Path, every: int) -> int:
    from scipy.optimize import Bounds, LinearConstraint, milp

    saved = pickle.loads(batches.read_bytes())[::every]
    times: dict[str, list[float]] = {"highs": [], "cp_sat": []}
    same_objective = same_choice = 0
    for i, (per_vehicle, kw, _) in enumerate(saved):
        built = new_ilp.build_model(
            per_vehicle, new_requests=kw["new_requests"], assigned_requests=kw["assigned_requests"]
        )
        got: dict = {}
        for side in ("highs", "cp_sat") if i % 2 == 0 else ("cp_sat", "highs"):
            t0 = time.perf_counter()
            if side == "highs":
                cost, lo, hi, matrix = lp_arrays(built.model.proto)
                res = milp(cost, constraints=LinearConstraint(matrix, lo, hi),
                           integrality=np.ones(cost.size), bounds=Bounds(0, 1),
                           options={"mip_rel_gap": 0.0})  # fmt: skip
                x = None if res.x is None else np.rint(res.x).astype(np.int64)
                got[side] = (res.fun, x)
            else:
                status, solver = new_ilp._solve(built.model, kw["time_limit_s"], kw.get("seed", 0))
                got[side] = (solver.objective_value, np.array(solver.response_proto.solution))
            times[side].append(time.perf_counter() - t0)
        (h_obj, h_x), (c_obj, c_x) = got["highs"], got["cp_sat"]
        if h_x is not None and abs(h_obj - c_obj) < 0.5:
            same_objective += 1
            same_choice += int(np.array_equal(h_x, c_x))
    summary: dict = {"batches": len(saved), "same_objective": same_objective,
                     "same_choice": same_choice, "load_1min": os.getloadavg()[0]}  # fmt: skip
    for side, values in times.items():
        v = np.array(values)
        summary[f"{side}_wall_s"] = {
            "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)),
            "sum": float(v.sum()),
        }
    print(json.dumps(summary, indent=2))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    cap = sub.add_parser("capture", help="run `ridepool simulate ARGS`, save the ILP inputs")
    cap.add_argument("--out", type=Path, required=True, help="pickle file to write")
    cap.add_argument("args", nargs=argparse.REMAINDER, help="the simulate command line")
    cmp = sub.add_parser("compare", help="old vs new solve_assignment on saved batches")
    cmp.add_argument("--old", type=Path, required=True, help="the other checkout")
    cmp.add_argument("--batches", type=Path, required=True, help="a file `capture` wrote")
    cmp.add_argument("--reps", type=int, default=1, help="passes over the batches")
    lp = sub.add_parser("lp", help="CP-SAT vs the LP relaxation (GLOP) on saved batches")
    lp.add_argument("--batches", type=Path, required=True, help="a file `capture` wrote")
    lp.add_argument("--json", type=Path, default=None, help="also write every batch's row here")
    fl = sub.add_parser("floor", help="the ILP's own cost on saved batches: build, CP-SAT solve")
    fl.add_argument("--batches", type=Path, required=True, help="a file `capture` wrote")
    fl.add_argument("--json", type=Path, default=None, help="also write every batch's row here")
    hi = sub.add_parser("highs", help="HiGHS (scipy milp) vs CP-SAT on saved batches")
    hi.add_argument("--batches", type=Path, required=True, help="a file `capture` wrote")
    hi.add_argument("--every", type=int, default=1, help="every k-th saved batch (default 1)")
    args = ap.parse_args()
    if args.command == "highs":
        return highs(args.batches, args.every)
    if args.command == "floor":
        return floor(args.batches, args.json)
    if args.command == "capture":
        return capture(args.out, args.args)
    if args.command == "lp":
        return lp_first(args.batches, args.json)
    return compare(args.old, args.batches, args.reps)


if __name__ == "__main__":
    sys.exit(main())
