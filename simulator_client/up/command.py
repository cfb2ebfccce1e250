"""`ridepool up` / `ridepool down`: Redis, the dispatcher and the repositioner worker.

`up` starts `redis-server` when one is on PATH and nothing answers at --redis-url (a local URL;
with the URL's password as its `requirepass`), deletes the run's keys if --fresh, makes an
operator token for the run and writes it where `ridepool replay` finds it
(`simulator_client.up.tokenfile`), then starts `ridepool dispatcher` (uvicorn) and `ridepool
repositioner` with the same scenario, slice, seed and run, and waits until each is healthy
(Redis PING, the dispatcher's `/healthz`, the worker's heartbeat key).

By default it then **returns** (exit 0), leaving the services running in the background (their
own session, logs in the services folder): so `ridepool up ... && ridepool replay ...`, or the
two lines pasted one after the other, work with no `&` and no race. `ridepool down` stops them
(SIGTERM, then SIGKILL after a grace period) from the pid file and revokes the token. With
`--foreground` it stays, prefixes the children's output with their names, and Ctrl-C / SIGTERM
(or any child exiting) stops them all. A start that fails stops whatever it started. The child
command lines are the ones `docker-compose.yml` runs (`service_argv`); a Redis password goes to
them in `RIDEPOOL_REDIS_URL`, not on a command line `ps` shows.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

from services.cli_options import tcp_port
from services.state.redis_url import password_of, redacted
from simulator_client.up.children import (
    REDIS_PERSISTENCE,
    Child,
    http_ok,
    ours,
    port_free,
    read_state,
    redis_answers,
    redis_child,
    stop_pid,
    wait_until,
    worker_alive,
    write_state,
)

__all__ = [
    "REDIS_PERSISTENCE",
    "add_down_parser",
    "add_up_parser",
    "redis_child",
    "service_argv",
]


def add_up_parser(sub: Any) -> None:
    from dispatcher.options import LOCK_ASSIGNED_HELP
    from repositioner.options import add_repositioning_options
    from repositioner.worker_cli import add_store_options
    from services.cli_options import add_scenario_options, add_window_options

    p = sub.add_parser(
        "up",
        help="start Redis, the dispatcher and the repositioner worker; return once they answer",
        description="Start the services of a replay run (Redis if needed, `ridepool "
        "dispatcher`, `ridepool repositioner`), make an operator token for the run (written "
        "where `ridepool replay` finds it), wait until every service is healthy, then return "
        "and leave them running in the background: stop them with `ridepool down` (same --host "
        "and --port). --foreground keeps them in this terminal until Ctrl-C. Then play a slice "
        "with `ridepool replay` using the same scenario options, --start/--end and --seed.",
    )
    add_scenario_options(p)
    add_window_options(p.add_argument_group("run"))
    add_store_options(p)
    g = p.add_argument_group("dispatcher")
    g.add_argument(
        "--host", default="127.0.0.1", help="dispatcher bind address (default %(default)s)"
    )
    g.add_argument(
        "--port",
        type=tcp_port,
        default=8000,
        help="dispatcher TCP port, 1 to 65535 (default %(default)s)",
    )
    g.add_argument(
        "--assignment",
        choices=("v2rb", "insertion"),
        default="v2rb",
        help="v2rb: bundles + ILP (paper); insertion: cheaper heuristic (default %(default)s)",
    )
    g.add_argument("--lock-assigned", action="store_true", help=LOCK_ASSIGNED_HELP)
    g.add_argument(
        "--log-level",
        choices=("critical", "error", "warning", "info", "debug", "trace"),
        default="info",
        help="dispatcher (uvicorn) log level (default info)",
    )
    g.add_argument("--access-log", action="store_true", help="log every request (off)")
    g.add_argument(
        "--keep-s",
        type=float,
        default=None,
        help="keep a finished run's keys this long (default the dispatcher's: 7 days)",
    )
    add_repositioning_options(p)
    u = p.add_argument_group("up")
    u.add_argument(
        "--no-redis", action="store_true", help="never start redis-server (use --redis-url's)"
    )
    u.add_argument(
        "--fresh",
        action="store_true",
        help="delete the run's keys first (a run replayed before can be replayed again)",
    )
    u.add_argument(
        "--foreground",
        action="store_true",
        help="stay and show the services' output; Ctrl-C stops them (default: return)",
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
        help="how long each service may take to become healthy (default %(default)g s: a cold "
        "scenario build)",
    )
    p.set_defaults(func=cmd_up)


def add_down_parser(sub: Any) -> None:
    p = sub.add_parser(
        "down",
        help="stop the services `ridepool up` left running, and revoke its token",
        description="Stop the services that `ridepool up` started in the background for the "
        "dispatcher at --host/--port (SIGTERM, then SIGKILL after 10 s), revoke the operator "
        "token it made and delete its token file. The run's keys stay in Redis.",
    )
    p.add_argument(
        "--host", default="127.0.0.1", help="as given to `ridepool up` (default %(default)s)"
    )
    p.add_argument(
        "--port",
        type=tcp_port,
        default=8000,
        help="TCP port, as given to `ridepool up` (default %(default)s)",
    )
    p.set_defaults(func=cmd_down)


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
        ("--routing", getattr(args, "routing", None)),
        ("--start", args.start),
        ("--end", args.end),
    ):
        if value is not None:
            out += [flag, str(value)]
    if getattr(args, "all_dates", False):
        out.append("--all-dates")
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
    """`ridepool <service> ...` words (without the program) for "dispatcher" or "repositioner".

    A Redis URL with a password is left out (`service_env` gives it: `ps` shows command lines)."""
    url = [] if password_of(args.redis_url) else ["--redis-url", args.redis_url]
    store = [*url, "--run", args.run]
    if service == "dispatcher":
        return [
            "dispatcher", *scenario_argv(args), *store,
            "--host", args.host, "--port", str(args.port), "--assignment", args.assignment,
            *(["--lock-assigned"] if getattr(args, "lock_assigned", False) else []),
            *([] if args.log_level == "info" else ["--log-level", args.log_level]),
            *(["--access-log"] if args.access_log else []),
            *([] if args.keep_s is None else ["--keep-s", str(args.keep_s)]),
        ]  # fmt: skip
    if service == "repositioner":
        return ["repositioner", *scenario_argv(args), *store, *repositioning_argv(args)]
    raise ValueError(f"service={service!r}: expected 'dispatcher' or 'repositioner'")


def ridepool_command() -> list[str]:
    """How to run `ridepool` in a child: this interpreter, so the same installation."""
    return [sys.executable, "-m", "simulator_client.cli"]


def service_env(args: argparse.Namespace) -> dict[str, str] | None:
    """The children's extra variables: the Redis URL when it holds a password."""
    return {"RIDEPOOL_REDIS_URL": args.redis_url} if password_of(args.redis_url) else None


# -- the commands ---------------------------------------------------------------------------------

MARKERS = {"redis": "redis-server", "dispatcher": "simulator_client.cli",
           "repositioner": "simulator_client.cli"}  # fmt: skip
"""What a child's command line holds (`down` signals only processes that still match)."""


def dispatcher_url(host: str, port: int) -> str:
    return f"http://{_url_host(host)}:{port}"


def cmd_up(args: argparse.Namespace) -> int:
    from services.cli_options import stderr_line, time_window_s
    from simulator_client.up.tokenfile import services_dir

    time_window_s(args.start, args.end, scenario=args.scenario)  # before starting anything
    if not port_free(args.host, args.port):
        # else the health check could pass on whoever listens there, not our dispatcher
        stderr_line(
            f"ridepool: error: --host {args.host} --port {args.port}: the port is in use "
            "(another dispatcher? `ridepool down`); choose another --port"
        )
        return 1
    url = dispatcher_url(args.host, args.port)
    folder = services_dir(url)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    children: list[Child] = []
    tokens: list[str] = []  # the run's operator token, once made: revoked unless `up` succeeds
    started = False
    try:
        _start(args, url, folder, children, tokens, stop)
        started = True
        if not args.foreground:
            stderr_line(f"ridepool up: stop them with `ridepool down --host {args.host} --port "
                    f"{args.port}`; logs in {folder}")  # fmt: skip
            return 0
        stderr_line("ridepool up: Ctrl-C stops them.")
        while not stop.is_set():
            for c in children:
                code = c.exited()
                if code is not None:
                    stderr_line(f"ridepool up: {c.name} exited with code {code}; stopping the rest")
                    return 1
            stop.wait(0.2)
        return 0
    except KeyboardInterrupt:
        return 0
    except _NoRedis as exc:
        stderr_line(f"ridepool: error: {exc}")
        return 1
    except RuntimeError as exc:
        stderr_line(f"ridepool: error: {exc}")
        return 1
    finally:
        if args.foreground or not started:
            for c in reversed(children):  # the worker first, Redis last
                c.stop()
            (folder / "redis.conf").unlink(missing_ok=True)  # it holds the password
            for token_id in tokens:
                _forget_token(args.redis_url, url, token_id, folder)
            if children:
                stderr_line("ridepool up: stopped " + ", ".join(c.name for c in reversed(children)))
        for s, handler in previous.items():
            signal.signal(s, handler)


class _NoRedis(Exception):
    pass


def _start(
    args: argparse.Namespace,
    url: str,
    folder: Path,
    children: list[Child],
    tokens: list[str],
    stop: threading.Event,
) -> None:
    """Start every service (appended to `children`), make the run's operator token (its id
    appended to `tokens` as soon as it is stored, so that a failure after it can revoke it) and
    wait for their health."""
    from services.cli_options import stderr_line
    from services.state.tokens import Role, new_token
    from simulator_client.up.tokenfile import write_token

    out = sys.stderr
    log = None if args.foreground else folder
    if not redis_answers(args.redis_url):
        server = (
            None
            if args.no_redis
            else redis_child(args.redis_url, args.redis_dir, config_dir=folder)
        )
        if server is None:
            raise _NoRedis(
                f"no Redis answers at {redacted(args.redis_url)} and none can be started here "
                "(redis-server not on PATH, a remote URL, or --no-redis)"
            )
        server.log = None if log is None else log / "redis.log"
        server.start(out)
        children.append(server)
        wait_until("redis", lambda: redis_answers(args.redis_url), children=children,
                   timeout_s=10.0, stop=stop)  # fmt: skip
    client = _redis(args.redis_url)
    try:
        if args.fresh:
            from services.state.runs import delete_run

            count = delete_run(client, args.run)
            done = f"deleted run {args.run!r} ({count} keys)" if count else "nothing to delete"
            stderr_line(f"ridepool up: --fresh: {done}")
        token, record = new_token(Role.OPERATOR, label=f"ridepool up {url} run {args.run}")
        from services.state.tokens import RedisTokenStore

        RedisTokenStore(client).add_token(record)
        tokens.append(record.token_id)
    finally:
        client.close()
    token_file = write_token(url, token)
    base = ridepool_command()
    env = service_env(args)
    for name in ("dispatcher", "repositioner"):
        child = Child(name, [*base, *service_argv(args, name)], env=env)
        child.log = None if log is None else log / f"{name}.log"
        child.start(out)
        children.append(child)
    health_url = f"{url}/healthz"
    wait_until(health_url, lambda: http_ok(health_url), children=children,
               timeout_s=args.startup_timeout_s, stop=stop)  # fmt: skip
    wait_until("the repositioner heartbeat", lambda: worker_alive(args.redis_url, args.run),
               children=children, timeout_s=args.startup_timeout_s, stop=stop)  # fmt: skip
    if log is not None:
        write_state(folder, {
            "redis_url": args.redis_url, "run": args.run, "dispatcher": url,
            "token_id": record.token_id,
            "pids": {c.name: c.proc.pid for c in children if c.proc is not None},
        })  # fmt: skip
    stderr_line(
        f"ridepool up: redis {redacted(args.redis_url)} (run {args.run!r}), dispatcher {url} "
        f"(docs at /docs), repositioner {args.repositioning}; pids "
        + ", ".join(f"{c.name} {c.proc.pid}" for c in children if c.proc is not None)
        + f"; operator token {record.token_id} in {token_file} (`ridepool replay` reads it)"
        + f"; fleet map: {url}/map?access_token={token}"
    )


def _redis(url: str) -> Any:
    import redis

    return redis.Redis.from_url(url, socket_connect_timeout=2.0, socket_timeout=10.0)


def _forget_token(redis_url: str, url: str, token_id: str, folder: Path) -> None:
    """Revoke the run's token and delete its file (Redis gone: the file at least)."""
    import redis

    from services.state.protocol import BackendError
    from services.state.tokens import RedisTokenStore
    from simulator_client.up.tokenfile import remove_token

    remove_token(url)
    client = _redis(redis_url)
    try:
        RedisTokenStore(client).revoke_token(token_id)
    except (BackendError, redis.RedisError):
        pass
    finally:
        client.close()


def cmd_down(args: argparse.Namespace) -> int:
    from services.cli_options import stderr_line
    from simulator_client.up.tokenfile import services_dir

    url = dispatcher_url(args.host, args.port)
    folder = services_dir(url)
    state = read_state(folder)
    if state is None:
        stderr_line(f"ridepool: error: no services of `ridepool up` for {url} (no {folder}/"
                "services.json)")  # fmt: skip
        return 1
    pids: dict[str, int] = state.get("pids", {})
    stopped = []
    for name in ("repositioner", "dispatcher", "redis"):  # Redis last: the others use it
        pid = pids.get(name)
        if pid is not None and ours(int(pid), MARKERS[name]):
            stop_pid(int(pid), MARKERS[name])
            stopped.append(f"{name} {pid}")
    if state.get("token_id"):
        _forget_token(state["redis_url"], url, state["token_id"], folder)
    for name in ("services.json", "redis.conf"):  # redis.conf holds the password
        (folder / name).unlink(missing_ok=True)
    stderr_line("ridepool down: stopped " + (", ".join(stopped) or "nothing (none was running)"))
    return 0


def _url_host(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "") else (f"[{host}]" if ":" in host else host)
