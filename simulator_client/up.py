"""`ridepool up`: Redis, the dispatcher and the repositioner worker as child processes.

Starts `redis-server` when one is on PATH and nothing answers at --redis-url (a local URL), then
`ridepool dispatcher` (uvicorn) and `ridepool repositioner` with the same scenario, slice, seed
and run; waits until each is healthy (Redis PING, the dispatcher's `/healthz`, the worker's
heartbeat key), prints where they are and keeps them running. Ctrl-C or SIGTERM stops them all
(SIGTERM, then SIGKILL after a grace period), and so does any child exiting by itself. The child
command lines are the ones `docker-compose.yml` runs (`service_argv`).
"""

from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any
from urllib.parse import urlparse

STOP_GRACE_S = 10.0
LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1", "")


def add_up_parser(sub: Any) -> None:
    from repositioner.worker_cli import (
        add_repositioning_options,
        add_slice_options,
        add_store_options,
    )
    from simulator_client.cli import add_scenario_options

    p = sub.add_parser(
        "up",
        help="start Redis, the dispatcher and the repositioner worker; stop them on Ctrl-C",
        description="Start the services of a replay run as child processes (Redis if needed, "
        "`ridepool dispatcher`, `ridepool repositioner`), wait for their health and keep them "
        "running until Ctrl-C / SIGTERM. Then play a slice with `ridepool replay --dispatcher "
        "URL` using the same scenario options, --start/--end and --seed.",
    )
    add_scenario_options(p)
    add_slice_options(p)
    add_store_options(p)
    g = p.add_argument_group("dispatcher")
    g.add_argument("--host", default="127.0.0.1", help="dispatcher bind address (127.0.0.1)")
    g.add_argument("--port", type=int, default=8000, help="dispatcher port (8000)")
    g.add_argument("--assignment", choices=("v2rb", "insertion"), default="v2rb")
    g.add_argument(
        "--log-level",
        choices=("critical", "error", "warning", "info", "debug", "trace"),
        default="info",
        help="dispatcher (uvicorn) log level; info logs every request (default info)",
    )
    add_repositioning_options(p)
    u = p.add_argument_group("up")
    u.add_argument(
        "--no-redis", action="store_true", help="never start redis-server (use --redis-url's)"
    )
    u.add_argument(
        "--redis-dir",
        type=Path,
        default=None,
        help="where the redis-server started here keeps its append-only file (default: "
        "<cache>/redis-<port>; a restart resumes the runs it holds)",
    )
    u.add_argument(
        "--startup-timeout-s",
        type=float,
        default=300.0,
        help="how long each service may take to become healthy (300 s: a cold scenario build)",
    )
    p.set_defaults(func=cmd_up)


# -- the child command lines (also docker-compose.yml's) ------------------------------------------


def scenario_argv(args: argparse.Namespace) -> list[str]:
    """The scenario and slice options of `args` as command-line words (only those given)."""
    out = ["--scenario", args.scenario, "--seed", str(args.seed)]
    for flag, value in (
        ("--trips", args.trips),
        ("--graphml", args.graphml),
        ("--date", args.date),
        ("--subsample", args.subsample),
        ("--time-factor", args.time_factor),
        ("--start", args.start),
        ("--end", args.end),
    ):
        if value is not None:
            out += [flag, str(value)]
    if args.scenario == "fleetpy-example":
        out += ["--demand", args.demand]
    return out


def repositioning_argv(args: argparse.Namespace) -> list[str]:
    return [
        "--repositioning", args.repositioning,
        "--forecast", args.forecast,
        "--horizon-s", str(args.horizon_s),
        "--samples", str(args.samples),
        "--gamma", str(args.gamma),
        "--workers", str(args.workers),
        *(["--history-trips", str(args.history_trips)] if args.history_trips else []),
    ]  # fmt: skip


def service_argv(args: argparse.Namespace, service: str) -> list[str]:
    """`ridepool <service> ...` words (without the program) for "dispatcher" or "repositioner"."""
    store = ["--redis-url", args.redis_url, "--run", args.run]
    if service == "dispatcher":
        return [
            "dispatcher", *scenario_argv(args), *store,
            "--host", args.host, "--port", str(args.port), "--assignment", args.assignment,
            *([] if args.log_level == "info" else ["--log-level", args.log_level]),
        ]  # fmt: skip
    if service == "repositioner":
        return ["repositioner", *scenario_argv(args), *store, *repositioning_argv(args)]
    raise ValueError(f"service={service!r}: expected 'dispatcher' or 'repositioner'")


def ridepool_command() -> list[str]:
    """How to run `ridepool` in a child: this interpreter, so the same installation."""
    return [sys.executable, "-m", "simulator_client.cli"]


# -- children -------------------------------------------------------------------------------------


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None
    pump: threading.Thread | None = field(default=None, repr=False)

    def start(self, out: IO[str]) -> None:
        self.proc = subprocess.Popen(
            self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        self.pump = threading.Thread(target=_pump, args=(self, out), daemon=True)
        self.pump.start()

    def exited(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _pump(child: Child, out: IO[str]) -> None:
    """Copy a child's output line by line, each line prefixed with its name."""
    assert child.proc is not None and child.proc.stdout is not None
    for raw in child.proc.stdout:
        out.write(f"[{child.name}] {raw.decode(errors='replace').rstrip()}\n")
        out.flush()


def wait_until(
    what: str,
    healthy: Callable[[], bool],
    *,
    children: Sequence[Child],
    timeout_s: float,
    stop: threading.Event,
    poll_s: float = 0.1,
) -> None:
    """Poll `healthy` until it holds; RuntimeError if a child exits or time runs out."""
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        for c in children:
            code = c.exited()
            if code is not None:
                raise RuntimeError(f"{c.name} exited with code {code} while waiting for {what}")
        if healthy():
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} not healthy after {timeout_s:.0f} s")
        stop.wait(poll_s)
    raise KeyboardInterrupt


def redis_answers(url: str) -> bool:
    import redis

    client = redis.Redis.from_url(url, socket_connect_timeout=0.5, socket_timeout=0.5)
    try:
        return bool(client.ping())
    except redis.RedisError:
        return False
    finally:
        client.close()


def http_ok(url: str) -> bool:
    """Does `url` answer 200? Straight to it: an HTTP_PROXY of the environment is not used."""
    import httpx

    try:
        return httpx.get(url, timeout=1.0, trust_env=False).status_code == 200
    except httpx.HTTPError:
        return False


def port_free(host: str, port: int) -> bool:
    """Can a server bind `host:port` (nobody else listens there)?"""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def worker_alive(redis_url: str, run: str) -> bool:
    from repositioner.worker_cli import check_health

    return check_health(redis_url, run)


REDIS_PERSISTENCE = ["--save", "", "--appendonly", "yes", "--appendfsync", "everysec"]
"""Redis keeps an append-only file, fsynced every second (no RDB snapshots): a restarted Redis
has the writes it acknowledged but those of the last second if the machine crashed, or of up to
2 s if its disk was slow (README, "Redis persistence"). docker-compose.yml runs the same flags."""


def redis_child(url: str, data_dir: Path | None = None) -> Child | None:
    """A `redis-server` child for a local `url` keeping its AOF in `data_dir` (default
    `<cache>/redis-<port>`), or None (remote URL / no binary)."""
    parsed = urlparse(url)
    exe = shutil.which("redis-server")
    if exe is None or parsed.scheme != "redis" or (parsed.hostname or "") not in LOCAL_HOSTS:
        return None
    port = parsed.port or 6379
    if data_dir is None:
        from services.cache import cache_dir

        data_dir = cache_dir() / f"redis-{port}"
    data_dir.mkdir(parents=True, exist_ok=True)
    argv = [exe, "--port", str(port), "--bind", "127.0.0.1", *REDIS_PERSISTENCE]
    return Child("redis", [*argv, "--dir", str(data_dir)])


# -- the command ----------------------------------------------------------------------------------


def cmd_up(args: argparse.Namespace) -> int:
    from repositioner.worker_cli import slice_s
    from simulator_client.cli import _stderr

    slice_s(args)  # refuse a bad slice before starting anything
    if not port_free(args.host, args.port):
        # else the health check could pass on whoever listens there, not our dispatcher
        _stderr(
            f"ridepool: error: --host {args.host} --port {args.port}: the port is in use "
            "(another dispatcher?); choose another --port"
        )
        return 1
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    children: list[Child] = []
    out = sys.stderr
    try:
        if not redis_answers(args.redis_url):
            server = None if args.no_redis else redis_child(args.redis_url, args.redis_dir)
            if server is None:
                _stderr(
                    f"ridepool: error: no Redis answers at {args.redis_url} and none can be "
                    "started here (redis-server not on PATH, a remote URL, or --no-redis)"
                )
                return 1
            server.start(out)
            children.append(server)
            wait_until("redis", lambda: redis_answers(args.redis_url), children=children,
                       timeout_s=10.0, stop=stop)  # fmt: skip
        base = ridepool_command()
        dispatcher = Child("dispatcher", [*base, *service_argv(args, "dispatcher")])
        worker = Child("repositioner", [*base, *service_argv(args, "repositioner")])
        health_url = f"http://{_url_host(args.host)}:{args.port}/healthz"
        for child in (dispatcher, worker):
            child.start(out)
            children.append(child)
        wait_until(health_url, lambda: http_ok(health_url), children=children,
                   timeout_s=args.startup_timeout_s, stop=stop)  # fmt: skip
        wait_until("the repositioner heartbeat", lambda: worker_alive(args.redis_url, args.run),
                   children=children, timeout_s=args.startup_timeout_s, stop=stop)  # fmt: skip
        _stderr(
            f"ridepool up: redis {args.redis_url} (run {args.run!r}), dispatcher "
            f"http://{_url_host(args.host)}:{args.port} (docs at /docs), repositioner "
            f"{args.repositioning}; pids "
            + ", ".join(f"{c.name} {c.proc.pid}" for c in children if c.proc is not None)
            + ". Ctrl-C stops them."
        )
        while not stop.is_set():
            for c in children:
                code = c.exited()
                if code is not None:
                    _stderr(f"ridepool up: {c.name} exited with code {code}; stopping the rest")
                    return 1
            stop.wait(0.2)
        return 0
    except KeyboardInterrupt:
        return 0
    except RuntimeError as exc:
        _stderr(f"ridepool: error: {exc}")
        return 1
    finally:
        for c in reversed(children):  # the worker first, Redis last
            c.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
        if children:
            _stderr("ridepool up: stopped " + ", ".join(c.name for c in reversed(children)))


def _url_host(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "") else (f"[{host}]" if ":" in host else host)
