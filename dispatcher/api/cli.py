"""`ridepool dispatcher`: the dispatcher's REST API under uvicorn, on a Redis fleet store.

Options given on the command line win; the others come from `RIDEPOOL_DISPATCHER_*` (see
`DispatcherSettings`), then, for the Redis URL and the run name, from `RIDEPOOL_REDIS_URL` and
`RIDEPOOL_RUN` (what `ridepool repositioner` and `ridepool replay` read), then the defaults. The
scenario options are `ridepool simulate`'s.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import socket
from typing import Any

from services.state.redis_url import redacted

LOG_LEVELS = ("critical", "error", "warning", "info", "debug", "trace")
"""uvicorn's log levels."""
SHARED_ENV = {"redis_url": "RIDEPOOL_REDIS_URL", "run": "RIDEPOOL_RUN"}
"""Settings the worker reads from these variables too: the dispatcher falls back to them."""
_SCENARIO_DESTS = ("scenario", "demand", "seed")
"""Scenario options with a parser default; reset to None so the environment can give them."""


def add_dispatcher_parser(sub: Any) -> None:
    from services.cli_options import add_scenario_options, add_window_options, tcp_port

    p = sub.add_parser(
        "dispatcher",
        help="run the dispatcher's REST API (batches every 60 s of the clock)",
        description="Serve the dispatcher's REST API (docs/SERVICES.md) with uvicorn, keeping "
        "the fleet state in Redis under ridepool:<run>. In replay mode (default) the client "
        "drives the clock with POST /clock; in live mode the clock runs by itself (--speed, "
        "--time-of-day) and vehicles that report late or never are planned along their "
        "schedules (docs/SERVICES.md, Live mode). Every endpoint but /healthz needs a bearer "
        "token (`ridepool tokens create`).",
    )
    add_scenario_options(p)
    p.set_defaults(**dict.fromkeys(_SCENARIO_DESTS))
    g = p.add_argument_group("dispatcher")
    g.add_argument("--host", default="127.0.0.1", help="bind address (default %(default)s)")
    g.add_argument(
        "--port", type=tcp_port, default=8000, help="TCP port, 1 to 65535 (default %(default)s)"
    )
    g.add_argument(
        "--redis-url",
        default=None,
        help="Redis server (default $RIDEPOOL_DISPATCHER_REDIS_URL, $RIDEPOOL_REDIS_URL or "
        "redis://127.0.0.1:6379/0)",
    )
    g.add_argument(
        "--run",
        default=None,
        help="run name: keys under ridepool:<run> (default $RIDEPOOL_DISPATCHER_RUN, "
        "$RIDEPOOL_RUN or 'default')",
    )
    add_window_options(g)
    g.add_argument(
        "--clock",
        choices=("replay", "live"),
        default=None,
        help="replay: POST /clock drives it; live: wall time (default replay)",
    )
    g.add_argument(
        "--assignment",
        choices=("v2rb", "insertion"),
        default=None,
        help="v2rb: bundles + ILP (paper); insertion: cheaper heuristic (default v2rb)",
    )
    g.add_argument(
        "--lock-assigned",
        action="store_const",
        const=True,
        default=None,
        help="v2rb: keep a request assigned but not yet picked up with its vehicle (default: any "
        "vehicle may take it at the next batch, the paper's eq. 9)",
    )
    g.add_argument(
        "--no-repositioning",
        dest="repositioning",
        action="store_const",
        const=False,
        default=None,
        help="do not wait for a repositioner at the 900 s ticks",
    )
    g.add_argument(
        "--repositioning-interval-s",
        type=float,
        default=None,
        help="seconds between repositioning ticks (default 900 s)",
    )
    g.add_argument(
        "--ack-timeout-s",
        type=float,
        default=None,
        help="how long POST /clock waits for the repositioner at a tick (default 120 s)",
    )
    g.add_argument(
        "--max-snap-m",
        type=float,
        default=None,
        help="refuse a {lat, lon} farther than this from every access node (default 500 m)",
    )
    g.add_argument(
        "--max-body-bytes",
        type=int,
        default=None,
        help="answer 413 to a larger body, bulk calls aside: --max-bulk-body-bytes (default "
        "1048576 bytes = 1 MiB)",
    )
    g.add_argument(
        "--max-bulk-body-bytes",
        type=int,
        default=None,
        help="the limit of POST /requests/bulk, /vehicles/bulk, /vehicles/events and /clock "
        "(default 33554432 bytes = 32 MiB)",
    )
    g.add_argument(
        "--keep-s",
        type=float,
        default=None,
        help="keep a finished run's keys this long, then Redis drops them (default 604800 s = 7 "
        "days)",
    )
    g.add_argument(
        "--speed",
        type=float,
        default=None,
        help="live mode: clock seconds per wall second, e.g. 60 runs an hour in a minute (default "
        "1)",
    )
    g.add_argument(
        "--time-of-day",
        action="store_const",
        const=True,
        default=None,
        help="live mode: start the clock at the current local time of day instead of --start "
        "(batches before it do not run)",
    )
    g.add_argument(
        "--offline-after-s",
        type=float,
        default=None,
        help="live mode: clock seconds without a report after which a vehicle gets no new "
        "requests (default 600 s)",
    )
    g.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        default="info",
        help="uvicorn's log level (default %(default)s)",
    )
    g.add_argument(
        "--access-log",
        action="store_true",
        help="log every request (uvicorn's access log; off by default)",
    )
    g.add_argument(
        "--no-auth",
        dest="auth",
        action="store_const",
        const=False,
        default=None,
        help="serve without tokens, every caller an operator: only with a loopback --host "
        "(127.0.0.1, ::1, localhost)",
    )
    p.set_defaults(func=cmd_dispatcher)


def settings_from_args(args: argparse.Namespace) -> Any:
    """`DispatcherSettings` of the options given (None: not given), over the environment."""
    from dispatcher.api.settings import DispatcherSettings
    from services.cli_options import MAX_TIME_S, time_option_s
    from services.timefmt import format_hhmm

    given: dict[str, Any] = {
        "redis_url": args.redis_url,
        "run": args.run,
        "scenario": args.scenario,
        "trips": args.trips,
        "graphml": args.graphml,
        "demand": args.demand,
        "date": args.date,
        "all_dates": args.all_dates or None,
        "subsample": args.subsample,
        "time_factor": args.time_factor,
        "routing": args.routing,
        "seed": args.seed,
        "start_s": None if args.start is None else time_option_s("--start", args.start, 0.0),
        "end_s": None if args.end is None else time_option_s("--end", args.end, 0.0),
        "clock": args.clock,
        "assignment": args.assignment,
        "lock_assigned": args.lock_assigned,
        "repositioning": args.repositioning,
        "repositioning_interval_s": args.repositioning_interval_s,
        "ack_timeout_s": args.ack_timeout_s,
        "max_snap_m": args.max_snap_m,
        "max_body_bytes": args.max_body_bytes,
        "max_bulk_body_bytes": args.max_bulk_body_bytes,
        "auth": getattr(args, "auth", None),
        "keep_s": getattr(args, "keep_s", None),
        "speed": args.speed,
        "time_of_day": args.time_of_day,
        "offline_after_s": args.offline_after_s,
    }
    for name, variable in SHARED_ENV.items():
        own = f"RIDEPOOL_DISPATCHER_{name.upper()}"
        if given[name] is None and own not in os.environ and variable in os.environ:
            given[name] = os.environ[variable]
    warn_unknown_settings(DispatcherSettings)
    settings = DispatcherSettings(**{k: v for k, v in given.items() if v is not None})
    if settings.clock != "live" and (args.speed is not None or args.time_of_day):
        raise ValueError("--speed and --time-of-day are for --clock live")
    settings.live_start_s()  # a time of day after the slice end: refused here, not at start
    start_s, end_s = settings.start_s, settings.slice_end_s
    if not 0.0 <= start_s <= MAX_TIME_S or not 0.0 <= end_s <= MAX_TIME_S:
        raise ValueError(
            f"the slice {start_s:g}-{end_s:g} s (--start/--end or RIDEPOOL_DISPATCHER_START_S/"
            f"_END_S): times run from 0 to {MAX_TIME_S:g} s (48h)"
        )
    if end_s <= start_s:
        raise ValueError(
            f"the slice start {format_hhmm(start_s)} (--start or RIDEPOOL_DISPATCHER_START_S) "
            f"is not before its end {format_hhmm(end_s)} (--end or RIDEPOOL_DISPATCHER_END_S; "
            "default 24h, fleetpy-example 2h)"
        )
    return settings


def warn_unknown_settings(settings: Any) -> None:
    """A warning line for each variable of the `settings` model's prefix
    (`RIDEPOOL_DISPATCHER_*`) that names none of its fields (a typo would otherwise be ignored
    without a word); `RIDEPOOL_DISPATCHER_URL` is the replay's."""
    from services.cli_options import stderr_line

    prefix = settings.model_config["env_prefix"]
    for variable in sorted(os.environ):
        if not variable.startswith(prefix) or variable == "RIDEPOOL_DISPATCHER_URL":
            continue
        if variable.removeprefix(prefix).lower() not in settings.model_fields:
            stderr_line(
                f"ridepool: warning: {variable} is not a dispatcher setting; ignored "
                "(`ridepool env` lists the variables, `ridepool dispatcher --help` the settings)"
            )


def is_loopback(host: str) -> bool:
    """Does binding `host` keep the port on this machine?"""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def bound_socket(host: str, port: int) -> socket.socket:
    """A TCP socket bound to host:port (not yet listening: uvicorn listens on it); ValueError
    naming --port if the port is in use or the address cannot be bound."""
    address = host.strip("[]")
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn: TIME_WAIT is free
    try:
        sock.bind((address, port))
    except OSError as exc:
        sock.close()
        busy = exc.errno == errno.EADDRINUSE
        why = "the port is in use (another dispatcher? `ridepool down`)" if busy else str(exc)
        raise ValueError(
            f"--host {host} --port {port}: cannot listen there: {why}; choose another --port"
        ) from None
    return sock


def cmd_dispatcher(args: argparse.Namespace) -> int:
    """Bind the port, open the store, load the scenario and claim the run before uvicorn
    starts, so that a start-up failure (port in use, Redis unreachable, `RunMismatch`) is one
    `ridepool: error:` line and exit code 2 rather than a traceback from uvicorn's lifespan, and
    a busy port leaves no claim behind. Exit code 1 if uvicorn does not start all the same."""
    import redis
    import uvicorn

    from dispatcher.api.app import create_app, finished_hook, open_redis_store
    from services.cli_options import warn_if_no_trips
    from services.scenario_build import build_scenario

    settings = settings_from_args(args)
    if not settings.auth and not is_loopback(args.host):
        raise ValueError(
            f"--no-auth with --host {args.host}: serving without tokens is allowed only on a "
            "loopback address (127.0.0.1, ::1, localhost)"
        )
    sock = bound_socket(args.host, args.port)  # before the claim: held until uvicorn listens
    store, client = open_redis_store(settings)
    try:
        try:
            client.ping()
        except redis.RedisError as exc:
            where = redacted(settings.redis_url)
            raise StartupError(f"Redis at {where} does not answer: {exc}") from None
        scenario = build_scenario(settings.scenario_config())
        warn_if_no_trips(scenario.requests, settings.start_s, settings.slice_end_s)
        app = create_app(settings, store=store, scenario=scenario)  # RunMismatch: a ValueError
        app.state.run = settings.key_prefix
        app.state.on_finished = finished_hook(store, settings)
        config = uvicorn.Config(
            app,
            host=args.host,
            port=args.port,
            log_level=args.log_level,
            access_log=args.access_log,
        )
        server = uvicorn.Server(config)
        with contextlib.suppress(KeyboardInterrupt):  # as uvicorn.run: Ctrl-C is a clean stop
            server.run(sockets=[sock])
    finally:
        sock.close()
        client.close()
    return 0 if server.started else 1


class StartupError(ValueError):
    """The dispatcher cannot start (`ridepool` prints the message as its error line)."""
