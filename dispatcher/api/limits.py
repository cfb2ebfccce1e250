"""`BodyLimit`: an ASGI middleware answering 413 to a request body over its limit.

It runs before the app sees the request, so an oversized body is never parsed: a
`Content-Length` over the limit is answered at once (nothing read); otherwise the body is read
here, counting the bytes as they stream in (a chunked body has no length to trust), and
refused as soon as the count passes the limit. A body within the limit is handed on whole.
The bulk calls (`BULK_PATHS`) have their own, larger limit.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

import orjson

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

BULK_PATHS = frozenset(
    {
        ("POST", "/requests/bulk"),
        ("POST", "/vehicles/bulk"),
        ("POST", "/vehicles/events"),
        ("POST", "/clock"),
    }
)
"""Calls that carry many items (POST /clock: a step's reports and requests)."""


class BodyLimit:
    def __init__(self, app: ASGIApp, *, max_bytes: int, max_bulk_bytes: int) -> None:
        self.app = app
        self.max_bytes, self.max_bulk_bytes = int(max_bytes), int(max_bulk_bytes)

    def limit_of(self, method: str, path: str) -> tuple[int, str]:
        """The limit of a call, and the option that sets it."""
        if (method, path.rstrip("/") or "/") in BULK_PATHS:
            return self.max_bulk_bytes, "--max-bulk-body-bytes"
        return self.max_bytes, "--max-body-bytes"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, option = self.limit_of(scope["method"], scope["path"])
        length = _content_length(scope)
        if length is not None and length > limit:
            await _too_large(send, f"body: {length} bytes, over the limit of {limit} ({option})")
            return
        chunks: list[bytes] = []
        total = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            total += len(chunk)
            if total > limit:
                await _too_large(send, f"body: over the limit of {limit} bytes ({option})")
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        handed = False

        async def replay() -> Message:
            nonlocal handed
            if not handed:
                handed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # after the body: the disconnect, when it comes

        await self.app(scope, replay, send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None  # not a number: counted as it streams instead
    return None


async def _too_large(send: Send, detail: str) -> None:
    body = orjson.dumps({"detail": detail})
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),
    ]
    await send({"type": "http.response.start", "status": 413, "headers": headers})
    await send({"type": "http.response.body", "body": body})
