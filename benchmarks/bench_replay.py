"""Benchmark: a peak slice replayed through the services vs the same slice embedded.

    python benchmarks/bench_replay.py [--start 16h] [--end 18h] [--fleet 200]
        [--repositioning sampling] [--forecast perfect] [--seed 0] [--redis-url URL]

The defaults are the paper's configuration (sampling repositioning, perfect forecast) on the
day's busiest two hours, 16:00-18:00 (1,822 requests of 2022-05-16; the morning peak 07:00-09:00
has 1,242). `--repositioning react` or `none` make the embedded run cheap (under a second for two
hours), so the same services overhead weighs several times more in the ratio.

The services are started by `ridepool up` (a redis-server of its own on a free port unless
--redis-url is given, `ridepool dispatcher` and `ridepool repositioner`, on a fresh run name);
their start-up (scenario load in each process) is reported but not timed as part of the run. The
replay runs in this process over HTTP (keep-alive) and is timed from the fleet registration to
the outputs; the embedded run likewise from `run_embedded`'s call to its result. Prints one JSON
object: both wall times, the ratio (target <= 1.3), where the replay's time went per endpoint
(client round trips, and the dispatcher's own assignment / repositioning-wait times), and
whether the deterministic KPIs are equal. `overhead_per_batch_ms` is the replay's extra wall time
per 60 s batch: what the services add (HTTP, Redis, the lockstep), whatever the algorithms cost.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dispatcher.types import AssignmentConfig  # noqa: E402
from repositioner.choices import make_forecast_for, make_repositioner_for  # noqa: E402
from services.runtime import tune_gc  # noqa: E402
from services.scenario_build import ScenarioConfig, build_scenario  # noqa: E402
from services.timefmt import parse_time_s  # noqa: E402
from simulator_client.replay.client import run_replay  # noqa: E402
from simulator_client.replay.http_client import DispatcherClient  # noqa: E402
from simulator_client.run.embedded import run_embedded  # noqa: E402
from simulator_client.run.kpis import deterministic_kpis  # noqa: E402
from simulator_client.up.command import http_ok, worker_alive  # noqa: E402
from simulator_client.up.tokenfile import find_token  # noqa: E402

TARGET_RATIO = 1.3
STARTUP_S = 300.0


class TimedClient(DispatcherClient):
    """Counts the client's wall time per endpoint."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.calls: dict[str, list[float]] = defaultdict(list)

    def _call(self, method: str, path: str, **kw: Any) -> Any:
        key = f"{method} {path}"
        t0 = time.perf_counter()
        try:
            return super()._call(method, path, **kw)
        finally:
            self.calls[key].append(time.perf_counter() - t0)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_services(args: argparse.Namespace, run: str, port: int, redis_url: str) -> Any:
    argv = [sys.executable, "-m", "simulator_client.cli", "up", "--scenario", "chicago"]
    argv += ["--seed", str(args.seed), "--start", args.start, "--end", args.end]
    argv += ["--redis-url", redis_url, "--run", run, "--port", str(port)]
    argv += ["--repositioning", args.repositioning, "--forecast", args.forecast]
    argv += ["--log-level", args.log_level, "--foreground"]  # stays: its children stop with it
    log = open(Path(args.log_dir) / f"up-{run}.log", "wb")  # noqa: SIM115 - closed by the caller
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    return proc, log


def wait_healthy(proc: Any, url: str, redis_url: str, run: str) -> float:
    t0 = time.perf_counter()
    deadline = time.monotonic() + STARTUP_S
    while not (http_ok(url + "/healthz") and worker_alive(redis_url, run)):
        if proc.poll() is not None:
            raise RuntimeError(f"ridepool up exited with {proc.returncode} (see its log)")
        if time.monotonic() > deadline:
            raise RuntimeError("the services did not become healthy in time")
        time.sleep(0.1)
    return time.perf_counter() - t0


def stats(values: list[float]) -> dict[str, Any]:
    total = sum(values)
    return {
        "calls": len(values),
        "total_s": round(total, 3),
        "mean_ms": round(1e3 * total / max(1, len(values)), 3),
    }


def total_s(step: dict[str, Any]) -> float | None:
    """Σ of the steps, from a `step_stats` summary (count × mean)."""
    if not step.get("count"):
        return None
    return round(step["count"] * step["mean"], 3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--start", default="16h")
    p.add_argument("--end", default="18h")
    p.add_argument("--fleet", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repositioning", default="sampling")
    p.add_argument("--forecast", default="perfect")
    p.add_argument("--redis-url", default=None, help="default: a redis-server of ridepool up's")
    p.add_argument("--log-dir", default="/tmp")
    p.add_argument("--sequential", action="store_true", help="reports, requests in own calls")
    p.add_argument("--log-level", default="warning", help="dispatcher log level (warning)")
    args = p.parse_args()
    tune_gc()  # as every `ridepool` command does (the services' too)
    start_s, end_s = parse_time_s(args.start), parse_time_s(args.end)

    scenario = build_scenario(ScenarioConfig(seed=args.seed))
    choice = argparse.Namespace(
        repositioning=args.repositioning, forecast=args.forecast, history_trips=None,
        horizon_s=2700.0, samples=3, gamma=0.5, workers=1, trips=None, seed=args.seed,
    )  # fmt: skip
    forecast = make_forecast_for(choice, scenario)
    labels = {
        "repositioning_name": args.repositioning,
        "forecast_name": args.forecast if forecast is not None else None,
    }
    t0 = time.perf_counter()
    embedded = run_embedded(
        scenario, fleet_size=args.fleet, repositioner=make_repositioner_for(choice),
        forecast=forecast, assignment_config=AssignmentConfig(), start_s=start_s, end_s=end_s,
        seed=args.seed, progress=False, repositioning_params={}, **labels,
    )  # fmt: skip
    embedded_s = time.perf_counter() - t0

    run, port = f"bench-{uuid.uuid4().hex[:8]}", free_port()
    redis_url = args.redis_url or f"redis://127.0.0.1:{free_port()}/0"
    url = f"http://127.0.0.1:{port}"
    proc, log = start_services(args, run, port, redis_url)
    try:
        startup_s = wait_healthy(proc, url, redis_url, run)
        with TimedClient(url, token=find_token(url)) as api:  # the token `ridepool up` wrote
            t0 = time.perf_counter()
            replayed = run_replay(
                scenario, api, fleet_size=args.fleet, start_s=start_s, end_s=end_s,
                seed=args.seed, progress=False, overlap=not args.sequential, **labels,
            )  # fmt: skip
            replay_s = time.perf_counter() - t0
            calls = {k: stats(v) for k, v in sorted(api.calls.items())}
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
    a, b = deterministic_kpis(embedded.kpis), deterministic_kpis(replayed.kpis)
    k = replayed.kpis
    print(
        json.dumps(
            {
                "slice": f"{args.start}-{args.end}",
                "fleet": args.fleet,
                "repositioning": args.repositioning,
                "overlap": not args.sequential,
                "dispatcher_log_level": args.log_level,
                "requests": k["requests"],
                "served": k["served"],
                "embedded_s": round(embedded_s, 3),
                "replay_s": round(replay_s, 3),
                "ratio": round(replay_s / embedded_s, 3),
                "target_ratio": TARGET_RATIO,
                "batches": k["assignment_step_s"]["count"],
                "overhead_per_batch_ms": round(
                    1e3 * (replay_s - embedded_s) / max(1, k["assignment_step_s"]["count"]), 2
                ),
                "services_startup_s": round(startup_s, 3),
                "kpis_equal": a == b,
                "embedded_assignment_total_s": total_s(embedded.kpis["assignment_step_s"]),
                "dispatcher_assignment_total_s": total_s(k["assignment_step_s"]),
                "embedded_repositioning_total_s": total_s(embedded.kpis["repositioning_step_s"]),
                "dispatcher_repositioning_wait_total_s": total_s(k["repositioning_step_s"]),
                "client_calls": calls,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
