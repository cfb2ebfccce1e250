"""The replay client's side of the dispatcher's REST API (docs/SERVICES.md), over httpx.

One keep-alive `httpx.Client` for the whole run. The transport is the test seam:
`DispatcherClient("http://test", transport=httpx.ASGITransport(app=app))` talks to an app in the
same process. httpx errors are re-raised as ours, with the method, URL and the server's message:

    ReplayError                     the replay could not go on
     +-- DispatcherUnreachable      no connection or no answer in time (cause: the httpx error)
     +-- DispatcherRejected         4xx: the dispatcher refused what we sent (status, detail)
     +-- DispatcherFailed           5xx, or an answer that is not the JSON we expect
          +-- RunLost               503 "run_lost": the store lost the run (never repeated)

The calls that are safe to repeat are repeated with the same body while the failure is one a
repeat can outlast, for up to `retry_for_s` in all (one line on stderr per retry):

    POST /clock                     504 (the repositioner's ack timed out: at once, the server
                                    waited), 503 (Redis) and no connection (a restart): backoff
    POST /vehicles/bulk, /requests/bulk, /vehicles/events, and the GETs
                                    503 and no connection, with backoff

Backoff: 0.5 s, doubling, at most 10 s. A 4xx, a 500 and a malformed answer are raised at once.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import httpx

from services.cli_options import stderr_line

DEFAULT_TIMEOUT_S = 30.0
CLOCK_TIMEOUT_S = 600.0
"""`POST /clock` may wait for a repositioning tick (the sampling algorithm takes a while)."""
DEFAULT_RETRY_FOR_S = 600.0
"""How long a failing call that is safe to repeat is repeated, in all (0: never)."""
RETRY_FIRST_WAIT_S = 0.5
RETRY_MAX_WAIT_S = 10.0
BUSY = 503
"""Redis failed or the dispatcher is still starting: the same call may succeed in a while."""
ACK_TIMEOUT = 504
"""`POST /clock` waited for the repositioner in vain; the batch is committed, ask again."""

T = TypeVar("T")


class ReplayError(Exception):
    """Base of the replay client's errors."""


class ReplayRefused(ReplayError):
    """The services' run does not take this replay as asked (another run, mode, slice, settings
    or fleet, or batches run already): an input error (`ridepool replay` exits 2)."""


class DispatcherUnreachable(ReplayError):
    pass


class DispatcherRejected(ReplayError):
    def __init__(self, message: str, *, status_code: int, detail: Any) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.detail = detail


class DispatcherFailed(ReplayError):
    def __init__(self, message: str, *, status_code: int | None = None) -> None:
        super().__init__(message)
        self.status_code = status_code
        """The HTTP status of an unexpected answer; None for an answer that does not decode."""


class RunLost(DispatcherFailed):
    """The dispatcher's store lost the run (its keys expired or were deleted, or Redis restarted
    without persistence): a repeat cannot help, and nothing must be posted again from zero."""


class DispatcherClient:
    """Typed calls of the dispatcher API; every answer is checked and decoded.

    `retry_for_s` bounds the repeats of a failing call that is safe to repeat (module
    docstring; 0 disables them); `sleep`, `monotonic` and `say` (one line per retry, default
    stderr) are the test seams of the waiting. `token` goes in every call's
    `Authorization: Bearer` header (None: no header, for a `--no-auth` dispatcher).
    """

    def __init__(
        self,
        base_url: str,
        *,
        transport: httpx.BaseTransport | None = None,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retry_for_s: float = DEFAULT_RETRY_FOR_S,
        sleep: Callable[[float], None] = time.sleep,
        monotonic: Callable[[], float] = time.monotonic,
        say: Callable[[str], None] | None = None,
        token: str | None = None,
    ) -> None:
        if not retry_for_s >= 0:
            raise ValueError(f"retry_for_s={retry_for_s}: must be >= 0")
        self.base_url = base_url.rstrip("/")
        self.retry_for_s = float(retry_for_s)
        self._sleep = sleep
        self._monotonic = monotonic
        self._say = say or stderr_line
        self._http = httpx.Client(
            base_url=self.base_url,
            transport=transport,
            timeout=httpx.Timeout(timeout_s),
            limits=httpx.Limits(max_keepalive_connections=4, keepalive_expiry=60.0),
            headers={} if token is None else {"Authorization": f"Bearer {token}"},
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> DispatcherClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- calls -----------------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        """`GET /healthz`, once (to fail fast)."""
        return self._call("GET", "/healthz")  # type: ignore[no-any-return]

    def get_clock(self) -> dict[str, Any]:
        return self._get("/clock")  # type: ignore[no-any-return]

    def vehicles(self) -> list[dict[str, Any]]:
        """`GET /vehicles`: every vehicle as stored."""
        answer = self._get("/vehicles")
        if not isinstance(answer, list):
            raise DispatcherFailed(f"GET {self.base_url}/vehicles: the answer is not a list")
        return answer

    def stored_answers(self, first_batch: int, count: int) -> list[dict[str, Any]]:
        """`GET /clock/answers`: the answers stored with batches `first_batch` on (at most
        `count`; fewer past the last batch committed with its tick applied)."""
        path = f"/clock/answers?first_batch={int(first_batch)}&count={int(count)}"
        answer = self._get(path)
        if not isinstance(answer, dict) or not isinstance(answer.get("answers"), list):
            raise DispatcherFailed(f"GET {self.base_url}{path}: answer lacks 'answers'")
        return answer["answers"]  # type: ignore[no-any-return]

    def _get(self, path: str) -> Any:
        return self._retrying(lambda: self._call("GET", path))[0]

    def get_run(self) -> dict[str, Any] | None:
        """`GET /run` (the run's settings); None from a dispatcher that lacks it (404)."""
        try:
            return self._call("GET", "/run")  # type: ignore[no-any-return]
        except DispatcherRejected as exc:
            if exc.status_code == 404:
                return None
            raise

    def add_vehicle(
        self, vehicle_id: int, *, node: int, time_s: float, capacity_seats: int
    ) -> dict[str, Any]:
        body = {
            "vehicle_id": int(vehicle_id),
            "node": int(node),
            "time_s": float(time_s),
            "capacity_seats": int(capacity_seats),
        }
        return self._call("POST", "/vehicles", json=body, expect=(201,))  # type: ignore[no-any-return]

    def add_vehicles(self, items: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """`POST /vehicles/bulk`: each item as `add_vehicle` takes it; the vehicle of each.

        A refused item raises `DispatcherRejected` (the first one's status and detail), after the
        others were registered. A repeated call (after a 503 or a lost connection) may find the
        vehicles its first attempt registered: their 409 says so.
        """
        return self._bulk("/vehicles/bulk", "vehicles", items, ok=(201,), repeat_conflicts=True)

    def add_request(
        self, *, client_request_id: str, origin: int, destination: int, time_s: float
    ) -> dict[str, Any]:
        """201 for a new request, 200 for one already posted under `client_request_id`."""
        body = {
            "client_request_id": client_request_id,
            "origin": int(origin),
            "destination": int(destination),
            "time_s": float(time_s),
        }
        return self._call("POST", "/requests", json=body, expect=(200, 201))  # type: ignore[no-any-return]

    def add_requests(self, items: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """`POST /requests/bulk`: each item as `add_request` takes it; the request of each.

        Refused items raise `DispatcherRejected` (the first one's status and detail), after the
        accepted ones were stored: posting the same items again is safe (client request ids).
        """
        return self._bulk("/requests/bulk", "requests", items, ok=(200, 201))

    def _bulk(
        self,
        path: str,
        field: str,
        items: Sequence[Mapping[str, Any]],
        *,
        ok: tuple[int, ...],
        repeat_conflicts: bool = False,
    ) -> list[dict[str, Any]]:
        """POST `{field: items}` to a bulk endpoint; the `field[:-1]` of each result.

        `repeat_conflicts`: the endpoint answers a repeated item 409, so a 409 after a repeated
        call is named as possibly our own first attempt."""
        body = {field: list(items)}
        answer, attempts = self._retrying(lambda: self._call("POST", path, json=body))
        results = answer.get("results") if isinstance(answer, dict) else None
        try:
            return self._items(path, field, items, results, answer, ok=ok)
        except DispatcherRejected as exc:
            if not (repeat_conflicts and attempts > 1 and exc.status_code == 409):
                raise
            raise DispatcherRejected(
                f"{exc} (the call was made {attempts} times: an earlier attempt whose answer was "
                "lost may have stored it; start again with another --run)",
                status_code=exc.status_code,
                detail=exc.detail,
            ) from exc

    def _items(
        self,
        path: str,
        field: str,
        items: Sequence[Mapping[str, Any]],
        results: Any,
        answer: Any,
        *,
        ok: tuple[int, ...],
    ) -> list[dict[str, Any]]:
        """The `field[:-1]` of each per-item result; `DispatcherRejected` for the first refused."""
        if not isinstance(results, list) or len(results) != len(items):
            raise DispatcherFailed(
                f"POST {self.base_url}{path}: expected {len(items)} results, got {answer!r:.200}"
            )
        for i, item in enumerate(results):
            if item.get("status_code") not in ok:
                code = int(item.get("status_code") or 0)
                raise DispatcherRejected(
                    f"POST {self.base_url}{path} answered {code} for {field}[{i}]: "
                    f"{item.get('detail')}",
                    status_code=code,
                    detail=item.get("detail"),
                )
        return [item[field[:-1]] for item in results]

    def post_events(self, vehicles: Sequence[Mapping[str, Any]]) -> Any:
        """`POST /vehicles/events` with `{vehicles: [{vehicle_id, events}]}`: one call a batch.

        Repeated on a 503 or a lost connection: every report is safe to repeat."""
        body = {"vehicles": list(vehicles)}
        return self._retrying(lambda: self._call("POST", "/vehicles/events", json=body))[0]

    def advance_clock(
        self,
        now_s: float,
        *,
        vehicles: Sequence[Mapping[str, Any]] | None = None,
        requests: Sequence[Mapping[str, Any]] | None = None,
    ) -> dict[str, Any]:
        """`POST /clock`: store the new `requests` (as `add_requests` takes them) and apply the
        `vehicles` reports (as `post_events` takes them), then run the batches due up to
        `now_s`; their decisions and new plans. A refused request raises `DispatcherRejected`
        (the step ran: the clock moved).

        Repeated with the same body on a 504 (at once), a 503 or a lost connection: the
        dispatcher answers a repeat of its last step with that step's answer, waits again for
        a tick that timed out, and stores a repeated request once (its client request id)."""
        body: dict[str, Any] = {"now_s": float(now_s)}
        if vehicles is not None:
            body["vehicles"] = list(vehicles)
        if requests is not None:
            body["requests"] = list(requests)
        answer, _ = self._retrying(
            lambda: self._call("POST", "/clock", json=body, timeout_s=CLOCK_TIMEOUT_S),
            on_ack_timeout=True,
        )
        for key in ("batches", "schedules", "orders"):
            if key not in answer:
                raise DispatcherFailed(f"POST {self.base_url}/clock: answer lacks {key!r}")
        if requests is not None:
            answer["requests"] = self._items(
                "/clock", "requests", requests, answer.get("requests"), answer, ok=(200, 201)
            )
        return answer  # type: ignore[no-any-return]

    # -- plumbing --------------------------------------------------------------------------------

    def _retrying(self, call: Callable[[], T], *, on_ack_timeout: bool = False) -> tuple[T, int]:
        """`call()` and the number of attempts it took: repeated while it fails in a way a
        repeat can outlast (`_retry_wait_s`), for up to `retry_for_s` in all. Past that, the
        last error again, saying how long it was retried."""
        started_s = self._monotonic()
        backoff_s = RETRY_FIRST_WAIT_S
        attempt = 1
        while True:
            try:
                return call(), attempt
            except (DispatcherFailed, DispatcherUnreachable) as exc:
                wait_s = _retry_wait_s(exc, backoff_s, on_ack_timeout=on_ack_timeout)
                if wait_s is None or self.retry_for_s <= 0:
                    raise
                elapsed_s = self._monotonic() - started_s
                if elapsed_s >= self.retry_for_s:
                    raise _gave_up(exc, attempt, elapsed_s, self.retry_for_s) from exc
                wait_s = min(wait_s, self.retry_for_s - elapsed_s)
                attempt += 1
                self._say(_retry_line(exc, attempt, wait_s, self.retry_for_s))
                if wait_s > 0:
                    self._sleep(wait_s)
                    backoff_s = min(2.0 * backoff_s, RETRY_MAX_WAIT_S)

    def _call(
        self,
        method: str,
        path: str,
        *,
        json: Any = None,
        expect: tuple[int, ...] = (200,),
        timeout_s: float | None = None,
    ) -> Any:
        what = f"{method} {self.base_url}{path}"
        extra: dict[str, Any] = {} if timeout_s is None else {"timeout": timeout_s}
        try:
            response = self._http.request(method, path, json=json, **extra)
        except httpx.TimeoutException as exc:
            raise DispatcherUnreachable(f"{what}: no answer in time ({exc})") from exc
        except httpx.TransportError as exc:
            raise DispatcherUnreachable(
                f"{what}: cannot reach the dispatcher ({exc}); is `ridepool dispatcher` "
                "running there?"
            ) from exc
        code = response.status_code
        if 400 <= code < 500:
            detail = _detail(response)
            raise DispatcherRejected(
                f"{what} answered {code}: {_say(detail)}", status_code=code, detail=detail
            )
        if code == BUSY and _error_code(response) == "run_lost":
            raise RunLost(f"{what} answered {code}: {_say(_detail(response))}", status_code=code)
        if code not in expect:
            raise DispatcherFailed(
                f"{what} answered {code}: {_say(_detail(response))}", status_code=code
            )
        try:
            return response.json()
        except ValueError as exc:
            raise DispatcherFailed(
                f"{what}: the answer is not JSON: {response.text[:200]!r}"
            ) from exc


def _retry_wait_s(exc: ReplayError, backoff_s: float, *, on_ack_timeout: bool) -> float | None:
    """Seconds to wait before repeating the call that raised `exc`; None: do not repeat it."""
    if isinstance(exc, RunLost):
        return None
    if isinstance(exc, DispatcherUnreachable):
        return backoff_s
    code = getattr(exc, "status_code", None)
    if code == ACK_TIMEOUT and on_ack_timeout:
        return 0.0
    return backoff_s if code == BUSY else None


def _retry_line(exc: ReplayError, attempt: int, wait_s: float, retry_for_s: float) -> str:
    """The stderr line of one retry: what failed, the attempt coming and when."""
    when = "at once" if wait_s <= 0 else f"in {wait_s:.1f} s"
    return f"ridepool: {exc}; attempt {attempt} {when} (retrying for up to {retry_for_s:g} s)"


def _gave_up(exc: ReplayError, attempts: int, elapsed_s: float, retry_for_s: float) -> ReplayError:
    """`exc` (same class and status) saying it was still failing after `attempts` attempts."""
    note = (
        f"{exc} (still failing after {attempts} attempts over {elapsed_s:.1f} s; "
        f"retry_for_s={retry_for_s:g})"
    )
    if isinstance(exc, DispatcherFailed):
        return DispatcherFailed(note, status_code=exc.status_code)
    return type(exc)(note)


def _error_code(response: httpx.Response) -> Any:
    try:
        body = response.json()
    except ValueError:
        return None
    return body.get("error") if isinstance(body, dict) else None


def _detail(response: httpx.Response) -> Any:
    try:
        body = response.json()
    except ValueError:
        return response.text[:500]
    return body.get("detail", body) if isinstance(body, dict) else body


def _say(detail: Any) -> str:
    """FastAPI's validation details as one line: 'body.time_s: ... (input 3.0)'."""
    if isinstance(detail, list):
        parts = []
        for item in detail:
            if isinstance(item, dict) and "msg" in item:
                loc = ".".join(str(x) for x in item.get("loc", ()))
                value = f" (input {item['input']!r})" if "input" in item else ""
                parts.append(f"{loc}: {item['msg']}{value}")
            else:
                parts.append(str(item))
        return "; ".join(parts)
    return detail if isinstance(detail, str) else json.dumps(detail)
