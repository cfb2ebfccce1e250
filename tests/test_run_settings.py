"""The run's settings: the dispatcher and the worker claim theirs in the store and refuse a run
of other settings; the replay refuses a dispatcher of another slice or repositioning interval."""

from __future__ import annotations

import argparse
import asyncio
import logging

import pytest
import redis
from asgi_sync import SyncASGITransport, sync_client
from auth_helpers import operator_token
from dispatch_harness import random_trips, tiny_scenario

from dispatcher.api.app import create_app
from dispatcher.api.cli import settings_from_args
from dispatcher.api.settings import DispatcherSettings
from dispatcher.types import AssignmentConfig
from repositioner.worker_cli import worker_run_settings
from services.state.keys import Keys
from services.state.memory import MemoryFleetStore
from services.state.redis_store import RedisFleetStore
from services.state.run_settings import RunMismatch, claim_or_refuse
from simulator_client.cli.main import build_parser, main
from simulator_client.replay.client import run_replay
from simulator_client.replay.command import check_run
from simulator_client.replay.http_client import DispatcherClient, ReplayError
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import RunResult, deterministic_kpis

END_S, INTERVAL_S, SEED = 1800.0, 300.0, 7
DISPATCHER_RUN = {
    "start_s": "0.0",
    "end_s": "1800.0",
    "batch_interval_s": "60.0",
    "repositioning_interval_s": "300.0",
    "scenario": "fleetpy-example",
    "seed": "7",
    "assignment": "v2rb",
    "reassign_unpicked": "true",
}
NO_WORKER = {"repositioning": "none"}
"""What a dispatcher without repositioning claims besides (a worker is then refused)."""
WORKER = {"repositioning": "none", "forecast": "none"}
"""What the worker claims besides the slice (its algorithm: kpis.json's labels)."""


@pytest.fixture(scope="module")
def sc():
    return tiny_scenario(12, random_trips(30, 12, seed=11, until_s=END_S), zones=3)


def settings(**kw: object) -> DispatcherSettings:
    given = {
        "start_s": 0.0,
        "end_s": END_S,
        "repositioning_interval_s": INTERVAL_S,
        "scenario": "fleetpy-example",
        "seed": SEED,
        "run": "settings-test",
        "repositioning": False,
        **kw,
    }
    return DispatcherSettings(**given)  # type: ignore[arg-type]


def worker_args(*options: str) -> object:
    """`ridepool repositioner`'s parsed options (nothing run)."""
    return build_parser().parse_args(["repositioner", "--scenario", "fleetpy-example", *options])


# -- the dispatcher ------------------------------------------------------------------------------


def test_the_dispatcher_claims_its_settings_and_restarts_on_them(sc) -> None:
    store = MemoryFleetStore()
    create_app(settings(), store=store, scenario=sc)
    stored = store.claim_run({"start_s": "-1.0"})
    assert {k: v for k, v in stored.items() if k != "incarnation"} == {
        **DISPATCHER_RUN,
        **NO_WORKER,
    }
    create_app(settings(), store=store, scenario=sc)  # a restarted dispatcher: the same run


def test_a_dispatcher_of_another_slice_is_refused_naming_each_setting(sc) -> None:
    store = MemoryFleetStore()
    create_app(settings(), store=store, scenario=sc)
    with pytest.raises(RunMismatch) as refused:
        create_app(settings(start_s=600.0, seed=8), store=store, scenario=sc)
    assert str(refused.value) == (
        "run 'settings-test': start_s: this dispatcher has 600.0, the run has 0.0; "
        "seed: this dispatcher has 8, the run has 7 (start the dispatcher with the run's "
        "settings, or give another --run)"
    )


def test_the_lifespan_logs_the_refusal_in_one_line(sc, monkeypatch, caplog) -> None:
    import services.scenario_build

    monkeypatch.setattr(services.scenario_build, "build_scenario", lambda config: sc)
    store = MemoryFleetStore()
    store.claim_run({"start_s": "21600.0"})
    app = create_app(settings(), store=store)  # no scenario: installed by the lifespan

    async def start() -> None:
        async with app.router.lifespan_context(app):
            pass

    with caplog.at_level(logging.ERROR), pytest.raises(RunMismatch, match="start_s: this"):
        asyncio.run(start())
    assert [r.getMessage() for r in caplog.records] == [
        "ridepool: error: run 'settings-test': start_s: this dispatcher has 0.0, the run has "
        "21600.0 (start the dispatcher with the run's settings, or give another --run)"
    ]
    assert getattr(app.state, "core", None) is None


def test_get_clock_answers_the_runs_slice_and_interval(sc) -> None:
    app = create_app(settings(start_s=600.0), store=MemoryFleetStore(), scenario=sc)
    with sync_client(app) as api:
        clock = api.get("/clock").json()
    assert clock == {
        "now_s": 600.0,
        "mode": "replay",
        "batch_no": None,
        "last_batch_s": None,
        "start_s": 600.0,
        "end_s": END_S,
        "repositioning_interval_s": INTERVAL_S,
    }


# -- the worker ----------------------------------------------------------------------------------


def test_a_worker_of_another_slice_is_refused_whoever_starts_first(sc) -> None:
    theirs = worker_run_settings(worker_args("--seed", "7"), 21600.0, END_S)
    mine = worker_run_settings(
        worker_args("--seed", "7", "--repositioning-interval-s", "300"), 0.0, END_S
    )
    dispatchers = ("batch_interval_s", "assignment", "reassign_unpicked")
    assert mine == {
        **{k: v for k, v in DISPATCHER_RUN.items() if k not in dispatchers},
        **WORKER,
    }
    store = MemoryFleetStore()
    create_app(settings(repositioning=True), store=store, scenario=sc)  # the dispatcher first
    stored = claim_or_refuse(store, mine, who="this worker")
    assert stored == {**DISPATCHER_RUN, **WORKER, "incarnation": stored["incarnation"]}
    with pytest.raises(RunMismatch, match=r"^start_s: this worker has 21600\.0, the run has 0\.0"):
        claim_or_refuse(store, theirs, who="this worker")
    store = MemoryFleetStore()
    claim_or_refuse(store, theirs, who="this worker")  # the worker first
    with pytest.raises(RunMismatch, match=r"start_s: this dispatcher has 0\.0, the run has 216"):
        create_app(settings(repositioning=True), store=store, scenario=sc)


def test_a_worker_for_a_dispatcher_without_repositioning_is_refused(sc) -> None:
    store = MemoryFleetStore()
    create_app(settings(), store=store, scenario=sc)  # --no-repositioning
    mine = worker_run_settings(
        worker_args("--seed", "7", "--repositioning-interval-s", "300", "--repositioning", "qt"),
        0.0,
        END_S,
    )
    with pytest.raises(RunMismatch, match="^repositioning: this worker has qt, the run has none"):
        claim_or_refuse(store, mine, who="this worker")


def test_a_worker_without_the_dispatchers_interval_is_refused(sc) -> None:
    store = MemoryFleetStore()
    create_app(settings(repositioning=True), store=store, scenario=sc)
    mine = worker_run_settings(worker_args("--seed", "7"), 0.0, END_S)  # 900 s by default
    with pytest.raises(
        RunMismatch,
        match=r"^repositioning_interval_s: this worker has 900\.0, the run has 300\.0 \(",
    ):
        claim_or_refuse(store, mine, who="this worker")


@pytest.mark.redis
def test_the_worker_command_refuses_another_run_in_one_line(
    redis_url: str, redis_client: redis.Redis, prefix: str, capsys
) -> None:
    run = prefix.removeprefix("ridepool:")
    assert Keys.for_run(run).prefix == prefix
    RedisFleetStore(redis_client, prefix=prefix).claim_run({"start_s": "21600.0", "seed": "0"})
    code = main(
        ["repositioner", "--scenario", "fleetpy-example", "--redis-url", redis_url,
         "--run", run, "--start", "0h", "--end", "2h", "--seed", "3"]
    )  # fmt: skip
    assert code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"ridepool: error: run {run!r}: start_s: this worker has 0.0, the run has 21600.0; "
        "seed: this worker has 3, the run has 0 (start the worker with the run's settings, or give "
        "another --run)"
    ]


# -- the replay ----------------------------------------------------------------------------------


def replay_against(sc, **kw: object) -> RunResult:
    app = create_app(settings(**kw), store=MemoryFleetStore(), scenario=sc)
    with DispatcherClient(
        "http://dispatcher.test", transport=SyncASGITransport(app), token=operator_token(app)
    ) as api:
        return run_replay(
            sc, api, fleet_size=3, start_s=0.0, end_s=END_S, seed=SEED,
            repositioning_interval_s=INTERVAL_S, progress=False,
        )  # fmt: skip


def test_a_replay_of_another_start_is_refused_not_taken_for_a_used_run(sc) -> None:
    with pytest.raises(ReplayError) as refused:
        replay_against(sc, start_s=600.0)
    assert str(refused.value) == (
        "start_s: this replay has 0.0, the dispatcher at http://dispatcher.test has 600.0: "
        "replay with the dispatcher's --start, --end and --repositioning-interval-s (or start "
        "the services with the replay's)"
    )


@pytest.mark.parametrize(
    ("given", "named"),
    [
        ({"end_s": 3600.0}, "end_s: this replay has 1800.0, the dispatcher at "),
        ({"repositioning_interval_s": 900.0}, "repositioning_interval_s: this replay has 300.0, "),
    ],
)
def test_a_replay_of_another_end_or_interval_is_refused(sc, given, named) -> None:
    with pytest.raises(ReplayError, match=f"^{named}"):
        replay_against(sc, **given)


def test_a_replay_of_the_dispatchers_settings_runs_as_the_embedded_run(sc) -> None:
    replayed = replay_against(sc).kpis
    embedded = run_embedded(
        sc, fleet_size=3, repositioner=None, forecast=None, assignment_config=AssignmentConfig(),
        start_s=0.0, end_s=END_S, seed=SEED, repositioning_interval_s=INTERVAL_S, progress=False,
    ).kpis  # fmt: skip
    assert replayed["requests"] > 0 and replayed["served"] > 0
    assert deterministic_kpis(replayed) == deterministic_kpis(embedded)


# -- the replay's labels against the services' run settings --------------------------------------


def labels(**kw: object) -> argparse.Namespace:
    given = {
        "run": None,
        "assignment": "v2rb",
        "lock_assigned": False,
        "repositioning": "react",
        "forecast": "perfect",
    }
    return argparse.Namespace(**{**given, **kw})


def test_a_replay_of_other_labels_is_refused_naming_each(sc) -> None:
    store = MemoryFleetStore()
    app = create_app(settings(repositioning=True), store=store, scenario=sc)
    worker = worker_args("--seed", "7", "--repositioning-interval-s", "300",
                         "--repositioning", "sampling", "--forecast", "myopic")  # fmt: skip
    claim_or_refuse(store, worker_run_settings(worker, 0.0, END_S), who="this worker")
    with DispatcherClient(
        "http://dispatcher.test", transport=SyncASGITransport(app), token=operator_token(app)
    ) as api:
        run = api.get_run()
        run["settings"].pop("incarnation")
        assert run == {
            "run": "settings-test",
            "settings": {**DISPATCHER_RUN, "repositioning": "sampling", "forecast": "myopic"},
        }
        with pytest.raises(ReplayError) as refused:
            check_run(api, labels(assignment="insertion"))
        assert str(refused.value) == (
            "assignment: this replay has insertion, run 'settings-test' has v2rb; "
            "repositioning: this replay has react, run 'settings-test' has sampling; "
            "forecast: this replay has none, run 'settings-test' has myopic: replay with the "
            "services' options (`ridepool runs show settings-test`), or start the services "
            "with the replay's"
        )
        with pytest.raises(ReplayError, match="^reassign_unpicked: this replay has false, run "):
            check_run(api, labels(lock_assigned=True, repositioning="sampling", forecast="myopic"))
        with pytest.raises(ReplayError, match="^--run other: the dispatcher at http://dispatcher"):
            check_run(api, labels(run="other", repositioning="sampling", forecast="myopic"))
        check_run(api, labels(repositioning="sampling", forecast="myopic"))  # the same: runs
        check_run(api, labels(run="settings-test", repositioning="sampling", forecast="myopic"))


def test_a_dispatcher_of_locked_assignments_claims_it(sc) -> None:
    """`--lock-assigned` (assigned, unpicked requests stay with their vehicle) is a run setting:
    the default is the paper's eq. 9."""
    args = build_parser().parse_args(["dispatcher", "--scenario", "fleetpy-example"])
    assert settings_from_args(args).assignment_config().reassign_unpicked is True
    locked = build_parser().parse_args(
        ["dispatcher", "--scenario", "fleetpy-example", "--lock-assigned"]
    )
    assert settings_from_args(locked).assignment_config().reassign_unpicked is False
    store = MemoryFleetStore()
    create_app(settings(lock_assigned=True), store=store, scenario=sc)
    assert store.claim_run({"start_s": "-1.0"})["reassign_unpicked"] == "false"
