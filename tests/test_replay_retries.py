"""The replay client repeats the calls that are safe to repeat, over a scripted transport.

Each test scripts the dispatcher's answers (`Script`); the clock is fake and advanced by the
fake sleep, so no test waits.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest

from simulator_client.replay.http_client import (
    DispatcherClient,
    DispatcherFailed,
    DispatcherRejected,
    DispatcherUnreachable,
)

CLOCK_ANSWER = {"now_s": 60.0, "batches": [], "schedules": {}, "orders": []}
Step = Callable[[httpx.Request], httpx.Response]


def answer(status: int, body: Any = None) -> Step:
    return lambda request: httpx.Response(status, json=body if body is not None else {})


def refused(request: httpx.Request) -> httpx.Response:
    raise httpx.ConnectError("Connection refused", request=request)


def busy(request: httpx.Request) -> httpx.Response:
    return httpx.Response(503, json={"detail": "redis: connection reset"})


def ack_timeout(request: httpx.Request) -> httpx.Response:
    detail = "tick 1 at 900.0 s: ... POST /clock again to wait again"
    return httpx.Response(504, json={"detail": detail})


class Script:
    """The transport's answers in order (the last one repeats), the bodies it got, the sleeps."""

    def __init__(self, *steps: Step) -> None:
        self.steps = list(steps)
        self.bodies: list[Any] = []
        self.slept_s: list[float] = []
        self.said: list[str] = []
        self.now_s = 0.0

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.bodies.append(json.loads(request.content) if request.content else None)
        step = self.steps[min(len(self.bodies), len(self.steps)) - 1]
        return step(request)

    def sleep(self, seconds: float) -> None:
        self.slept_s.append(seconds)
        self.now_s += seconds

    def client(self, **kwargs: Any) -> DispatcherClient:
        return DispatcherClient(
            "http://d",
            transport=httpx.MockTransport(self),
            sleep=self.sleep,
            monotonic=lambda: self.now_s,
            say=self.said.append,
            **kwargs,
        )


def test_a_504_is_repeated_at_once_with_the_same_body():
    script = Script(ack_timeout, answer(200, CLOCK_ANSWER))
    with script.client() as api:
        got = api.advance_clock(60.0, vehicles=[{"vehicle_id": 1, "events": []}])
    assert got == CLOCK_ANSWER
    assert len(script.bodies) == 2 and script.bodies[0] == script.bodies[1]
    assert script.slept_s == []
    assert script.said == [
        "ridepool: POST http://d/clock answered 504: tick 1 at 900.0 s: ... POST /clock again "
        "to wait again; attempt 2 at once (retrying for up to 600 s)"
    ]


def test_503s_are_repeated_with_a_doubling_wait():
    script = Script(busy, busy, answer(200, CLOCK_ANSWER))
    with script.client() as api:
        assert api.advance_clock(60.0) == CLOCK_ANSWER
    assert script.slept_s == [0.5, 1.0]
    assert len(script.bodies) == 3
    assert [line.split("; ")[-1] for line in script.said] == [
        "attempt 2 in 0.5 s (retrying for up to 600 s)",
        "attempt 3 in 1.0 s (retrying for up to 600 s)",
    ]
    assert "POST http://d/clock answered 503: redis: connection reset" in script.said[0]


def test_the_wait_stops_doubling_at_10_s():
    script = Script(*[busy] * 7, answer(200, CLOCK_ANSWER))
    with script.client() as api:
        api.advance_clock(60.0)
    assert script.slept_s == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0]


def test_a_lost_connection_is_repeated():
    script = Script(refused, answer(200, CLOCK_ANSWER))
    with script.client() as api:
        assert api.advance_clock(60.0) == CLOCK_ANSWER
    assert script.slept_s == [0.5] and len(script.bodies) == 2
    assert "cannot reach the dispatcher (Connection refused)" in script.said[0]


def test_a_422_is_raised_at_once():
    script = Script(answer(422, {"detail": "now_s=30.0: before the clock"}))
    with script.client() as api:
        with pytest.raises(DispatcherRejected, match="answered 422: now_s=30.0: before the clock"):
            api.advance_clock(30.0)
    assert len(script.bodies) == 1 and script.slept_s == [] and script.said == []


def test_a_500_is_raised_at_once():
    script = Script(answer(500, {"detail": "bug"}))
    with script.client() as api:
        with pytest.raises(DispatcherFailed, match="answered 500: bug") as info:
            api.advance_clock(60.0)
    assert info.value.status_code == 500 and len(script.bodies) == 1


def test_past_the_limit_the_last_error_says_how_long_it_was_retried():
    script = Script(busy)
    with script.client(retry_for_s=3.0) as api:
        with pytest.raises(DispatcherFailed) as info:
            api.advance_clock(60.0)
    assert script.slept_s == [0.5, 1.0, 1.5]  # the last wait ends at the limit
    assert str(info.value) == (
        "POST http://d/clock answered 503: redis: connection reset (still failing after "
        "4 attempts over 3.0 s; retry_for_s=3)"
    )
    assert info.value.status_code == 503


def test_past_the_limit_an_unreachable_dispatcher_stays_unreachable():
    script = Script(refused)
    with script.client(retry_for_s=1.0) as api:
        with pytest.raises(DispatcherUnreachable, match=r"after 3 attempts over 1\.0 s"):
            api.post_events([])


def test_retry_for_s_0_repeats_nothing():
    script = Script(ack_timeout, answer(200, CLOCK_ANSWER))
    with script.client(retry_for_s=0) as api:
        with pytest.raises(DispatcherFailed, match=r"answered 504: .*again to wait again$"):
            api.advance_clock(60.0)
    assert len(script.bodies) == 1 and script.slept_s == [] and script.said == []


def test_a_negative_limit_is_refused():
    with pytest.raises(ValueError, match="retry_for_s=-1: must be >= 0"):
        DispatcherClient("http://d", retry_for_s=-1)


def test_the_bulk_calls_and_the_reports_are_repeated_on_503_and_lost_connections():
    request = {"client_request_id": "r1", "origin": 1, "destination": 2, "time_s": 0.0}
    results = {"results": [{"status_code": 201, "request": {"id": 1}, "detail": None}]}
    script = Script(busy, refused, answer(200, results))
    with script.client() as api:
        assert api.add_requests([request]) == [{"id": 1}]
    assert script.bodies == [{"requests": [request]}] * 3 and script.slept_s == [0.5, 1.0]

    script = Script(busy, answer(200, {"vehicles": []}))
    with script.client() as api:
        api.post_events([{"vehicle_id": 1, "events": []}])
    assert len(script.bodies) == 2 and script.slept_s == [0.5]


def test_a_504_of_another_call_is_raised_at_once():
    script = Script(answer(504, {"detail": "gateway timeout"}))
    with script.client() as api:
        with pytest.raises(DispatcherFailed, match="answered 504"):
            api.post_events([])
    assert len(script.bodies) == 1


def test_a_vehicle_conflict_after_a_repeat_is_named_as_possibly_ours():
    vehicle = {"vehicle_id": 1, "node": 1, "time_s": 0.0, "capacity_seats": 4}
    conflict = {"status_code": 409, "vehicle": None, "detail": "vehicle_id=1: already registered"}
    script = Script(refused, answer(200, {"results": [conflict]}))
    with script.client() as api:
        with pytest.raises(DispatcherRejected, match="made 2 times: an earlier attempt") as info:
            api.add_vehicles([vehicle])
    assert info.value.status_code == 409
