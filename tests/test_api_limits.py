"""Bad input closed off: bodies over the limit (413, unread), NaN and Infinity, ints beyond 64
bits, a clock past the run's end, vehicle times outside the day, seats outside 1-20: each a 4xx
naming the field, never a 5xx. Raw bodies (Python's json would write NaN for us otherwise)."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator

import httpx
import pytest
import uvicorn
from asgi_sync import sync_client
from auth_helpers import bearer, operator_token
from dispatch_calls import END_S, app_for, ok, refused
from dispatch_harness import tiny_scenario

from dispatcher.api.limits import BodyLimit
from services.state.memory import MemoryFleetStore

BIG = 2**63  # one past the largest int64
JSON = {"content-type": "application/json"}


@pytest.fixture
def api() -> Iterator[httpx.Client]:
    with sync_client(app_for(MemoryFleetStore(), tiny_scenario(6, []))) as client:
        ok(client.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        yield client


def raw(api: httpx.Client, method: str, path: str, body: str) -> httpx.Response:
    return api.request(method, path, content=body.encode(), headers=JSON)


def strict_json(response: httpx.Response) -> dict:
    """The answer, refusing NaN in it too: an error answer must itself be valid JSON."""

    def no_constant(name: str) -> None:
        raise AssertionError(f"the answer holds {name}: {response.text}")

    return json.loads(response.text, parse_constant=no_constant)


# -- bodies that are not JSON at all -------------------------------------------------------------


def test_a_body_that_is_not_utf8_is_400_naming_the_byte(api: httpx.Client) -> None:
    body = b'{"origin": "\xff\xfe", "destination": 104}'
    r = api.post("/requests", content=body, headers=JSON)
    assert r.status_code == 400
    assert strict_json(r) == {"detail": "body: not UTF-8 text (byte 0xff at position 12)"}
    assert ok(api.get("/vehicles/0"))["vehicle_id"] == 0  # nothing accepted is lost


def test_json_sent_as_another_content_type_is_422_naming_it(api: httpx.Client) -> None:
    body = json.dumps({"origin": 101, "destination": 104}).encode()
    r = api.post("/requests", content=body, headers={"content-type": "text/plain"})
    assert r.status_code == 422
    assert strict_json(r)["detail"] == (
        "body: Content-Type 'text/plain' is not JSON; send Content-Type: application/json"
    )


# -- NaN, Infinity -------------------------------------------------------------------------------

FINITE = ": Input should be a finite number"
INTEGER = ": Input should be a valid integer"
NON_FINITE = [
    ("POST", "/clock", '{"now_s": NaN}', "now_s=NaN" + FINITE),
    ("POST", "/clock", '{"now_s": Infinity}', "now_s=Infinity" + FINITE),
    ("POST", "/clock", '{"now_s": -Infinity}', "now_s=-Infinity" + FINITE),
    ("POST", "/clock", '{"now_s": 1e999}', "now_s=Infinity" + FINITE),
    ("POST", "/requests", '{"origin": 100, "destination": 101, "time_s": NaN}',
     "time_s=NaN" + FINITE),
    ("POST", "/requests", '{"origin": {"lat": NaN, "lon": 1.0}, "destination": 101}',
     "origin.lat=NaN" + FINITE),
    ("POST", "/requests", '{"origin": {"lat": 0.0, "lon": Infinity}, "destination": 101}',
     "origin.lon=Infinity" + FINITE),
    ("POST", "/requests", '{"origin": NaN, "destination": 101}', "origin=NaN" + INTEGER),
    ("POST", "/requests", '{"client_request_id": NaN, "origin": 100, "destination": 101}',
     "client_request_id=NaN: Input should be a valid string"),
    ("POST", "/requests/bulk", '{"requests": [{"origin": 100, "destination": 101, '
     '"time_s": -Infinity}]}', "requests[0].time_s=-Infinity" + FINITE),
    ("POST", "/vehicles", '{"vehicle_id": NaN, "node": 100}', "vehicle_id=NaN" + INTEGER),
    ("POST", "/vehicles", '{"vehicle_id": 1, "node": 100, "time_s": NaN}', "time_s=NaN" + FINITE),
    ("POST", "/vehicles", '{"vehicle_id": 1, "node": 100, "capacity_seats": Infinity}',
     "capacity_seats=Infinity" + INTEGER),
    ("POST", "/vehicles", '{"vehicle_id": 1, "node": 100, "extra": NaN}',
     "extra=NaN: Extra inputs are not permitted"),
    ("POST", "/vehicles/0/events", '{"events": [{"kind": "position", "node": 101, '
     '"time_s": NaN}]}', "events[0].time_s=NaN" + FINITE),
    ("POST", "/vehicles/events", '{"vehicles": [{"vehicle_id": 0, "events": [{"kind": '
     '"picked_up", "request_id": 0, "time_s": 1.0, "departure_s": Infinity}]}]}',
     "vehicles[0].events[0].departure_s=Infinity" + FINITE),
    ("POST", "/clock", '{"now_s": 60.0, "vehicles": [{"vehicle_id": 0, "events": [{"kind": '
     '"position", "node": {"lat": NaN, "lon": 0.0}, "time_s": 60.0}]}]}',
     "vehicles[0].events[0].node.lat=NaN" + FINITE),
]  # fmt: skip


@pytest.mark.parametrize(("method", "path", "body", "message"), NON_FINITE)
def test_nan_and_infinity_anywhere_are_refused(
    api: httpx.Client, method: str, path: str, body: str, message: str
) -> None:
    response = raw(api, method, path, body)
    assert response.status_code == 422, response.text
    assert message in strict_json(response)["detail"]
    assert ok(api.get("/clock"))["batch_no"] is None  # nothing ran
    assert ok(api.get("/vehicles/0"))["revision"] == 1  # nothing changed


# -- ints beyond 64 bits -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "path", "body", "field"),
    [
        ("GET", f"/requests/{BIG}", None, "request_id"),
        ("DELETE", f"/requests/{BIG}", None, "request_id"),
        ("GET", f"/requests/-{BIG * 4}", None, "request_id"),
        ("GET", f"/vehicles/{BIG}", None, "vehicle_id"),
        ("POST", f"/vehicles/{BIG}/events", '{"events": []}', "vehicle_id"),
        ("POST", "/vehicles", f'{{"vehicle_id": {BIG}, "node": 100}}', "vehicle_id"),
        ("POST", "/vehicles", f'{{"vehicle_id": 1, "node": {BIG}}}', "node"),
        ("POST", "/vehicles", f'{{"vehicle_id": 1, "node": 100, "capacity_seats": {BIG}}}',
         "capacity_seats"),
        ("POST", "/requests", f'{{"origin": {BIG * BIG}, "destination": 100}}', "origin"),
        ("POST", "/requests", f'{{"origin": 100, "destination": -{BIG + 1}}}', "destination"),
        ("POST", "/requests", f'{{"origin": 100, "destination": 101, "time_s": {10**400}}}',
         "time_s"),
        ("POST", "/clock", f'{{"now_s": {10**400}}}', "now_s"),
        ("POST", "/vehicles/events", f'{{"vehicles": [{{"vehicle_id": {BIG}, "events": []}}]}}',
         "vehicles[0].vehicle_id"),
        ("POST", "/vehicles/0/events", f'{{"events": [{{"kind": "dropped_off", "request_id": '
         f'{BIG}, "time_s": 1.0}}]}}', "events[0].request_id"),
    ],
)  # fmt: skip
def test_ints_beyond_64_bits_are_422(
    api: httpx.Client, method: str, path: str, body: str | None, field: str
) -> None:
    response = api.request(method, path, content=body, headers=JSON if body else None)
    assert response.status_code == 422, response.text
    assert strict_json(response)["detail"].startswith(f"{field}=")


# -- ranges --------------------------------------------------------------------------------------


def test_a_clock_past_the_runs_end_is_refused(api: httpx.Client) -> None:
    detail = refused(api.post("/clock", json={"now_s": END_S + 60.0}), 422)
    assert detail == (
        f"now_s={END_S + 60.0!r}: after the run's last batch at {END_S!r} s (slice [0.0, "
        f"{END_S!r}))"
    )
    assert ok(api.get("/clock"))["batch_no"] is None
    assert ok(api.post("/clock", json={"now_s": END_S}))["batches"][-1]["now_s"] == END_S


@pytest.mark.parametrize(
    ("vehicle", "message"),
    [
        ({"time_s": -1.0}, "time_s=-1.0: Input should be greater than or equal to 0"),
        ({"time_s": 86400.5}, "time_s=86400.5: Input should be less than or equal to 86400"),
        ({"capacity_seats": 0}, "capacity_seats=0: Input should be greater than or equal to 1"),
        ({"capacity_seats": 21}, "capacity_seats=21: Input should be less than or equal to 20"),
        ({"capacity_seats": 2.0}, "capacity_seats=2.0: Input should be a valid integer"),
    ],
)
def test_vehicle_times_and_seats_out_of_range(
    api: httpx.Client, vehicle: dict, message: str
) -> None:
    body = {"vehicle_id": 1, "node": 100, **vehicle}
    assert message in refused(api.post("/vehicles", json=body), 422)
    bulk = ok(api.post("/vehicles/bulk", json={"vehicles": [{"vehicle_id": 2, "node": 100}]}))
    assert bulk["results"][0]["status_code"] == 201
    results = api.post("/vehicles/bulk", json={"vehicles": [body]})
    assert message.replace("time_s", "vehicles[0].time_s").replace(
        "capacity_seats", "vehicles[0].capacity_seats"
    ) in refused(results, 422)


def test_vehicle_limits_that_are_fine(api: httpx.Client) -> None:
    for i, extra in enumerate(
        [{"time_s": 0.0, "capacity_seats": 1}, {"time_s": 86400.0, "capacity_seats": 20}]
    ):
        ok(api.post("/vehicles", json={"vehicle_id": 10 + i, "node": 100, **extra}), 201)
    late = [{"kind": "position", "node": 101, "time_s": 2 * 86400.0 + 1}]
    assert "events[0].time_s=172801.0: Input should be less than or equal to 172800" in refused(
        api.post("/vehicles/0/events", json={"events": late}), 422
    )


# -- body size -----------------------------------------------------------------------------------


def small_limits_api() -> httpx.Client:
    app = app_for(
        MemoryFleetStore(), tiny_scenario(6, []), max_body_bytes=1000, max_bulk_body_bytes=5000
    )
    return sync_client(app)


def padded_request(size: int) -> bytes:
    """A valid POST /requests body of exactly `size` bytes (padded client id)."""
    head = b'{"origin": 100, "destination": 101, "client_request_id": "'
    tail = b'"}'
    return head + b"x" * (size - len(head) - len(tail)) + tail


def test_a_body_over_the_limit_is_413_and_unread() -> None:
    with small_limits_api() as api:
        at_limit = api.post("/requests", content=padded_request(1000), headers=JSON)
        assert at_limit.status_code == 422  # parsed (the id is too long), not refused unread
        over = api.post("/requests", content=padded_request(1001), headers=JSON)
        assert over.status_code == 413
        assert over.json() == {"detail": "body: 1001 bytes, over the limit of 1000 "
                                         "(--max-body-bytes)"}  # fmt: skip
        assert (
            ok(api.get("/requests/0"), 404) if False else api.get("/requests/0").status_code == 404
        )


def test_bulk_calls_have_their_own_limit() -> None:
    items = [
        {"origin": 100, "destination": 101, "client_request_id": f"r{i:03d}"} for i in range(60)
    ]
    body = json.dumps({"requests": items}).encode()
    assert 1000 < len(body) <= 5000
    with small_limits_api() as api:
        results = ok(api.post("/requests/bulk", content=body, headers=JSON))["results"]
        assert [r["status_code"] for r in results] == [201] * 60
        step = json.dumps({"now_s": 0.0, "requests": items}).encode()
        assert (
            ok(api.post("/clock", content=step, headers=JSON))["requests"][0]["status_code"] == 200
        )
        big = json.dumps({"requests": items * 2}).encode()
        assert len(big) > 5000
        over = api.post("/requests/bulk", content=big, headers=JSON)
        assert over.status_code == 413
        assert over.json()["detail"].endswith("over the limit of 5000 (--max-bulk-body-bytes)")


def test_the_limits_are_per_path() -> None:
    limit = BodyLimit(None, max_bytes=1, max_bulk_bytes=2)  # type: ignore[arg-type]
    assert limit.limit_of("POST", "/requests") == (1, "--max-body-bytes")
    for path in ("/requests/bulk", "/vehicles/bulk", "/vehicles/events", "/clock", "/clock/"):
        assert limit.limit_of("POST", path) == (2, "--max-bulk-body-bytes")
    assert limit.limit_of("POST", "/vehicles/0/events") == (1, "--max-body-bytes")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def served() -> Iterator[tuple[str, dict[str, str]]]:
    """The app under a real uvicorn (default limits: 1 MiB), in a thread; its URL and an
    operator's auth header."""
    app = app_for(MemoryFleetStore(), tiny_scenario(6, []))
    headers = bearer(operator_token(app))
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30  # a bound on start-up, not a timing assertion
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
            time.sleep(0.02)
        yield f"http://127.0.0.1:{port}", headers
    finally:
        server.should_exit = True
        thread.join(timeout=30)


def test_a_real_server_answers_413_to_a_big_upload(served: tuple[str, dict[str, str]]) -> None:
    """Under uvicorn the early answer reaches the client (not a reset connection)."""
    url, auth = served
    with httpx.Client(base_url=url, headers=auth, trust_env=False, timeout=30) as client:
        over = client.post("/requests", content=padded_request(2 << 20), headers=JSON)
        assert over.status_code == 413
        assert over.json()["detail"] == (
            f"body: {2 << 20} bytes, over the limit of {1 << 20} (--max-body-bytes)"
        )
    with httpx.Client(base_url=url, headers=auth, trust_env=False, timeout=30) as client:
        fine = client.post("/requests", json={"origin": 100, "destination": 101})
        assert fine.status_code == 201, fine.text


def test_a_streamed_body_is_counted_as_it_comes(served: tuple[str, dict[str, str]]) -> None:
    """A chunked upload has no Content-Length: its bytes are counted as they arrive."""
    url, auth = served

    def chunks(count: int, size: int) -> Iterator[bytes]:
        for _ in range(count):
            yield b" " * size

    with httpx.Client(base_url=url, headers=auth, trust_env=False, timeout=30) as client:
        over = client.post("/requests", content=chunks(33, 32 << 10), headers=JSON)
        assert over.status_code == 413
        assert over.json() == {
            "detail": f"body: over the limit of {1 << 20} bytes (--max-body-bytes)"
        }
    with httpx.Client(base_url=url, headers=auth, trust_env=False, timeout=30) as client:
        fits = client.post("/requests", content=chunks(31, 32 << 10), headers=JSON)
        assert fits.status_code == 422  # read whole and parsed: blanks are no JSON object
