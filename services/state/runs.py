"""The runs a Redis server holds: list, inspect, delete, and let a finished run's keys expire.

A run is every key under `ridepool:<run>:` (`services.state.keys`); its settings are the hash
`ridepool:<run>:run`. It is finished when its last batch is committed (the batch key of
k = ceil((end_s - start_s) / batch_interval_s) exists). The dispatcher then gives every key of
the run a time to live (`expire_run`), so finished runs do not pile up; `ridepool runs delete`
removes one at once. The tokens (`ridepool:tokens`) are no run's and are never touched here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from services.state.keys import RESERVED_RUNS, Keys
from services.state.redis_codec import text

if TYPE_CHECKING:
    import redis

SCAN_COUNT = 1000
DEFAULT_KEEP_S = 7 * 24 * 3600.0


@dataclass(frozen=True, slots=True)
class RunInfo:
    name: str
    settings: dict[str, str]
    clock_s: float | None
    keys: int
    finished: bool
    ttl_s: float | None
    """Seconds until the run's settings key expires; None: it does not expire."""

    def public(self) -> dict[str, Any]:
        return {
            "run": self.name,
            "settings": self.settings,
            "clock_s": self.clock_s,
            "keys": self.keys,
            "finished": self.finished,
            "expires_in_s": self.ttl_s,
        }


def last_batch_no(settings: dict[str, str]) -> int | None:
    """The number of the run's last batch, from its settings (None if they lack the slice)."""
    try:
        start_s = float(settings["start_s"])
        end_s = float(settings["end_s"])
        batch_s = float(settings["batch_interval_s"])
    except (KeyError, ValueError):
        return None
    return math.ceil((end_s - start_s) / batch_s)  # as the dispatcher's lockstep counts


def run_names(client: redis.Redis) -> list[str]:
    """Every run with a key on the server, sorted."""
    names = set()
    for key in client.scan_iter(match="ridepool:*", count=SCAN_COUNT):
        parts = text(key).split(":")
        if len(parts) >= 3 and parts[1] not in RESERVED_RUNS:
            names.add(parts[1])
    return sorted(names)


def run_keys(client: redis.Redis, run: str) -> list[bytes | str]:
    return list(client.scan_iter(match=Keys.for_run(run).pattern, count=SCAN_COUNT))


def run_info(client: redis.Redis, run: str) -> RunInfo | None:
    """What the server holds of `run`; None if it has no key."""
    keys = Keys.for_run(run)
    found = run_keys(client, run)
    if not found:
        return None
    settings = {text(k): text(v) for k, v in client.hgetall(keys.run).items()}
    clock = client.get(keys.clock)
    last = last_batch_no(settings)
    finished = last is not None and bool(client.exists(keys.batch(last)))
    ttl_ms = int(client.pttl(keys.run))
    return RunInfo(
        name=run,
        settings=settings,
        clock_s=None if clock is None else float(text(clock)),
        keys=len(found),
        finished=finished,
        ttl_s=ttl_ms / 1000.0 if ttl_ms >= 0 else None,
    )


def delete_run(client: redis.Redis, run: str) -> int:
    """Delete every key of `run`; how many there were."""
    found = run_keys(client, run)
    for i in range(0, len(found), SCAN_COUNT):
        client.delete(*found[i : i + SCAN_COUNT])
    return len(found)


def expiry_ms(client: redis.Redis, keep_s: float) -> int:
    """`keep_s` seconds from now on the Redis server's clock (Unix ms, for PEXPIREAT)."""
    if not keep_s > 0:
        raise ValueError(f"keep_s={keep_s!r}: must be a positive number of seconds")
    seconds, micros = client.time()
    return int(seconds) * 1000 + int(micros) // 1000 + max(1, round(keep_s * 1000.0))


def expire_run(client: redis.Redis, run: str, at_ms: int) -> int:
    """Every key of `run` expires at `at_ms` (Unix ms on the server's clock; heartbeats keep
    their shorter time); how many keys got the time. The store that finished the run gives the
    keys its later writes touch the same time (`RedisFleetStore.expire_run`)."""
    health = Keys.for_run(run).health_prefix
    found = [k for k in run_keys(client, run) if not text(k).startswith(health)]
    with client.pipeline(transaction=False) as pipe:
        for key in found:
            pipe.pexpireat(key, at_ms)
        pipe.execute()
    return len(found)
