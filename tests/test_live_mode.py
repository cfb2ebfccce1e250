"""Live mode against real uvicorn and a real Redis: the fleet nobody reports on, a failed batch
isolated, `POST /clock` waiting for the worker without freezing the rest, and a rider app plus a
driver app (coordinates and role tokens only; the repositioner's orders applied on the live clock).

Every wait is bounded (`wait_until`); traffic stays on 127.0.0.1 and is bounded in count."""

from __future__ import annotations

import logging
import random
import threading
from collections.abc import Iterator

import httpx
import pytest
import redis
from auth_helpers import token_for
from conftest import delete_prefix
from dispatch_calls import ok
from dispatch_harness import tiny_scenario
from live_server import client, serving, wait_until

from dispatcher.api.app import create_app
from dispatcher.api.settings import DispatcherSettings
from dispatcher.batch import assign_batch
from repositioner.base import RepositionOrder
from repositioner.worker import RepositionerWorker
from services.ids import NodeId, VehicleId
from services.state.redis_store import RedisFleetStore

pytestmark = pytest.mark.redis

T0 = 7 * 3600.0


@pytest.fixture(scope="module")
def chicago():
    from services.scenario_build import ScenarioConfig, build_scenario

    return build_scenario(ScenarioConfig(name="chicago", seed=0))


@pytest.fixture
def store(redis_client: redis.Redis, prefix: str) -> RedisFleetStore:
    return RedisFleetStore(redis_client, prefix=prefix)


def metric(api: httpx.Client, name: str) -> float:
    for line in api.get("/metrics").text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    raise AssertionError(f"{name} not in /metrics")


# -- 300 vehicles, nobody reports -------------------------------------------------------------


def clock_and_batches(api: httpx.Client) -> tuple[dict, float]:
    """The clock and the batch counter read between two batches (the clock goes on meanwhile:
    a read that straddles a commit is read again)."""
    for _ in range(50):
        before = metric(api, "ridepool_dispatcher_batches_total")
        clock = ok(api.get("/clock"))
        after = metric(api, "ridepool_dispatcher_batches_total")
        if before == after and ok(api.get("/clock"))["batch_no"] == clock["batch_no"]:
            return clock, after
    raise AssertionError("the batch counter never held still for four reads")


def test_a_fleet_nobody_reports_on_keeps_every_batch_running(chicago, store) -> None:
    settings = DispatcherSettings(
        scenario="chicago", start_s=T0, end_s=T0 + 3600, clock="live", speed=60.0,
        repositioning=False,
    )  # fmt: skip
    rng = random.Random(7)
    access = [int(chicago.network.external_ids[i]) for i in chicago.network.access_nodes]
    with serving(create_app(settings, store=store, scenario=chicago)) as url, client(url) as api:
        fleet = [{"vehicle_id": i, "node": rng.choice(access)} for i in range(300)]
        answers = ok(api.post("/vehicles/bulk", json={"vehicles": fleet}))["results"]
        assert [a["status_code"] for a in answers] == [201] * 300
        posted: list[int] = []
        # requests keep coming (a few per wall second) for the first 10 minutes of the clock
        while ok(api.get("/clock"))["now_s"] < T0 + 600:
            o, d = rng.sample(access, 2)
            posted.append(
                ok(api.post("/requests", json={"origin": o, "destination": d}), 201)["id"]
            )
            threading.Event().wait(0.2)
        assert len(posted) >= 20
        wait_until("the batch at 13 min", lambda: ok(api.get("/clock"))["last_batch_s"] >= T0 + 780)
        records = [ok(api.get(f"/requests/{rid}")) for rid in posted]
        health = ok(api.get("/healthz"))
        failures = metric(api, "ridepool_batch_failures_total")
        clock, batches = clock_and_batches(api)
    last_s = clock["last_batch_s"]
    assert failures == 0 and health["status"] == "ok", health
    assert batches == clock["batch_no"] + 1  # every batch of the clock committed, none failed
    late = [r for r in records if r["time_s"] <= last_s and r["status"] == "pending"]
    assert late == []  # no request stays pending past its batch
    expired = [r for r in records if r["latest_pickup_s"] < last_s]
    assert expired and all(r["status"] in ("no_show", "rejected") for r in expired)
    no_show = [r for r in expired if r["status"] == "no_show"]
    assert no_show  # assigned, never confirmed: expired at the first batch after the deadline
    for r in no_show:
        (at_s,) = [h["time_s"] for h in r["history"] if h["status"] == "no_show"]
        assert r["latest_pickup_s"] < at_s <= r["latest_pickup_s"] + 60.0


# -- a failed batch is isolated ---------------------------------------------------------------


class FailOnce:
    """The `assign` seam: the first batch with a new request raises, the others assign."""

    def __init__(self) -> None:
        self.failed_at: float | None = None

    def __call__(self, inp, **kw):
        if self.failed_at is None and inp.new_requests:
            self.failed_at = inp.now_s
            raise RuntimeError("injected fault")
        return assign_batch(inp, **kw)


def test_a_failed_batch_degrades_health_and_the_next_batch_runs(store, caplog) -> None:
    sc = tiny_scenario(6, [])
    seam = FailOnce()
    settings = DispatcherSettings(end_s=3600.0, clock="live", speed=30.0, repositioning=False)
    app = create_app(settings, store=store, scenario=sc, assign=seam)
    caplog.set_level(logging.ERROR)
    with serving(app) as url, client(url) as api:
        ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        rid = ok(api.post("/requests", json={"origin": 101, "destination": 104}), 201)["id"]
        health = wait_until(
            "degraded", lambda: (h := ok(api.get("/healthz")))["status"] == "degraded" and h
        )
        record = wait_until(
            "the next batch",
            lambda: (r := ok(api.get(f"/requests/{rid}")))["status"] != "pending" and r,
        )
        failures = metric(api, "ridepool_batch_failures_total")
    assert seam.failed_at is not None
    assert f"at {seam.failed_at} s failed: RuntimeError: injected fault" in health["reason"]
    assert failures == 1
    assert record["status"] == "assigned"
    assert [h["time_s"] for h in record["history"] if h["status"] == "assigned"] == [
        seam.failed_at + 60.0
    ]
    logged = [r for r in caplog.records if "injected fault" in r.getMessage()]
    assert len(logged) == 1  # once, with the cause; not once per retry


# -- POST /clock waits for the worker; nothing else does --------------------------------------


def test_post_clock_waiting_for_the_worker_holds_nothing_else(store) -> None:
    sc = tiny_scenario(6, [])
    entered, release = threading.Event(), threading.Event()

    def wait_for_ack(tick: int, timeout_s: float) -> bool:
        entered.set()
        return release.wait(60.0)  # held until the test has made its calls

    settings = DispatcherSettings(end_s=3600.0, repositioning=True, ack_timeout_s=1.0)
    app = create_app(settings, store=store, scenario=sc, wait_for_ack=wait_for_ack)
    answers: list[httpx.Response] = []
    with serving(app) as url, client(url) as api:
        ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        trip = {"origin": 101, "destination": 104, "time_s": 0.0, "client_request_id": "a"}
        here = {"kind": "position", "node": 101, "time_s": 10.0}
        ok(api.post("/requests", json=trip), 201)
        held = threading.Thread(
            target=lambda: answers.append(api.post("/clock", json={"now_s": 0}))
        )
        held.start()
        try:
            assert entered.wait(60.0), "POST /clock never reached its wait"
            quick = httpx.Timeout(10.0)  # a bound: a call held for the wait fails here
            read = ok(api.get("/requests/0", timeout=quick))
            new = ok(
                api.post("/requests", json={**trip, "client_request_id": "b"}, timeout=quick), 201
            )
            moved = ok(api.post("/vehicles/0/events", json={"events": [here]}, timeout=quick))
            cancelled = ok(api.delete("/requests/0", timeout=quick))
            clock = ok(api.get("/clock", timeout=quick))
            again = api.post("/clock", json={"now_s": 60.0}, timeout=quick)
            assert held.is_alive() and not answers  # still waiting meanwhile
            assert moved["node"] == 101
        finally:
            release.set()
            held.join(timeout=60.0)
        after = ok(api.get(f"/requests/{new['id']}"))
    assert read["status"] == "assigned" and cancelled["status"] == "cancelled"
    assert cancelled["schedule"] == []  # its stops left the vehicle at once
    assert new["status"] == "pending" and clock["batch_no"] == 0
    assert again.status_code == 503 and again.headers["Retry-After"] == "1"
    assert [a.status_code for a in answers] == [200]
    assert after["status"] == "pending"  # taken by the next batch, not by the waiting one


# -- a rider app and a driver app, and the worker's orders, on the live clock -----------------


def test_a_live_run_that_ends_starts_its_keys_expiring(store) -> None:
    """After the last live batch the app's `on_finished` runs once (the Redis store: the run's
    keys get their time to live), as after replay mode's last `POST /clock`."""
    sc = tiny_scenario(6, [], zones=2)
    app = create_app(
        DispatcherSettings(end_s=180.0, clock="live", speed=600.0, repositioning=False),
        store=store,
        scenario=sc,
    )
    calls: list[int | None] = []
    app.state.on_finished = lambda: calls.append(app.state.core.lockstep.last_batch)
    with serving(app) as url, client(url) as api:
        wait_until("the live run's end", lambda: calls)
        assert ok(api.get("/clock"))["batch_no"] == 3
        answers = api.get("/clock/answers")  # replay mode's: a live dispatcher stores none
        assert answers.status_code == 409 and "live mode" in answers.json()["detail"]
    assert calls == [3] and app.state.on_finished is None


def test_a_lost_run_is_a_store_failure_not_a_batch_failure_every_round(
    store, redis_client: redis.Redis, prefix: str, caplog
) -> None:
    """The run's keys deleted under a live dispatcher: `/healthz` says run_lost, the loop
    retries with back-off, logging it once, and no batch counts as failed."""
    sc = tiny_scenario(6, [])
    settings = DispatcherSettings(end_s=3600.0, clock="live", speed=60.0, repositioning=False)
    app = create_app(settings, store=store, scenario=sc)
    core = app.state.core
    rounds: list[float] = []
    run_live = core.run_live

    def counted() -> object:
        rounds.append(0.0)
        return run_live()

    core.run_live = counted
    caplog.set_level(logging.INFO)
    with serving(app) as url, client(url) as api:
        ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        wait_until("a batch", lambda: metric(api, "ridepool_dispatcher_batches_total") >= 1)
        delete_prefix(redis_client, prefix)
        lost = wait_until("run_lost", lambda: (h := api.get("/healthz")).status_code == 503 and h)
        seen, lost_at_s = len(rounds), core.now_s()
        wait_until(  # three more batches' times, and rounds in between them
            "three batch intervals", lambda: core.now_s() >= lost_at_s + 180.0
        )
        wait_until("three more rounds", lambda: len(rounds) >= seen + 3)
        failures = metric(api, "ridepool_batch_failures_total")
    assert lost.json()["error"] == "run_lost"
    assert failures == 0
    logged = [  # the loop's own lines (the API logs each 503 it answers)
        r.getMessage()
        for r in caplog.records
        if r.name != "dispatcher.api.errors"
        and "the store lost run" in r.getMessage() + str(r.exc_info and r.exc_info[1])
    ]
    assert len(logged) == 1, logged


class SendVehicle2:
    """A repositioning algorithm for the test: vehicle 2, when idle, goes to node 5."""

    def __init__(self) -> None:
        self.ticks: list[float] = []

    def __call__(self, snapshot, forecast, context, rng):
        self.ticks.append(snapshot.now_s)
        return [RepositionOrder(VehicleId(2), NodeId(5))] if VehicleId(2) in snapshot.idle else []


@pytest.fixture
def worker_thread(store) -> Iterator[tuple[RepositionerWorker, threading.Event]]:
    stop = threading.Event()
    holder: list[threading.Thread] = []
    yield holder, stop  # type: ignore[misc]
    stop.set()
    for t in holder:
        t.join(timeout=30)


def test_a_rider_app_and_a_driver_app_on_the_live_clock(store, worker_thread) -> None:
    """Apps that know only coordinates and their own tokens: the operator registers vehicles
    by lat/lon, a rider posts by lat/lon and long-polls its ride, the driver reads its schedule
    and reports by lat/lon; the roles hold (401/403) and the worker's orders reach the fleet."""
    sc = tiny_scenario(6, [], zones=2)
    settings = DispatcherSettings(
        end_s=3600.0, clock="live", speed=30.0, repositioning_interval_s=120.0
    )
    algorithm = SendVehicle2()
    worker = RepositionerWorker(
        store, sc, algorithm=algorithm, forecast=None, seed=0, start_s=0.0, end_s=3600.0,
        interval_s=120.0, live=True,
    )  # fmt: skip
    holder, stop = worker_thread
    app = create_app(settings, store=store, scenario=sc)
    rider, other_rider = token_for(app, "rider"), token_for(app, "rider")
    with serving(app) as url, client(url) as operator:
        # where the nodes are, as an app learns it: the GeoJSON of the network
        nodes = ok(operator.get("/network/nodes"))["features"]
        where = {f["properties"]["id"]: f["geometry"]["coordinates"] for f in nodes}

        def point(node: int, north_m: float = 0.0) -> dict[str, float]:
            lon, lat = where[node]
            return {"lat": lat + north_m / 111_195.0, "lon": lon}

        for vid, node in ((0, 100), (1, 105), (2, 100)):
            car = ok(
                operator.post("/vehicles", json={"vehicle_id": vid, "node": point(node, 40)}), 201
            )
            assert (car["node"], [car["lon"], car["lat"]]) == (node, where[node])
        holder.append(threading.Thread(target=worker.run_forever, kwargs={"stop": stop}))
        holder[0].start()

        with client(url, rider) as app_rider, client(url, other_rider) as app_other:
            # rider: post by lat/lon, long-poll until assigned, read the vehicle and the ETA
            body = {"origin": point(101, 60), "destination": point(104, -60)}
            posted = ok(app_rider.post("/requests", json=body), 201)
            assert (posted["origin"], posted["destination"]) == (101, 104)
            assert [posted["origin_lon"], posted["origin_lat"]] == where[101]
            rid = posted["id"]
            ride = ok(app_rider.get(f"/requests/{rid}", params={"wait_s": 30}))  # one long-poll
            assert ride["status"] == "assigned" and ride["vehicle_id"] in (0, 1, 2)
            assert ride["pickup_eta_s"] >= ride["time_s"]
            assert app_other.get(f"/requests/{rid}").status_code == 403  # another rider's
            assert app_rider.post("/clock", json={"now_s": 0.0}).status_code == 403
            vid = ride["vehicle_id"]

            # driver: its own schedule with coordinates, then the ride's events by lat/lon
            with client(url, token_for(app, "vehicle", vehicle_id=vid)) as driver:
                car = ok(driver.get(f"/vehicles/{vid}"))
                stops = [(s["kind"], s["node"], [s["lon"], s["lat"]]) for s in car["schedule"]]
                assert stops == [("pickup", 101, where[101]), ("dropoff", 104, where[104])]
                assert driver.get(f"/vehicles/{(vid + 1) % 3}").status_code == 403
                assert driver.get("/vehicles").status_code == 403
                now = ok(driver.get("/clock"))["now_s"]
                events = [
                    {"kind": "position", "node": point(101, 25), "time_s": now},
                    {"kind": "picked_up", "request_id": rid, "time_s": now,
                     "departure_s": now + 30},
                ]  # fmt: skip
                ok(driver.post(f"/vehicles/{vid}/events", json={"events": events}))
                assert ok(app_rider.get(f"/requests/{rid}"))["status"] == "picked_up"
                drop = [{"kind": "dropped_off", "request_id": rid, "time_s": now + 330}]
                ok(driver.post(f"/vehicles/{vid}/events", json={"events": drop}))
                assert ok(app_rider.get(f"/requests/{rid}"))["status"] == "delivered"

            # a rider who cancels: the stops leave the schedule
            body = {"origin": point(102), "destination": point(103)}
            other = ok(app_rider.post("/requests", json=body), 201)["id"]
            assert app_other.delete(f"/requests/{other}").status_code == 403
            gone = ok(app_rider.delete(f"/requests/{other}"))
            assert gone["status"] == "cancelled"
            bad = app_rider.get(f"/requests/{rid}", params={"wait_s": 31})
        for v in ok(operator.get("/vehicles")):
            assert other not in [s["request_id"] for s in v["schedule"]]
        assert httpx.get(f"{url}/vehicles", timeout=30).status_code == 401  # no token

        # the worker follows the live clock; its order reaches vehicle 2 while it is idle
        sent = wait_until(
            "vehicle 2 repositioning",
            lambda: (v := ok(operator.get("/vehicles/2")))["repositioning"] is not None and v,
        )
    leg = sent["repositioning"]
    assert (leg["target_node"], [leg["target_lon"], leg["target_lat"]]) == (105, where[105])
    assert algorithm.ticks and all(t % 120.0 == 0 for t in algorithm.ticks)
    assert bad.status_code == 422
