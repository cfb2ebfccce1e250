"""The map's browser tests: the dispatcher on a real uvicorn in a thread, headless Chromium.

`ServedApp` serves an app on 127.0.0.1 (a free port) so that a real browser can reach it;
`map_scenario` is a tiny scenario placed on real coordinates (a line of nodes across Chicago,
three zones); `chromium` launches Debian's package through Playwright (`playwright install`
cannot download here). Every wait has a deadline.
"""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import uvicorn
from dispatch_harness import tiny_scenario
from playwright.sync_api import Browser, sync_playwright

from repositioner.base import RepositionOrder
from services.ids import NodeId
from services.scenario import Scenario

CHROMIUM = "/usr/bin/chromium"
START_TIMEOUT_S = 30.0
"""Bound on the server's start (a bound on a wait, not a timing assertion)."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServedApp:
    """`app` on uvicorn in a daemon thread; `stop()` ends it (open streams get 2 s)."""

    def __init__(self, app: Any) -> None:
        self.port = free_port()
        config = uvicorn.Config(
            app, host="127.0.0.1", port=self.port, log_level="warning",
            timeout_graceful_shutdown=2,
        )  # fmt: skip
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="uvicorn", daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> ServedApp:
        self.thread.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"uvicorn did not start on port {self.port}")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=15)


def map_scenario(n: int = 12, trips: int = 10, *, seed: int = 3) -> Scenario:
    """`tiny_scenario` of `n` nodes on a line across Chicago (lon -87.75 .. -87.60, a slight
    zigzag in lat), 3 zones, `trips` random requests in the first 4 minutes."""
    rng = np.random.default_rng(seed)
    pairs = []
    for _ in range(trips):
        o, d = rng.choice(n, size=2, replace=False)
        pairs.append((float(rng.integers(0, 240)), int(o), int(d)))
    sc = tiny_scenario(n, pairs, zones=3, name="map-line")
    i = np.arange(n, dtype=np.float64)
    lon = -87.75 + 0.15 * i / (n - 1)
    lat = 41.85 + 0.01 * (i % 2) + 0.002 * i
    return dataclasses.replace(sc, network=dataclasses.replace(sc.network, lon=lon, lat=lat))


def next_zone_orders(sc: Scenario):
    """A repositioner for `StandInWorker`: every idle vehicle to the next zone's centroid."""
    zoning = sc.zoning

    def algorithm(snapshot, forecast, context, rng) -> list[RepositionOrder]:
        plans = {p.id: p for p in snapshot.vehicles}
        orders = []
        for vid in snapshot.idle:
            z = int(zoning.zone_of_node[plans[vid].node])
            target = int(zoning.centroids[(z + 1) % zoning.zone_count])
            orders.append(RepositionOrder(vid, NodeId(target)))
        return orders

    return algorithm


@contextmanager
def chromium() -> Iterator[Browser]:
    """Headless Debian chromium under Playwright (root in a container: no sandbox)."""
    if not Path(CHROMIUM).exists():
        pytest.fail(f"the map's browser tests need {CHROMIUM}: apt-get install chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            yield browser
        finally:
            browser.close()
