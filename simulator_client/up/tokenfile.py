"""Where a client finds its token for a dispatcher: `--token`, else `$RIDEPOOL_TOKEN`, else the
file `ridepool up` wrote for that dispatcher URL.

The file is `<cache dir>/services/<host>-<port>/token` (mode 0600, in a 0700 folder; the cache
dir is $RIDEPOOL_CACHE_DIR or ~/.cache/ridepool), the folder where `ridepool up` also keeps its
pid file and log. URLs that name the same address map to the same file (localhost, 127.0.0.1
and 0.0.0.0 are one host; the port defaults to 80/443 by scheme).
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlsplit

TOKEN_ENV = "RIDEPOOL_TOKEN"
_SAME_HOST = {"localhost": "127.0.0.1", "0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}


def services_dir(dispatcher_url: str) -> Path:
    """The folder of `ridepool up`'s files for the dispatcher at `dispatcher_url`."""
    from services.cache import cache_dir

    parts = urlsplit(dispatcher_url if "//" in dispatcher_url else f"http://{dispatcher_url}")
    host = parts.hostname or ""
    host = _SAME_HOST.get(host, host)
    port = parts.port or (443 if parts.scheme == "https" else 80)
    safe = "".join(c if c.isalnum() or c in ".-_" else "_" for c in host)
    return cache_dir() / "services" / f"{safe}-{port}"


def token_path(dispatcher_url: str) -> Path:
    return services_dir(dispatcher_url) / "token"


def write_token(dispatcher_url: str, token: str) -> Path:
    """Write `token` for `dispatcher_url`, readable by this user only."""
    path = token_path(dispatcher_url)
    path.parent.mkdir(parents=True, exist_ok=True)
    os.chmod(path.parent, 0o700)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(token + "\n")
    os.chmod(path, 0o600)  # O_CREAT's mode does not apply to a file that existed
    return path


def find_token(dispatcher_url: str, given: str | None = None) -> str | None:
    """The token to send to `dispatcher_url` (module docstring), None if there is none."""
    if given:
        return given
    env = os.environ.get(TOKEN_ENV)
    if env:
        return env
    path = token_path(dispatcher_url)
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return text or None


def remove_token(dispatcher_url: str) -> None:
    try:
        token_path(dispatcher_url).unlink()
    except FileNotFoundError:
        pass
