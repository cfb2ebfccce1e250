"""Redis URLs as every command takes them: `redis://[:password@]host[:port][/db]` (also
`rediss://`, `unix://`); `redacted` is the URL for messages, its password hidden."""

from __future__ import annotations

from urllib.parse import urlsplit, urlunsplit

DEFAULT_REDIS_URL = "redis://127.0.0.1:6379/0"
REDIS_URL_ENV = "RIDEPOOL_REDIS_URL"


def redacted(url: str) -> str:
    """`url` with its password (if any) shown as `***`."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return "<a malformed Redis URL>"
    if parts.password is None:
        return url
    user = parts.username or ""
    host = parts.hostname or ""
    if ":" in host:
        host = f"[{host}]"
    port = f":{parts.port}" if parts.port is not None else ""
    return urlunsplit(parts._replace(netloc=f"{user}:***@{host}{port}"))


def password_of(url: str) -> str | None:
    return urlsplit(url).password


def why_refused(exc: Exception) -> str:
    """A Redis connection error in a few words; a password problem said as one."""
    text = str(exc)
    if type(exc).__name__ == "AuthenticationError" or any(
        marker in text for marker in ("NOAUTH", "HELLO must be called", "Authentication required")
    ):
        return "Redis refused the password, or wants one: give redis://:PASSWORD@host:port/db"
    return f"Redis does not answer ({text})"
