"""Benchmark: where an assignment batch and a repositioning step spend their CPU time.

    python benchmarks/bench_batch_parts.py simulate --trips <csv> --fleet 460 --start 16h
        --end 17h --repositioning sampling --forecast perfect --workers 1 --out /tmp/parts

Runs `ridepool simulate` with the given arguments in this process and times (CPU seconds of the
process, `time.process_time`; the run's own step times too) each call of: the candidate table
(`capped_candidate_lists`), the V2RB enumeration (`fleet_bundles`), the assignment ILP
(`solve_assignment`), the whole batch (`assign_batch`), the forward simulations (`run_samples`)
and the sampling ILP (`solve_sampling_ilp`); inside those, the enumeration's compiled call
(`bundle_kernel`), the ILP's model building (`build_model`) and CP-SAT's solve (`cp_sat`), and per
batch `batch_python`: the batch minus its compiled enumeration and CP-SAT solve (the Python side).
Prints one line per part to stderr: calls, sum, median, p95, max. Use `--workers 1` (a worker's
CPU is not this process's).
"""

from __future__ import annotations

import atexit
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import dispatcher.batch as batch
import dispatcher.bundles as bundles
import dispatcher.ilp as ilp
import repositioner.sampling as sampling

TIMES: dict[str, list[float]] = {}


def timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            TIMES.setdefault(name, []).append(time.process_time() - t0)

    return wrapper


def batch_python(fn: Callable[..., Any]) -> Callable[..., Any]:
    """`fn` (the batch) timed, less the compiled enumeration and CP-SAT within it."""

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        inner = [len(TIMES.get(name, ())) for name in ("bundle_kernel", "cp_sat")]
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            total = time.process_time() - t0
            for name, n in zip(("bundle_kernel", "cp_sat"), inner, strict=True):
                total -= sum(TIMES.get(name, [])[n:])
            TIMES.setdefault("batch_python", []).append(total)

    return wrapper


def report() -> None:
    for name, values in TIMES.items():
        v = np.array(values)
        sys.stderr.write(
            f"{name:18s} n={len(v):5d} sum={v.sum():8.2f} s median={np.median(v) * 1e3:8.1f} ms "
            f"p95={np.percentile(v, 95) * 1e3:8.1f} ms max={v.max() * 1e3:8.1f} ms\n"
        )


def main() -> int:
    batch.capped_candidate_lists = timed("candidates", batch.capped_candidate_lists)
    batch.fleet_bundles = timed("fleet_bundles", batch.fleet_bundles)
    batch.solve_assignment = timed("solve_assignment", batch.solve_assignment)
    batch.assign_batch = batch_python(timed("assign_batch", batch.assign_batch))
    bundles.enumerate_bundles_kernel = timed("bundle_kernel", bundles.enumerate_bundles_kernel)
    ilp.build_model = timed("build_model", ilp.build_model)
    ilp._solve = timed("cp_sat", ilp._solve)
    sampling.run_samples = timed("run_samples", sampling.run_samples)
    sampling.solve_sampling_ilp = timed("sampling_ilp", sampling.solve_sampling_ilp)
    time.perf_counter = time.process_time  # the run's step times in CPU seconds too
    atexit.register(report)
    from simulator_client.cli.main import main as cli

    return int(cli(sys.argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
