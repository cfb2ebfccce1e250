"""The replay client and the repositioner worker against the real dispatcher app, in-process.

The app runs over ASGI (no server, no Redis: the memory store); the worker is the real
`RepositionerWorker`, run by the dispatcher's `wait_for_ack` seam. On a tiny scenario whose
external node ids differ from the dense ones, the replay must give the embedded run's events.
"""

from __future__ import annotations

import httpx
import pytest
from asgi_sync import SyncASGITransport
from auth_helpers import operator_token
from dispatch_harness import random_trips, tiny_scenario

from dispatcher.api.app import create_app
from dispatcher.api.settings import DispatcherSettings
from dispatcher.types import AssignmentConfig
from repositioner.simple import React
from repositioner.worker import RepositionerWorker
from services.state.memory import MemoryFleetStore
from services.state.records import RequestStatus
from simulator_client.replay.client import is_news, run_replay
from simulator_client.replay.http_client import (
    DispatcherClient,
    DispatcherRejected,
    DispatcherUnreachable,
    ReplayError,
)
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import deterministic_kpis

END_S, INTERVAL_S, FLEET, SEED = 1800.0, 300.0, 3, 7
META = {"repositioning", "repositioning_params", "forecast", "assignment_step_s"}


@pytest.fixture(scope="module")
def sc():
    return tiny_scenario(12, random_trips(30, 12, seed=11, until_s=END_S), zones=3)


def services(sc, store: MemoryFleetStore) -> tuple[DispatcherClient, RepositionerWorker]:
    worker = RepositionerWorker(
        store, sc, algorithm=React(), forecast=None, seed=SEED, start_s=0.0, end_s=END_S,
        interval_s=INTERVAL_S,
    )  # fmt: skip

    def wait_for_ack(tick: int, timeout_s: float) -> bool:
        for _ in range(3):  # bounded: one due tick takes one call
            worker.run_once()
            acked = store.acked_tick("repositioner")
            if acked is not None and acked >= tick:
                return True
        return False

    settings = DispatcherSettings(
        start_s=0.0, end_s=END_S, repositioning_interval_s=INTERVAL_S, run="replay-test"
    )
    app = create_app(settings, store=store, scenario=sc, wait_for_ack=wait_for_ack)
    return DispatcherClient(
        "http://dispatcher.test", transport=SyncASGITransport(app), token=operator_token(app)
    ), worker


@pytest.mark.parametrize("overlap", [True, False])
def test_replay_with_the_worker_equals_the_embedded_run(sc, overlap):
    expected = run_embedded(
        sc, fleet_size=FLEET, repositioner=React(), forecast=None,
        assignment_config=AssignmentConfig(), start_s=0.0, end_s=END_S, seed=SEED,
        repositioning_interval_s=INTERVAL_S, progress=False,
    )  # fmt: skip
    store = MemoryFleetStore()
    api, worker = services(sc, store)
    with api:
        got = run_replay(
            sc, api, fleet_size=FLEET, start_s=0.0, end_s=END_S, seed=SEED,
            repositioning_interval_s=INTERVAL_S, progress=False, overlap=overlap,
        )  # fmt: skip
    assert got.events == expected.events
    assert any(e.kind == "repositioning_started" for e in got.events)  # the worker did send
    mine = {k: v for k, v in deterministic_kpis(got.kpis).items() if k not in META}
    assert mine == {k: v for k, v in deterministic_kpis(expected.kpis).items() if k not in META}
    assert store.acked_tick("repositioner") == worker.ticks - 1 == 5
    assert got.kpis["repositioning_step_s"]["count"] == 6  # the dispatcher's wait per tick
    # the last report leaves the store as the world ended: no request still on its way
    assert len(store.requests(RequestStatus.DELIVERED)) == got.kpis["served"]
    assert not store.requests(RequestStatus.ASSIGNED) and not store.requests(
        RequestStatus.PICKED_UP
    )
    assert all(v.is_idle and not v.plan.onboard for v in store.vehicles())


def test_a_second_replay_into_the_same_run_is_refused(sc):
    store = MemoryFleetStore()
    api, _ = services(sc, store)
    with api:
        same = {"start_s": 0.0, "end_s": END_S, "repositioning_interval_s": INTERVAL_S}
        run_replay(sc, api, fleet_size=FLEET, seed=SEED, progress=False, **same)
        with pytest.raises(ReplayError, match="has already run batches .* another --run"):
            run_replay(sc, api, fleet_size=FLEET, seed=SEED, **same)


def test_an_unreachable_dispatcher_is_named_with_its_url():
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("Connection refused", request=request)

    with DispatcherClient("http://10.0.0.1:8000", transport=httpx.MockTransport(refuse)) as api:
        with pytest.raises(DispatcherUnreachable, match=r"GET http://10.0.0.1:8000/healthz: "
                           r"cannot reach the dispatcher \(Connection refused\)"):  # fmt: skip
            api.health()


def test_a_4xx_answer_names_the_field_and_the_value():
    detail = [{"loc": ["body", "time_s"], "msg": "before the clock", "input": 3.0}]

    def reject(request: httpx.Request) -> httpx.Response:
        return httpx.Response(422, json={"detail": detail})

    with DispatcherClient("http://d", transport=httpx.MockTransport(reject)) as api:
        with pytest.raises(DispatcherRejected) as info:
            api.add_request(client_request_id="7", origin=1, destination=2, time_s=3.0)
    assert str(info.value) == (
        "POST http://d/requests answered 422: body.time_s: before the clock (input 3.0)"
    )
    assert info.value.status_code == 422 and info.value.detail == detail


class CountingClient(DispatcherClient):
    """Counts the position reports the replay sends."""

    positions = 0

    def advance_clock(self, now_s, *, vehicles=None, requests=None):  # type: ignore[no-untyped-def]
        self.positions += sum(e["kind"] == "position" for v in vehicles or () for e in v["events"])
        return super().advance_clock(now_s, vehicles=vehicles, requests=requests)


def _planned(record: list, assign):  # type: ignore[no-untyped-def]
    """An assign seam that records what each batch planned on (without request ids: the
    dispatcher's differ from the scenario's)."""

    def recording(inp, **kw):  # type: ignore[no-untyped-def]
        record.append(
            (inp.now_s, [
                (p.id, p.node, p.time_s, len(p.onboard), sorted(p.ride_deadline_s.values()),
                 [(s.node, s.kind) for s in p.schedule])
                for p in sorted(inp.vehicles, key=lambda p: p.id)
            ])
        )  # fmt: skip
        return assign(inp, **kw)

    return recording


def test_each_batch_plans_on_the_worlds_view_though_resting_vehicles_are_not_reported():
    from dispatcher.batch import assign_batch

    sc = tiny_scenario(20, random_trips(200, 20, seed=5, until_s=END_S), zones=3)
    fleet = 8
    embedded: list = []
    run_embedded(
        sc, fleet_size=fleet, repositioner=React(), forecast=None,
        assignment_config=AssignmentConfig(), start_s=0.0, end_s=END_S, seed=SEED,
        repositioning_interval_s=INTERVAL_S, progress=False,
        assign=_planned(embedded, assign_batch),
    )  # fmt: skip
    replayed: list = []
    store = MemoryFleetStore()
    worker = RepositionerWorker(
        store, sc, algorithm=React(), forecast=None, seed=SEED, start_s=0.0, end_s=END_S,
        interval_s=INTERVAL_S,
    )  # fmt: skip

    def wait_for_ack(tick: int, timeout_s: float) -> bool:
        worker.run_once()
        acked = store.acked_tick("repositioner")
        return acked is not None and acked >= tick

    settings = DispatcherSettings(
        start_s=0.0, end_s=END_S, repositioning_interval_s=INTERVAL_S, run="plans-test"
    )
    app = create_app(
        settings, store=store, scenario=sc, wait_for_ack=wait_for_ack,
        assign=_planned(replayed, assign_batch),
    )  # fmt: skip
    with CountingClient(
        "http://dispatcher.test", transport=SyncASGITransport(app), token=operator_token(app)
    ) as api:
        run_replay(
            sc, api, fleet_size=fleet, start_s=0.0, end_s=END_S, seed=SEED,
            repositioning_interval_s=INTERVAL_S, progress=False,
        )  # fmt: skip
    assert replayed == embedded and len(embedded) == END_S / 60 + 1  # every batch
    # a vehicle at rest is not reported again (it is planned as free at t), so fewer positions
    # than one per vehicle and batch went out
    assert 0 < api.positions < 0.8 * fleet * len(embedded)


@pytest.mark.parametrize(
    ("last", "now", "expected", "why"),
    [
        ((4, 100.0), (4, 100.0), False, "heard exactly that"),
        ((4, 100.0), (4, 160.0), False, "resting at node 4 since 100 s: planned as free at t"),
        ((4, 160.0), (4, 160.0), False, "arrived at the batch time"),
        ((4, 100.0), (5, 160.0), True, "another node"),
        ((4, 100.0), (4, 190.0), True, "boarding at node 4 until 190 s: not free at t"),
        ((4, 190.0), (4, 160.0), True, "was busy until 190 s, now free at t: earlier than heard"),
        ((4, 200.0), (4, 230.0), True, "a later boarding end at the same node"),
    ],
)
def test_a_position_is_news_unless_the_dispatcher_plans_it_the_same(last, now, expected, why):
    node, time_s = now
    assert is_news(last, node, time_s, 160.0) is expected, why


class _ClientKilled(Exception):
    """Stands for a kill -9 of the replay client (nothing after it runs)."""


class _DiesAfter(httpx.BaseTransport):
    """Forwards calls; the `n`-th call of `path` reaches the dispatcher, then the client dies
    (the answer is lost with it)."""

    def __init__(self, inner: httpx.BaseTransport, path: str, n: int) -> None:
        self.inner, self.path, self.n = inner, path, n

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        response = self.inner.handle_request(request)
        if request.method == "POST" and request.url.path == self.path:
            self.n -= 1
            if self.n == 0:
                raise _ClientKilled
        return response


def _uninterrupted(sc):
    store = MemoryFleetStore()
    api, _ = services(sc, store)
    with api:
        return run_replay(
            sc, api, fleet_size=FLEET, start_s=0.0, end_s=END_S, seed=SEED,
            repositioning_interval_s=INTERVAL_S, progress=False,
        )  # fmt: skip


@pytest.mark.parametrize(
    ("path", "n"),
    [("/clock", 1), ("/clock", 4), ("/clock", 6), ("/clock", 31), ("/vehicles/events", 1)],
    ids=["first-batch", "batch-3", "at-tick-1", "last-batch", "final-report"],
)
def test_a_resumed_replay_equals_an_uninterrupted_one(sc, path, n):
    expected = _uninterrupted(sc)
    store = MemoryFleetStore()
    api, _ = services(sc, store)
    api._http._transport = _DiesAfter(api._http._transport, path, n)
    same = {"start_s": 0.0, "end_s": END_S, "repositioning_interval_s": INTERVAL_S}
    with api, pytest.raises(_ClientKilled):
        run_replay(sc, api, fleet_size=FLEET, seed=SEED, progress=False, **same)
    again, _ = services(sc, store)  # a restarted dispatcher and worker on the same store, too
    with again:
        got = run_replay(
            sc, again, fleet_size=FLEET, seed=SEED, progress=False, resume=True, **same
        )
    assert got.events == expected.events
    assert deterministic_kpis(got.kpis) == deterministic_kpis(expected.kpis)
    assert len(store.requests(RequestStatus.DELIVERED)) == got.kpis["served"]


def test_resume_refuses_another_fleet(sc):
    store = MemoryFleetStore()
    api, _ = services(sc, store)
    same = {"start_s": 0.0, "end_s": END_S, "repositioning_interval_s": INTERVAL_S}
    with api:
        run_replay(sc, api, fleet_size=FLEET, seed=SEED, progress=False, **same)
        with pytest.raises(ReplayError, match="holds 3 vehicles, not this replay's 4"):
            run_replay(sc, api, fleet_size=4, seed=SEED, progress=False, resume=True, **same)
