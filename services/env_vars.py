"""Every environment variable ridepool reads, in one table (`ridepool env` prints it; the
README's "Environment variables" section lists the same; `tests/test_cli_env.py` checks that
every `RIDEPOOL_*` name in the code is here).

One scheme: `RIDEPOOL_<NAME>`; the dispatcher's settings are `RIDEPOOL_DISPATCHER_<SETTING>`.
A command-line option always wins over its variable.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass

from services.state.redis_url import DEFAULT_REDIS_URL


@dataclass(frozen=True)
class EnvVar:
    name: str
    read_by: str
    meaning: str


ENVIRONMENT: tuple[EnvVar, ...] = (
    EnvVar(
        "RIDEPOOL_CACHE_DIR",
        "every command",
        "folder of the scenario cache (travel-time tables, zones) and of the token files "
        "`ridepool up` writes (default ~/.cache/ridepool)",
    ),
    EnvVar(
        "RIDEPOOL_DATA_DIR",
        "every command",
        "the data folder holding chicago/ and fleetpy_example/ (default: data/ of the source "
        "checkout, else the copy an installed wheel carries under <prefix>/share/ridepool/data)",
    ),
    EnvVar(
        "RIDEPOOL_REDIS_URL",
        "dispatcher, repositioner, up, tokens, runs",
        f"the Redis server, as --redis-url (default {DEFAULT_REDIS_URL})",
    ),
    EnvVar(
        "RIDEPOOL_RUN",
        "dispatcher, repositioner, up, replay",
        "the run name: keys under ridepool:<run>, as --run (default 'default'; replay: any)",
    ),
    EnvVar(
        "RIDEPOOL_TOKEN",
        "replay",
        "the operator token, as --token (default: the file `ridepool up` wrote)",
    ),
    EnvVar(
        "RIDEPOOL_DISPATCHER_URL",
        "replay",
        "the dispatcher's base URL, as --dispatcher (default http://127.0.0.1:8000)",
    ),
    EnvVar(
        "RIDEPOOL_DISPATCHER_<SETTING>",
        "dispatcher",
        "any dispatcher setting, its name upper case (`dispatcher.api.settings`), e.g. "
        "RIDEPOOL_DISPATCHER_START_S=25200, RIDEPOOL_DISPATCHER_MAX_SNAP_M=300, "
        "RIDEPOOL_DISPATCHER_CLOCK=live; for the Redis URL and the run name they come before "
        "RIDEPOOL_REDIS_URL and RIDEPOOL_RUN",
    ),
    EnvVar(
        "RIDEPOOL_FAULT_POINT",
        "every process (tests)",
        "fault injection for the crash tests: the named point kills the process "
        "(services/faults.py); never set it in production",
    ),
)
"""The variables, in the order `ridepool env` prints them."""

COMPOSE_ONLY: tuple[str, ...] = (
    "RIDEPOOL_REDIS_PASSWORD",
    "RIDEPOOL_SCENARIO",
    "RIDEPOOL_START",
    "RIDEPOOL_END",
    "RIDEPOOL_SEED",
    "RIDEPOOL_FLEET",
    "RIDEPOOL_ASSIGNMENT",
    "RIDEPOOL_REPOSITIONING",
    "RIDEPOOL_FORECAST",
)
"""Read by docker-compose.yml only (substituted into the services' command lines)."""


def listing(width: int = 100) -> str:
    """The table as `ridepool env` prints it: each name, then what it is, wrapped."""
    lines = []
    for v in ENVIRONMENT:
        lines.append(v.name)
        lines += textwrap.wrap(
            f"{v.meaning} (read by: {v.read_by})",
            width=width,
            initial_indent="    ",
            subsequent_indent="    ",
        )
    lines.append("")
    lines += textwrap.wrap(
        "read by docker-compose.yml only (substituted into the services' command lines): "
        + ", ".join(COMPOSE_ONLY),
        width=width,
    )
    return "\n".join(lines)
