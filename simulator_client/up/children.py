"""The child processes of `ridepool up`, their health probes, and the pid file `ridepool down`
reads (`<services dir>/services.json`, mode 0600: it holds the Redis URL)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any
from urllib.parse import urlparse

from services.state.redis_url import password_of

STOP_GRACE_S = 10.0
LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1", "")
STATE_FILE = "services.json"


@dataclass
class Child:
    """One service. Detached (`log` given): its own session, output to `log`, it outlives us;
    else its output is copied to ours, each line prefixed with its name."""

    name: str
    argv: list[str]
    env: dict[str, str] | None = None
    """Variables added to ours (a Redis URL with a password: not on the command line)."""
    log: Path | None = None
    proc: subprocess.Popen[bytes] | None = None
    log_start: int = 0
    """Where this start's output begins in `log` (it is appended to: earlier runs' lines stay)."""
    pump: threading.Thread | None = field(default=None, repr=False)

    def start(self, out: IO[str]) -> None:
        env = None if self.env is None else {**os.environ, **self.env}
        if self.log is not None:
            with open(self.log, "ab") as fh:
                self.log_start = fh.seek(0, os.SEEK_END)
                self.proc = subprocess.Popen(
                    self.argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                    env=env, start_new_session=True,
                )  # fmt: skip
            return
        self.proc = subprocess.Popen(
            self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        self.pump = threading.Thread(target=_pump, args=(self, out), daemon=True)
        self.pump.start()

    def exited(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _pump(child: Child, out: IO[str]) -> None:
    """Copy a child's output line by line, each line prefixed with its name."""
    assert child.proc is not None and child.proc.stdout is not None
    for raw in child.proc.stdout:
        out.write(f"[{child.name}] {raw.decode(errors='replace').rstrip()}\n")
        out.flush()


def wait_until(
    what: str,
    healthy: Callable[[], bool],
    *,
    children: Sequence[Child],
    timeout_s: float,
    stop: threading.Event,
    poll_s: float = 0.1,
) -> None:
    """Poll `healthy` until it holds; RuntimeError if a child exits or time runs out."""
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        for c in children:
            code = c.exited()
            if code is not None:
                reason = "" if c.log is None else f": {last_line(c.log, since=c.log_start)}"
                where = "" if c.log is None else f" (its log: {c.log})"
                raise RuntimeError(
                    f"{c.name} exited with code {code} while waiting for {what}{reason}{where}"
                )
        if healthy():
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} not healthy after {timeout_s:.0f} s")
        stop.wait(poll_s)
    raise KeyboardInterrupt


def last_line(log: Path, *, since: int = 0, tail_bytes: int = 8192) -> str:
    """A detached child's last words: its last non-empty log line after byte `since` (its own
    `ridepool: error:` line, or a traceback's exception line), without the `ridepool: error: `
    prefix (ours says it)."""
    try:
        with open(log, "rb") as fh:
            fh.seek(max(since, fh.seek(0, os.SEEK_END) - tail_bytes))
            text = fh.read().decode(errors="replace")
    except OSError:
        return "(its log cannot be read)"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if not lines:
        return "(its log is empty)"
    return lines[-1].removeprefix("ridepool: error: ")


def redis_answers(url: str) -> bool:
    import redis

    client = redis.Redis.from_url(url, socket_connect_timeout=0.5, socket_timeout=0.5)
    try:
        return bool(client.ping())
    except redis.RedisError:
        return False
    finally:
        client.close()


def http_ok(url: str) -> bool:
    """Does `url` answer 200? Straight to it: an HTTP_PROXY of the environment is not used."""
    import httpx

    try:
        return httpx.get(url, timeout=1.0, trust_env=False).status_code == 200
    except httpx.HTTPError:
        return False


def port_free(host: str, port: int) -> bool:
    """Can a server bind `host:port` (nobody else listens there)?"""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def worker_alive(redis_url: str, run: str) -> bool:
    from repositioner.worker_cli import check_health

    return check_health(redis_url, run)


REDIS_PERSISTENCE = ["--save", "", "--appendonly", "yes", "--appendfsync", "everysec"]
"""Redis keeps an append-only file, fsynced every second (no RDB snapshots): a restarted Redis
has the writes it acknowledged but those of the last second if the machine crashed, or of up to
2 s if its disk was slow (README, "Redis persistence"). docker-compose.yml runs the same flags."""


def redis_child(
    url: str, data_dir: Path | None = None, *, config_dir: Path | None = None
) -> Child | None:
    """A `redis-server` child for a local `url` keeping its AOF in `data_dir` (default
    `<cache>/redis-<port>`), or None (remote URL / no binary). A password in `url` becomes its
    `requirepass`, through a config file (mode 0600) in `config_dir` rather than on the
    command line."""
    parsed = urlparse(url)
    exe = shutil.which("redis-server")
    if exe is None or parsed.scheme != "redis" or (parsed.hostname or "") not in LOCAL_HOSTS:
        return None
    port = parsed.port or 6379
    if data_dir is None:
        from services.cache import cache_dir

        data_dir = cache_dir() / f"redis-{port}"
    data_dir.mkdir(parents=True, exist_ok=True)
    argv = [exe, "--port", str(port), "--bind", "127.0.0.1", *REDIS_PERSISTENCE]
    argv += ["--dir", str(data_dir)]
    password = password_of(url)
    if password:
        if config_dir is None:
            raise ValueError("redis_child: a URL with a password needs config_dir")
        conf = config_dir / "redis.conf"
        fd = os.open(conf, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(f'requirepass "{_conf_quoted(password)}"\n')
        argv = [exe, str(conf), *argv[1:]]
    return Child("redis", argv)


def _conf_quoted(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"')


# -- the pid file of detached services ------------------------------------------------------------


def write_state(folder: Path, state: dict[str, Any]) -> Path:
    path = folder / STATE_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        json.dump(state, fh, indent=2)
    return path


def read_state(folder: Path) -> dict[str, Any] | None:
    try:
        return json.loads((folder / STATE_FILE).read_text())  # type: ignore[no-any-return]
    except (OSError, ValueError):
        return None


def ours(pid: int, marker: str) -> bool:
    """Is `pid` alive and still the process we started (its command line holds `marker`)? A
    pid reused by another program is not signalled."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        try:
            os.kill(pid, 0)  # no /proc (not Linux): alive is the best we know
        except OSError:
            return False
        return True
    return marker in cmdline


def stop_pid(pid: int, marker: str, grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM, then SIGKILL after `grace_s` if it still runs (a zombie nobody reaped does not
    count: its command line is empty)."""
    if not ours(pid, marker):
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        if not ours(pid, marker):
            return
        time.sleep(0.1)
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
