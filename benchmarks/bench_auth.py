"""What the token check costs per call: `GET /clock` on two in-process dispatchers on the same
Redis, one with auth and one with `auth=False`, in alternating blocks (so both see the same load).

    python benchmarks/bench_auth.py [--calls 2000] [--blocks 10] [--redis-url URL]

Starts `redis-server` on a free port unless --redis-url is given. Each call goes through
`httpx.ASGITransport` (no sockets), so the difference is the check itself: the bearer header,
the token's SHA-256, one Redis HGET, the policy match. Prints one JSON object (medians and p99
in ms, the difference of the medians, this process's CPU time per call, the load average).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_redis(workdir: Path) -> tuple[subprocess.Popen, str]:
    import redis

    exe = shutil.which("redis-server")
    if exe is None:
        raise SystemExit("redis-server is not on PATH; give --redis-url")
    port = free_port()
    args = [exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"]
    proc = subprocess.Popen([*args, "--dir", str(workdir)], stdout=subprocess.DEVNULL)
    url = f"redis://127.0.0.1:{port}/0"
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            if redis.Redis.from_url(url, socket_connect_timeout=0.2).ping():
                return proc, url
        except redis.RedisError:
            time.sleep(0.05)
    raise SystemExit("redis-server did not answer")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=2000, help="calls per app (2000)")
    p.add_argument("--blocks", type=int, default=10, help="alternating blocks (10)")
    p.add_argument("--redis-url", default=None)
    args = p.parse_args()
    import redis
    from asgi_sync import sync_client
    from auth_helpers import operator_token
    from dispatch_harness import tiny_scenario

    from dispatcher.api.app import create_app
    from dispatcher.api.settings import DispatcherSettings
    from services.state.redis_store import RedisFleetStore

    run = f"bench-auth-{uuid.uuid4().hex[:8]}"
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = (None, args.redis_url) if args.redis_url else start_redis(Path(tmp))
        client = redis.Redis.from_url(url)
        try:
            sc = tiny_scenario(6, [])
            apps = {}
            for auth in (True, False):
                store = RedisFleetStore(client, prefix=f"ridepool:{run}-{int(auth)}")
                s = DispatcherSettings(end_s=3600.0, repositioning=False, auth=auth)
                apps[auth] = create_app(s, store=store, scenario=sc)
            clients = {
                True: sync_client(apps[True], token=operator_token(apps[True])),
                False: sync_client(apps[False], token=None),
            }
            ms: dict[bool, list[float]] = {True: [], False: []}
            cpu_s = {True: 0.0, False: 0.0}
            """This process's CPU time (all threads): less swayed by other load than wall time."""
            per_block = max(1, args.calls // args.blocks)
            for c in clients.values():  # warm-up
                for _ in range(50):
                    assert c.get("/clock").status_code == 200
            for _ in range(args.blocks):
                for auth, c in clients.items():
                    cpu0 = time.process_time()
                    for _ in range(per_block):
                        t0 = time.perf_counter()
                        r = c.get("/clock")
                        ms[auth].append((time.perf_counter() - t0) * 1000.0)
                        assert r.status_code == 200, r.text
                    cpu_s[auth] += time.process_time() - cpu0
            for c in clients.values():
                c.close()
        finally:
            for key in client.scan_iter(match=f"ridepool:{run}-*"):
                client.delete(key)
            client.close()
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=10)

    def summary(values: list[float]) -> dict[str, float]:
        v = sorted(values)
        return {
            "p50_ms": round(statistics.median(v), 3),
            "p99_ms": round(v[int(0.99 * (len(v) - 1))], 3),
            "calls": len(v),
        }

    on, off = summary(ms[True]), summary(ms[False])
    on["cpu_ms_per_call"] = round(1000.0 * cpu_s[True] / len(ms[True]), 3)
    off["cpu_ms_per_call"] = round(1000.0 * cpu_s[False] / len(ms[False]), 3)
    print(json.dumps({  # noqa: T201
        "benchmark": "GET /clock in-process, auth vs no auth (alternating blocks)",
        "auth": on,
        "no_auth": off,
        "auth_cost_p50_ms": round(on["p50_ms"] - off["p50_ms"], 3),
        "ratio_p50": round(on["p50_ms"] / off["p50_ms"], 3),
        "auth_cpu_cost_ms_per_call": round(on["cpu_ms_per_call"] - off["cpu_ms_per_call"], 3),
        "cpus": os.cpu_count(),
        "load_average_1m": round(os.getloadavg()[0], 2),
    }, indent=2))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
