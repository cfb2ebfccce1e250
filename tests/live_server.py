"""A dispatcher app under a real uvicorn server in a thread, on 127.0.0.1 (the live tests)."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import uvicorn
from auth_helpers import bearer, operator_token

START_TIMEOUT_S = 60.0
"""Bound on the server's start (a bound, not a measure: a hung start fails the test)."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def serving(app: Any) -> Iterator[str]:
    """Serve `app` (its lifespan runs: live batches, the long-polls' pulse); yield its URL."""
    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + START_TIMEOUT_S
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the dispatcher's uvicorn did not start")
        time.sleep(0.02)
    url = f"http://127.0.0.1:{port}"
    _served[url] = app
    try:
        yield url
    finally:
        del _served[url]
        server.should_exit = True
        thread.join(timeout=30)


def wait_until(what: str, cond: Callable[[], Any], timeout_s: float = 120.0) -> Any:
    """Poll `cond` until it gives something true; fail after `timeout_s` (a bound on a hang)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.05)


_served: dict[str, Any] = {}
"""The app `serving` serves at each URL (for `client`'s token)."""


def client(url: str, token: str | None = None) -> httpx.Client:
    """A client of the served dispatcher with `token`, by default a new operator token."""
    token = operator_token(_served[url]) if token is None else token
    return httpx.Client(base_url=url, headers=bearer(token), timeout=httpx.Timeout(60.0))
