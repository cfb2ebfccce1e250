"""Benchmark: the assignment ILP alone, this checkout's `dispatcher/ilp.py` next to another's.

    python benchmarks/bench_ilp.py capture --out /tmp/ilp.pkl simulate --trips <csv> --fleet 460
        --start 16h --end 17h --repositioning sampling --forecast perfect --workers 1 --out /tmp/x
    python benchmarks/bench_ilp.py compare --old /tmp/old-checkout --batches /tmp/ilp.pkl [--reps 3]

`capture` runs `ridepool simulate` with the given arguments in this process and saves every
`solve_assignment` call's input (the bundles without their schedule tables, which the ILP does
not read) and answer. `compare` loads the other checkout's `dispatcher/ilp.py` as a second module
(its other imports are this checkout's) and calls both `solve_assignment`s on every saved batch,
alternating which goes first; it fails if the two answers differ (chosen bundles, status,
objective, variable count, limit flag) or differ from the captured answer, and prints CPU seconds
(`time.process_time`) per call: median, p95, sum, for old and new.
"""

from __future__ import annotations

import argparse
import atexit
import importlib.util
import pickle
import sys
import time
from pathlib import Path

import numpy as np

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
    args = ap.parse_args()
    if args.command == "capture":
        return capture(args.out, args.args)
    return compare(args.old, args.batches, args.reps)


if __name__ == "__main__":
    sys.exit(main())
