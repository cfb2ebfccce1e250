"""Benchmark: numba compile time of the schedule kernels, cold (empty cache) and warm (cached).

    python benchmarks/bench_kernel_compile.py

Runs two fresh interpreters with one empty NUMBA_CACHE_DIR: the first compiles and writes the
cache, the second loads it. Each times the first call of every kernel on a float32 table (the
signature real runs use). Prints one JSON object.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

PROBE = r"""
import time
t0 = time.perf_counter()
import numpy as np
from services.domain import Request, ServiceParams, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.schedules import Timing, best_insertion, stop_times
t1 = time.perf_counter()
n = 4
tt = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :]).astype(np.float32) * 100
timing = Timing(memoryview(tt.reshape(-1)), n, 30.0)
p = ServiceParams()
r = Request.create(RequestId(1), 0.0, NodeId(1), NodeId(3), direct_time_s=200.0,
                   direct_distance_m=2000.0, params=p)
v = VehiclePlan(VehicleId(1), NodeId(0), 0.0, 4)
ins = best_insertion(v, (), r, {r.id: r}, timing)
stop_times(v, ins.schedule, {r.id: r}, timing)
from repositioner.forward_sim import SampleWorld, simulate_sample
line = np.arange(n)
pred = np.where(line[None, :] > line[:, None], line[None, :] - 1, line[None, :] + 1)
busy = VehiclePlan(VehicleId(2), NodeId(0), 0.0, 4, schedule=ins.schedule)
world = SampleWorld(0.0, tt, tt, pred.astype(np.int32), timing, np.zeros(n, np.int64),
                    np.array([0]), (line,), np.full((1, 1, 1), 3.0), (busy,), {r.id: r}, p,
                    900.0, 60.0)
simulate_sample(world, np.random.default_rng(0))
t2 = time.perf_counter()
print(f"{t1 - t0} {t2 - t1}")
"""


def run(cache_dir: str) -> tuple[float, float]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    imports, first_calls = map(float, out.stdout.split())
    return imports, first_calls


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        cold = run(cache)
        warm = run(cache)
    print(
        json.dumps(
            {
                "cold_import_s": cold[0],
                "cold_first_calls_s": cold[1],
                "warm_import_s": warm[0],
                "warm_first_calls_s": warm[1],
                "load_1min": os.getloadavg()[0],
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
