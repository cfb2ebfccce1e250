"""The live fleet map in a real headless Chromium (Debian's package, driven by Playwright).

A small replay (the lockstep client of `dispatch_harness.play` over HTTP, a repositioner in
process) runs against the dispatcher on a real uvicorn and Redis; the page, opened before the
first batch, must then show what the API reports: one marker per vehicle in the colour of the
state `GET /vehicles` gives, the served count of `GET /metrics`, an arrow per zone pair the
repositioning orders moved vehicles between. Asserts read the page's DOM and its exported
`window.fleetMap` state, not pixels; screenshots go to the test's tmp_path.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from auth_helpers import bearer, operator_token
from dispatch_harness import HttpApi, StandInWorker, play
from map_harness import ServedApp, chromium, map_scenario, next_zone_orders
from playwright.sync_api import Browser, Page

from dispatcher.api.app import create_app
from dispatcher.api.settings import DispatcherSettings
from services.state.redis_store import RedisFleetStore

pytestmark = pytest.mark.redis

PALETTE = {
    "idle": "#2e7d32",
    "to_pickup": "#ef6c00",
    "occupied": "#1565c0",
    "repositioning": "#8e24aa",
}
"""The state colours the README documents."""
END_S = 600.0
FLEET = 6


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with chromium() as b:
        yield b


@pytest.fixture
def live(redis_client, prefix) -> Iterator[tuple[ServedApp, object, object]]:
    sc = map_scenario()
    store = RedisFleetStore(redis_client, prefix=prefix)
    worker = StandInWorker(store, sc, next_zone_orders(sc), seed=0, start_s=0.0, interval_s=900.0)
    settings = DispatcherSettings(end_s=END_S, repositioning=True)
    app = create_app(settings, store=store, scenario=sc, wait_for_ack=worker)
    served = ServedApp(app).start()
    try:
        yield served, app, sc
    finally:
        served.stop()


def open_map(browser: Browser, url: str, token: str) -> Page:
    page = browser.new_page(viewport={"width": 1000, "height": 700})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"{url}/map?access_token={token}")
    page.wait_for_function(
        "window.fleetMap && window.fleetMap.ready() && window.fleetMap.messages() > 0"
    )
    assert errors == []
    return page


def metric(text: str, name: str) -> float:
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    raise AssertionError(f"{name} not in /metrics")


def test_live_map_follows_a_replay(browser: Browser, live, tmp_path: Path) -> None:
    served, app, sc = live
    token = operator_token(app)
    page = open_map(browser, served.url, token)
    assert page.evaluate("fleetMap.baseFeatures()") == {
        "edges": sc.network.edge_count,
        "zones": 3,
    }
    with httpx.Client(base_url=served.url, headers=bearer(token), timeout=30) as http:
        play(
            sc, HttpApi(http, app.state.core), fleet=FLEET, seed=0, start_s=0.0, end_s=END_S,
            ticks=lambda k, t: k % 15 == 0,
        )  # fmt: skip
        last = int(END_S // 60)
        page.wait_for_function(f"fleetMap.clock() && fleetMap.clock().batch_no === {last}")
        page.wait_for_timeout(700)  # the markers' glide to their new positions
        page.screenshot(path=str(tmp_path / "live_map.png"))
        vehicles = http.get("/vehicles").json()
        metrics_text = http.get("/metrics").text

    # one message per batch (0 .. 10) and one for the tick's orders, after the snapshot
    assert page.evaluate("fleetMap.messages()") == 1 + (last + 1) + 1
    assert app.state.stream_hub.stats.events_dropped == 0

    # one marker per vehicle, in the colour of the state the API reports
    api_states = {v["vehicle_id"]: v["state"] for v in vehicles}
    markers = page.evaluate("fleetMap.vehicles()")
    assert sorted(m["vehicle_id"] for m in markers) == sorted(api_states) == list(range(FLEET))
    for m in markers:
        assert m["state"] == api_states[m["vehicle_id"]]
        assert m["color"] == PALETTE[api_states[m["vehicle_id"]]]
    assert len(set(api_states.values())) >= 2, "the replay should leave vehicles in >1 state"
    counts = {s: list(api_states.values()).count(s) for s in PALETTE}
    assert page.evaluate("fleetMap.counts()") == counts
    panel = page.evaluate("fleetMap.panel()")
    assert panel["counts"] == counts

    # the panel's served count is GET /metrics'
    delivered = metric(metrics_text, 'ridepool_dispatcher_requests_total{status="delivered"}')
    created = metric(metrics_text, 'ridepool_dispatcher_requests_total{status="pending"}')
    assert delivered > 0
    assert panel["served"] == delivered
    assert panel["requests"] == created
    assert panel["clock"] == "00:10:00"

    # the tick's repositioning orders: one arrow per zone pair, as many vehicles as applied
    applied = metric(metrics_text, "ridepool_dispatcher_orders_applied_total")
    arrows = page.evaluate("fleetMap.arrows()")
    assert applied > 0 and arrows
    assert sum(a["count"] for a in arrows) == applied
    for a in arrows:
        assert a["to_zone"] == (a["from_zone"] + 1) % 3  # next_zone_orders' rule
        assert a["from"] is not None and a["to"] is not None

    # a client that connects late gets the current state first
    late = open_map(browser, served.url, token)
    assert late.evaluate("fleetMap.counts()") == counts
    assert late.evaluate("fleetMap.panel().served") == delivered
    assert len(late.evaluate("fleetMap.arrows()")) == len(arrows)
    late.screenshot(path=str(tmp_path / "late_client.png"))
