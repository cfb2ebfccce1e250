"""Latency of `POST /requests` at a steady rate against a real dispatcher on a real Redis.

    python benchmarks/bench_requests_api.py [--rate 50] [--count 1000] [--warmup 50]
        [--scenario chicago] [--redis-url URL] [--by-coordinates] [--no-auth]

Starts `redis-server` (unless --redis-url is given) and `ridepool dispatcher` (uvicorn, replay
mode, no repositioning) as child processes on free loopback ports, waits for `/healthz`, then posts
the scenario's own trips (external node ids, their request times) at --rate per second from one
keep-alive client, paced on a fixed schedule. Latency is send -> answer; `late` counts sends that
left more than 5 ms after their slot (the schedule slipped). First, the same pacing on
`GET /clock` gives a baseline of what the machine allows. Every call sends an operator token
(made in the store first; its check is one Redis round trip per call); --no-auth runs the
dispatcher without tokens, to measure what the check costs. Prints one JSON object and stops
the children. Target: p99 <= 20 ms at 50 requests/s.

`--by-coordinates` posts each trip's origin and destination as `{"lat", "lon"}` instead (the
node's position moved by up to 50 m in a random direction, seeded), so each call also snaps
two points to access nodes. Target: p99 <= 10 ms (issue 10).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET_P99_MS = 20.0
TARGET_P99_BY_COORDINATES_MS = 10.0
JITTER_M = 50.0
METRES_PER_DEGREE = 111_195.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(check, what: str, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise SystemExit(f"{what} exited with code {proc.returncode}")
        try:
            if check():
                return
        except Exception:  # not up yet
            pass
        time.sleep(0.1)
    raise SystemExit(f"{what} did not come up within {timeout_s} s")


def start_redis(workdir: Path) -> tuple[subprocess.Popen, str]:
    exe = shutil.which("redis-server")
    if exe is None:
        raise SystemExit("redis-server is not on PATH; give --redis-url")
    port = free_port()
    args = [exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"]
    proc = subprocess.Popen([*args, "--dir", str(workdir)], stdout=subprocess.DEVNULL)
    url = f"redis://127.0.0.1:{port}/0"

    def ping() -> bool:
        import redis

        client = redis.Redis.from_url(url, socket_connect_timeout=0.2)
        try:
            return bool(client.ping())
        finally:
            client.close()

    wait_until(ping, "redis-server", 10.0, proc)
    return proc, url


def start_dispatcher(
    redis_url: str, run: str, scenario: str, timeout_s: float, log: Path, *, auth: bool
) -> tuple[subprocess.Popen, str]:
    port = free_port()
    argv = [
        sys.executable, "-m", "simulator_client.cli", "dispatcher", "--scenario", scenario,
        "--redis-url", redis_url, "--run", run, "--host", "127.0.0.1", "--port", str(port),
        "--no-repositioning", "--log-level", "warning", *([] if auth else ["--no-auth"]),
    ]  # fmt: skip
    out = log.open("w")
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    wait_until(
        lambda: httpx.get(f"{base}/healthz", timeout=1.0).status_code == 200,
        f"the dispatcher (log: {log})",
        timeout_s,
        proc,
    )
    return proc, base


def trips(scenario: str, count: int, *, by_coordinates: bool = False) -> list[dict]:
    import numpy as np

    from services.scenario_build import ScenarioConfig, build_scenario

    sc = build_scenario(ScenarioConfig(name=scenario))
    net = sc.network
    ext = net.external_ids
    rng = np.random.default_rng(0)

    def where(node: int) -> int | dict:
        if not by_coordinates:
            return int(ext[node])
        r_m, angle = rng.uniform(0.0, JITTER_M), rng.uniform(0.0, 2 * np.pi)
        lat = float(net.lat[node]) + r_m * np.sin(angle) / METRES_PER_DEGREE
        d_lon = r_m * np.cos(angle) / (METRES_PER_DEGREE * np.cos(np.radians(lat)))
        return {"lat": lat, "lon": float(net.lon[node]) + float(d_lon)}

    return [
        {
            "client_request_id": f"bench-{i}",
            "origin": where(r.origin),
            "destination": where(r.destination),
            "time_s": r.time_s,
        }
        for i, r in enumerate(sc.requests[:count])
    ]


def percentile(sorted_ms: list[float], q: float) -> float:
    rank = max(1, -(-len(sorted_ms) * q // 1))  # nearest rank
    return sorted_ms[int(rank) - 1]


def operator_headers(redis_url: str) -> dict[str, str]:
    import redis

    from services.state.tokens import RedisTokenStore, new_token

    token, record = new_token("operator", label="bench_requests_api")
    client = redis.Redis.from_url(redis_url)
    try:
        RedisTokenStore(client).add_token(record)
    finally:
        client.close()
    return {"Authorization": f"Bearer {token}"}


def measure(
    base: str,
    bodies: list[dict | None],
    rate: float,
    warmup: int,
    *,
    expect: int = 201,
    headers: dict[str, str] | None = None,
) -> dict:
    """Post each body (None: `GET /clock` instead) on a fixed schedule of `rate` per second."""
    latencies: list[float] = []
    errors: dict[str, int] = {}
    late = 0
    period = 1.0 / rate
    with httpx.Client(base_url=base, timeout=10.0, headers=headers or {}) as client:
        start = time.perf_counter()
        for i, body in enumerate(bodies):
            slot = start + i * period
            now = time.perf_counter()
            if now < slot:
                time.sleep(slot - now)
            elif now - slot > 0.005:
                late += i >= warmup
            t0 = time.perf_counter()
            if body is None:
                response = client.get("/clock")
            else:
                response = client.post("/requests", json=body)
            elapsed_ms = (time.perf_counter() - t0) * 1000.0
            if response.status_code != expect:
                key = str(response.status_code)
                errors[key] = errors.get(key, 0) + 1
            if i >= warmup:
                latencies.append(elapsed_ms)
        wall_s = time.perf_counter() - start
    ms = sorted(latencies)
    return {
        "measured": len(ms),
        "wall_s": round(wall_s, 3),
        "achieved_rate_per_s": round(len(bodies) / wall_s, 2),
        "p50_ms": round(percentile(ms, 0.50), 3),
        "p90_ms": round(percentile(ms, 0.90), 3),
        "p99_ms": round(percentile(ms, 0.99), 3),
        "max_ms": round(ms[-1], 3),
        "mean_ms": round(sum(ms) / len(ms), 3),
        "late_sends": late,
        "errors": errors,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=50.0, help="requests per second (50)")
    p.add_argument("--count", type=int, default=1000, help="requests measured (1000)")
    p.add_argument("--warmup", type=int, default=50, help="requests sent first, not measured")
    p.add_argument("--scenario", default="chicago", choices=("chicago", "fleetpy-example"))
    p.add_argument("--redis-url", default=None, help="use this server instead of starting one")
    p.add_argument("--startup-timeout-s", type=float, default=600.0)
    p.add_argument(
        "--by-coordinates",
        action="store_true",
        help="post origins and destinations as {lat, lon} (snapped by the server)",
    )
    p.add_argument("--no-auth", dest="auth", action="store_false", help="a --no-auth dispatcher")
    args = p.parse_args()
    if args.rate <= 0 or args.count < 1 or args.warmup < 0:
        raise SystemExit("--rate must be > 0, --count >= 1, --warmup >= 0")
    bodies = trips(args.scenario, args.count + args.warmup, by_coordinates=args.by_coordinates)
    if len(bodies) < args.count + args.warmup:
        raise SystemExit(f"the scenario has only {len(bodies)} requests")
    children: list[subprocess.Popen] = []
    run = f"bench-{uuid.uuid4().hex[:8]}"
    with tempfile.TemporaryDirectory(prefix="bench-requests-") as tmp:
        try:
            redis_url = args.redis_url
            if redis_url is None:
                proc, redis_url = start_redis(Path(tmp))
                children.append(proc)
            log = Path(tmp) / "dispatcher.log"
            proc, base = start_dispatcher(
                redis_url, run, args.scenario, args.startup_timeout_s, log, auth=args.auth
            )
            children.append(proc)
            headers = operator_headers(redis_url) if args.auth else None
            # the same pacing on an endpoint that does no store call (but the token's): what
            # the machine gives
            baseline = measure(base, [None] * 300, args.rate, 20, expect=200, headers=headers)
            result = measure(base, bodies, args.rate, args.warmup, headers=headers)
        finally:
            for proc in reversed(children):
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            if args.redis_url is not None:  # a server we did not start: remove our run's keys
                import redis

                client = redis.Redis.from_url(args.redis_url)
                keys = list(client.scan_iter(match=f"ridepool:{run}:*"))
                if keys:
                    client.delete(*keys)
                client.close()
    target_ms = TARGET_P99_BY_COORDINATES_MS if args.by_coordinates else TARGET_P99_MS
    result = {
        "benchmark": "POST /requests" + (" by coordinates" if args.by_coordinates else ""),
        "scenario": args.scenario,
        "rate_per_s": args.rate,
        "target_p99_ms": target_ms,
        **result,
        "meets_target": result["p99_ms"] <= target_ms and not result["errors"],
        "baseline_get_clock": {k: baseline[k] for k in ("p50_ms", "p99_ms", "max_ms")},
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "load_average_1m": round(os.getloadavg()[0], 2),  # other work on the machine skews p99
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
