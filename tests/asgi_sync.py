"""`httpx.ASGITransport` for a synchronous `httpx.Client`: the app runs on an event loop in a
thread (an anyio blocking portal), so sync test code and sync clients can call it in-process.

(Starlette's TestClient would do, but it warns that its httpx support is deprecated.)
"""

from __future__ import annotations

from typing import Any

import anyio.from_thread
import httpx
from auth_helpers import bearer, operator_token


class SyncASGITransport(httpx.BaseTransport):
    def __init__(self, app: Any) -> None:
        self._inner = httpx.ASGITransport(app=app)
        self._portal_cm = anyio.from_thread.start_blocking_portal()
        self._portal = self._portal_cm.__enter__()

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        async def call() -> httpx.Response:
            response = await self._inner.handle_async_request(request)
            content = await response.aread()
            return httpx.Response(response.status_code, headers=response.headers, content=content)

        return self._portal.call(call)

    def close(self) -> None:
        self._portal_cm.__exit__(None, None, None)


OPERATOR = "operator"


def sync_client(app: Any, token: str | None = OPERATOR) -> httpx.Client:
    """A client of `app` (its lifespan is not run: give `create_app` a store and a scenario),
    sending `token`: by default a new operator token of the app's store (`auth_helpers`);
    None sends none."""
    if token == OPERATOR:
        token = operator_token(app)
    headers = {} if token is None else bearer(token)
    return httpx.Client(
        transport=SyncASGITransport(app), base_url="http://dispatcher.test", headers=headers
    )
