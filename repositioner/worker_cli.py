"""`ridepool repositioner`: the repositioner worker process, on a Redis fleet store.

Command-line glue (the scenario options come from `services.cli_options`, the repositioning
options from `repositioner.options`, as for every command that takes them); the worker itself is
`repositioner.worker.RepositionerWorker`.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
from types import FrameType
from typing import Any

from services.state.redis_url import DEFAULT_REDIS_URL, REDIS_URL_ENV

RUN_ENV = "RIDEPOOL_RUN"
REDIS_CONNECT_TIMEOUT_S = 5.0
REDIS_TIMEOUT_S = 30.0
"""As the dispatcher's (`dispatcher.api.app`): a store call with no answer fails, not hangs."""


def add_store_options(p: argparse.ArgumentParser) -> None:
    """--redis-url and --run, shared by the service commands."""
    g = p.add_argument_group("fleet store")
    g.add_argument(
        "--redis-url",
        default=os.environ.get(REDIS_URL_ENV, DEFAULT_REDIS_URL),
        help=f"Redis server (default ${REDIS_URL_ENV} or {DEFAULT_REDIS_URL})",
    )
    g.add_argument(
        "--run",
        default=os.environ.get(RUN_ENV, "default"),
        help=f"run name: keys live under ridepool:<run> (default ${RUN_ENV} or 'default')",
    )


def add_repositioner_parser(sub: Any) -> None:
    from repositioner.options import add_repositioning_options
    from services.cli_options import add_scenario_options, add_window_options

    p = sub.add_parser(
        "repositioner",
        help="run the repositioner worker on a Redis fleet store (replay lockstep)",
        description="Run the repositioning algorithm at every 900 s tick of the shared clock: "
        "snapshot from Redis, orders to the orders stream, tick acknowledged. Stops on "
        "Ctrl-C / SIGTERM; a restarted worker resumes at the first tick it had not acknowledged.",
    )
    add_scenario_options(p)
    add_window_options(p.add_argument_group("run"))
    add_store_options(p)
    add_repositioning_options(p)
    w = p.add_argument_group("worker")
    w.add_argument(
        "--repositioning-interval-s",
        type=float,
        default=900.0,
        help="seconds between ticks, the dispatcher's --repositioning-interval-s (default "
        "%(default)g s)",
    )
    w.add_argument(
        "--clock",
        choices=("replay", "live"),
        default="replay",
        help="the dispatcher's --clock: live follows its clock and runs only the latest tick "
        "due (default %(default)s)",
    )
    w.add_argument(
        "--poll-s", type=float, default=0.005, help="store polling period (default %(default)g s)"
    )
    w.add_argument(
        "--heartbeat-ttl-s",
        type=float,
        default=10.0,
        help="heartbeat key lifetime (default %(default)g s)",
    )
    w.add_argument(
        "--exit-when-done", action="store_true", help="exit once every tick of the run is done"
    )
    w.add_argument(
        "--check-health",
        action="store_true",
        help="only check: exit 0 if a worker's heartbeat for --run is fresh, else 1 "
        "(a container health check)",
    )
    p.set_defaults(func=cmd_repositioner)


def check_health(redis_url: str, run: str) -> bool:
    """Is the heartbeat of the worker of `run` fresh?"""
    import redis

    from repositioner.worker import PROCESS
    from services.state.keys import Keys
    from services.state.protocol import BackendError
    from services.state.redis_store import RedisFleetStore

    client = redis.Redis.from_url(redis_url, socket_connect_timeout=1.0, socket_timeout=1.0)
    try:
        return RedisFleetStore(client, prefix=Keys.for_run(run).prefix).alive(PROCESS)
    except BackendError:  # Redis down: nobody's heartbeat is fresh
        return False
    finally:
        client.close()


def worker_run_settings(args: argparse.Namespace, start_s: float, end_s: float) -> dict[str, str]:
    """What the worker claims as the run's settings (`FleetStore.claim_run`): those that decide
    its ticks and their orders."""
    from services.state.run_settings import seconds

    return {
        "start_s": seconds(start_s),
        "end_s": seconds(end_s),
        "repositioning_interval_s": seconds(args.repositioning_interval_s),
        "scenario": args.scenario,
        "seed": str(args.seed),
        # what kpis.json is labelled with: a replay of other labels is refused
        "repositioning": args.repositioning,
        "forecast": forecast_label(args.repositioning, args.forecast),
    }


def forecast_label(repositioning: str, forecast: str) -> str:
    """The forecast a run's algorithm uses: "none" for one that uses none (none, react)."""
    return forecast if repositioning not in ("none", "react") else "none"


def connect(redis_url: str) -> Any:
    """A Redis client of `redis_url` that answered PING (timeouts as the dispatcher's), or None
    after one `ridepool: error:` line."""
    import redis

    from services.cli_options import stderr_line
    from services.state.redis_url import redacted, why_refused

    client = redis.Redis.from_url(
        redis_url,
        socket_connect_timeout=REDIS_CONNECT_TIMEOUT_S,
        socket_timeout=REDIS_TIMEOUT_S,
        health_check_interval=30,
    )
    try:
        client.ping()
    except redis.RedisError as exc:
        client.close()
        stderr_line(f"ridepool: error: --redis-url {redacted(redis_url)}: {why_refused(exc)}")
        return None
    return client


def cmd_repositioner(args: argparse.Namespace) -> int:
    """Check the options, connect (PING), claim the run's settings (`RunMismatch`, one
    `ridepool: error:` line, if the run has others), build the scenario, run the worker."""
    from services.cli_options import stderr_line, time_window_s
    from services.state.keys import Keys
    from services.state.protocol import RunLost
    from services.state.redis_store import RedisFleetStore
    from services.state.run_settings import claim_or_refuse

    if args.check_health:
        return 0 if check_health(args.redis_url, args.run) else 1
    start_s, end_s = time_window_s(args.start, args.end, scenario=args.scenario)
    if not args.poll_s > 0:
        raise ValueError(f"--poll-s {args.poll_s} must be positive")
    if not args.repositioning_interval_s > 0:
        raise ValueError(
            f"--repositioning-interval-s {args.repositioning_interval_s} must be positive"
        )
    keys = Keys.for_run(args.run)
    client = connect(args.redis_url)
    if client is None:
        return 1
    try:
        store = RedisFleetStore(client, prefix=keys.prefix)
        # before the scenario is built: a worker of another slice is refused at once
        mine = worker_run_settings(args, start_s, end_s)
        claim_or_refuse(store, mine, who="this worker", run=args.run)
        _run_worker(args, store, start_s, end_s, keys.prefix)
    except RunLost as exc:  # nothing to go on with: never re-create the run from zero
        stderr_line(f"ridepool: error: {exc} (the worker stops)")
        return 1
    finally:
        client.close()
    return 0


def _run_worker(
    args: argparse.Namespace, store: Any, start_s: float, end_s: float, prefix: str
) -> None:
    """Build the scenario and the algorithm, then run the worker until a signal (or done)."""
    from repositioner.choices import make_forecast_for, make_repositioner_for
    from repositioner.worker import RepositionerWorker, TickReport
    from services.cli_options import scenario_config, stderr_line, warn_if_no_trips
    from services.scenario_build import build_scenario
    from services.state.redis_url import redacted
    from services.timefmt import format_hhmm

    scenario = build_scenario(scenario_config(args), progress=stderr_line)
    warn_if_no_trips(scenario.requests, start_s, end_s)
    algorithm = make_repositioner_for(args)
    forecast = make_forecast_for(args, scenario)

    def report(r: TickReport) -> None:
        stderr_line(
            f"repositioner: tick {r.tick} ({format_hhmm(r.now_s)}): {len(r.orders)} orders for "
            f"{r.idle} idle vehicles in {r.step_s:.3f} s (snapshot {r.snapshot_s:.3f} s)"
        )

    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        worker = RepositionerWorker(
            store,
            scenario,
            algorithm=algorithm,
            forecast=forecast,
            seed=args.seed,
            start_s=start_s,
            end_s=end_s,
            interval_s=args.repositioning_interval_s,
            heartbeat_ttl_s=args.heartbeat_ttl_s,
            on_tick=report,
            live=args.clock == "live",
        )
        stderr_line(
            f"repositioner: {args.repositioning} on {redacted(args.redis_url)} run {args.run!r} "
            f"({prefix}), ticks {format_hhmm(start_s)}-{format_hhmm(end_s)} every "
            f"{args.repositioning_interval_s:g} s, next tick {worker.next_tick()}"
        )
        worker.run_forever(args.poll_s, stop=stop, exit_when_done=args.exit_when_done)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    stderr_line("repositioner: stopped")
