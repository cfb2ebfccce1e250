"""The replay client's side of the dispatcher's REST API (docs/SERVICES.md), over httpx.

One keep-alive `httpx.Client` for the whole run. The transport is the test seam:
`DispatcherClient("http://test", transport=httpx.ASGITransport(app=app))` talks to an app in the
same process. httpx errors are re-raised as ours, with the method, URL and the server's message:

    ReplayError                     the replay could not go on
     +-- DispatcherUnreachable      no connection or no answer in time (cause: the httpx error)
     +-- DispatcherRejected         4xx: the dispatcher refused what we sent (status, detail)
     +-- DispatcherFailed           5xx, or an answer that is not the JSON we expect
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import httpx

DEFAULT_TIMEOUT_S = 30.0
CLOCK_TIMEOUT_S = 600.0
"""`POST /clock` may wait for a repositioning tick (the sampling algorithm takes a while)."""


class ReplayError(Exception):
    """Base of the replay client's errors."""


class DispatcherUnreachable(ReplayError):
    pass


class DispatcherRejected(ReplayError):
    def __init__(self, message: str, *, status_code: int, detail: Any) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.detail = detail


class DispatcherFailed(ReplayError):
    pass


class DispatcherClient:
    """Typed calls of the dispatcher API; every answer is checked and decoded."""

    def __init__(
        self,
        base_url: str,
        *,
        transport: httpx.BaseTransport | None = None,
        timeout_s: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(
            base_url=self.base_url,
            transport=transport,
            timeout=httpx.Timeout(timeout_s),
            limits=httpx.Limits(max_keepalive_connections=4, keepalive_expiry=60.0),
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> DispatcherClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- calls -----------------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        return self._call("GET", "/healthz")  # type: ignore[no-any-return]

    def get_clock(self) -> dict[str, Any]:
        return self._call("GET", "/clock")  # type: ignore[no-any-return]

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
        others were registered.
        """
        return self._bulk("/vehicles/bulk", "vehicles", items, ok=(201,))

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
        self, path: str, field: str, items: Sequence[Mapping[str, Any]], *, ok: tuple[int, ...]
    ) -> list[dict[str, Any]]:
        """POST `{field: items}` to a bulk endpoint; the `field[:-1]` of each result."""
        answer = self._call("POST", path, json={field: list(items)})
        results = answer.get("results") if isinstance(answer, dict) else None
        return self._items(path, field, items, results, answer, ok=ok)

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
        """`POST /vehicles/events` with `{vehicles: [{vehicle_id, events}]}`: one call a batch."""
        return self._call("POST", "/vehicles/events", json={"vehicles": list(vehicles)})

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
        (the step ran: the clock moved)."""
        body: dict[str, Any] = {"now_s": float(now_s)}
        if vehicles is not None:
            body["vehicles"] = list(vehicles)
        if requests is not None:
            body["requests"] = list(requests)
        answer = self._call("POST", "/clock", json=body, timeout_s=CLOCK_TIMEOUT_S)
        for key in ("batches", "schedules", "orders"):
            if key not in answer:
                raise DispatcherFailed(f"POST {self.base_url}/clock: answer lacks {key!r}")
        if requests is not None:
            answer["requests"] = self._items(
                "/clock", "requests", requests, answer.get("requests"), answer, ok=(200, 201)
            )
        return answer  # type: ignore[no-any-return]

    # -- plumbing --------------------------------------------------------------------------------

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
        if code not in expect:
            raise DispatcherFailed(f"{what} answered {code}: {_say(_detail(response))}")
        try:
            return response.json()
        except ValueError as exc:
            raise DispatcherFailed(
                f"{what}: the answer is not JSON: {response.text[:200]!r}"
            ) from exc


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
