"""Tokens for tests: the one place that gives in-process apps and clients their credentials.

`operator_token(app)` makes an operator token in the store of an app built with
`create_app(settings, store=..., scenario=...)` (or in a store, or a Redis URL's token store);
`sync_client(app)` (asgi_sync) and the `operator_token` fixture (conftest) use it. A test of
other roles makes its tokens with `token_for`.
"""

from __future__ import annotations

from typing import Any

from services.state.tokens import Role, TokenStore, new_token


def _token_store(target: Any) -> TokenStore:
    if isinstance(target, str):  # a Redis URL (a test of real processes)
        import redis

        from services.state.tokens import RedisTokenStore

        return RedisTokenStore(redis.Redis.from_url(target))
    store = getattr(getattr(getattr(target, "state", None), "core", None), "store", target)
    return getattr(store, "tokens", store)  # type: ignore[no-any-return]


def token_for(
    target: Any, role: Role | str, *, vehicle_id: int | None = None, label: str | None = None
) -> str:
    """A new token of `role` in the token store of `target`: an app, a `FleetStore`, a
    `TokenStore` or a Redis URL."""
    token, record = new_token(role, vehicle_id=vehicle_id, label=label or "test")
    _token_store(target).add_token(record)
    return token


def operator_token(target: Any) -> str:
    return token_for(target, Role.OPERATOR)


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}
