"""`ridepool replay`: a scenario slice played through a running dispatcher (see `replay.py`)."""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

DISPATCHER_URL_ENV = "RIDEPOOL_DISPATCHER_URL"
DEFAULT_DISPATCHER_URL = "http://127.0.0.1:8000"


def add_replay_parser(sub: Any) -> None:
    from repositioner.options import add_repositioning_options
    from services.cli_numbers import http_url
    from services.cli_options import add_out_options, add_scenario_options, add_window_options

    p = sub.add_parser(
        "replay",
        help="play a scenario slice through a running dispatcher (REST, lockstep clock)",
        description="Register the fleet, stream the scenario's requests to the dispatcher's REST "
        "API, play the world and drive the shared clock in lockstep; then write the outputs of "
        "`ridepool simulate` (kpis.json, events.parquet, requests.parquet, vehicles.parquet, "
        "fleet_states.csv, zones.csv, zones.geojson, run.json; docs/OUTPUTS.md) to --out. "
        "The dispatcher and repositioner must run the same scenario, --start/--end and --seed "
        "(as `ridepool up` starts them). The assignment, repositioning and forecast options "
        "label kpis.json: a replay whose labels differ from the services' run settings is "
        "refused. The token: --token, else $RIDEPOOL_TOKEN, else the file `ridepool up` wrote "
        "for the --dispatcher URL.",
    )
    p.add_argument(
        "--dispatcher",
        type=http_url,
        default=os.environ.get(DISPATCHER_URL_ENV, DEFAULT_DISPATCHER_URL),
        help=f"dispatcher base URL (default ${DISPATCHER_URL_ENV} or {DEFAULT_DISPATCHER_URL})",
    )
    p.add_argument(
        "--token",
        default=None,
        help="an operator token (default $RIDEPOOL_TOKEN, then the file of `ridepool up` for "
        "the --dispatcher URL; none: no header, for a --no-auth dispatcher)",
    )
    p.add_argument(
        "--run",
        default=os.environ.get("RIDEPOOL_RUN"),
        help="refuse a dispatcher that serves another run (default $RIDEPOOL_RUN; none: any)",
    )
    add_scenario_options(p)
    g = p.add_argument_group("run")
    add_window_options(g)
    g.add_argument("--fleet", type=int, required=True, help="number of vehicles (required)")
    add_out_options(g)
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--json", action="store_true", help="print kpis.json instead of the table")
    g.add_argument(
        "--sequential",
        action="store_true",
        help="send a batch's vehicle reports in a call of their own, then its requests, then the "
        "clock (default: reports and requests ride on POST /clock; the result is the same)",
    )
    g.add_argument(
        "--resume",
        action="store_true",
        help="continue the run the services hold (a replay that died): rebuild the world to "
        "the dispatcher's clock from the answers stored with its batches, then go on; the "
        "outputs are those of a run that never stopped (give the same options as the first)",
    )
    a = p.add_argument_group("labels")
    a.add_argument(
        "--assignment",
        choices=("v2rb", "insertion"),
        default="v2rb",
        help="the dispatcher's --assignment, for kpis.json's labels (default %(default)s)",
    )
    a.add_argument(
        "--lock-assigned",
        action="store_true",
        help="the dispatcher's --lock-assigned, for kpis.json's labels",
    )
    add_repositioning_options(p)
    p.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    started_s = time.perf_counter()
    from dispatcher.options import assignment_config_of
    from repositioner.choices import repositioning_params
    from services.cli_options import (
        out_folder,
        scenario_config,
        stderr_line,
        time_window_s,
        warn_if_no_trips,
    )
    from services.scenario_build import build_scenario
    from simulator_client.replay.client import run_replay
    from simulator_client.replay.http_client import DispatcherClient, ReplayError, ReplayRefused
    from simulator_client.run.simulate import write_and_show
    from simulator_client.up.tokenfile import find_token

    if args.fleet <= 0:
        raise ValueError(f"--fleet {args.fleet} must be a positive number of vehicles")
    start_s, end_s = time_window_s(args.start, args.end, scenario=args.scenario)
    uses_forecast = args.repositioning not in ("none", "react")
    token = find_token(args.dispatcher, args.token)
    try:
        # --out is made before the run (a fresh run cannot be replayed into the same
        # services), and removed again if the run fails before writing into it
        # (--resume: the same --out as the replay that died)
        with out_folder(args.out, overwrite=args.overwrite or args.resume):
            with DispatcherClient(args.dispatcher, token=token) as api:
                api.health()  # before the scenario build: fail fast
                check_run(api, args)
                scenario = build_scenario(scenario_config(args), progress=stderr_line)
                warn_if_no_trips(scenario.requests, start_s, end_s)
                result = run_replay(
                    scenario,
                    api,
                    fleet_size=args.fleet,
                    start_s=start_s,
                    end_s=end_s,
                    seed=args.seed,
                    progress=not args.no_progress,
                    assignment_config=assignment_config_of(args),
                    repositioning_name=args.repositioning,
                    repositioning_params=repositioning_params(args),
                    forecast_name=args.forecast if uses_forecast else None,
                    overlap=not args.sequential,
                    resume=args.resume,
                )
            return write_and_show(
                result, args.out, as_json=args.json, args=args, started_s=started_s
            )
    except ReplayRefused as exc:  # the services' run does not take this replay's settings
        stderr_line(f"ridepool: error: {exc}")
        return 2
    except ReplayError as exc:
        stderr_line(f"ridepool: error: {exc}")
        return 1


def check_run(api: Any, args: argparse.Namespace) -> None:
    """`ReplayError` if the services run another run (`--run`) or other labels than ours (the
    assignment, repositioning and forecast of `GET /run`'s settings), naming each difference."""
    from repositioner.worker_cli import forecast_label
    from services.state.rules import settings_mismatch
    from simulator_client.replay.http_client import ReplayRefused

    run = api.get_run()
    if run is None:  # a dispatcher older than GET /run: nothing to compare
        return
    if args.run is not None and run.get("run") != args.run:
        raise ReplayRefused(
            f"--run {args.run}: the dispatcher at {api.base_url} serves run {run.get('run')!r}"
        )
    mine = {
        "assignment": args.assignment,
        "reassign_unpicked": str(not args.lock_assigned).lower(),
        "repositioning": args.repositioning,
        "forecast": forecast_label(args.repositioning, args.forecast),
    }
    differ = settings_mismatch(
        run.get("settings", {}), mine, who="this replay", theirs=f"run {run.get('run')!r}"
    )
    if differ is not None:
        raise ReplayRefused(
            f"{differ}: replay with the services' options (`ridepool runs show "
            f"{run.get('run')}`), or start the services with the replay's"
        )
