"""Deterministic kill points for the fault-injection tests: `fault_point(name, key)`.

`RIDEPOOL_FAULT_POINT` (read once, at import) arms points; the process kills itself with
SIGKILL when it reaches an armed one, as `kill -9` at the worst moment would:

    name:count    the count-th time the point `name` is reached (1 = the first time)
    name@key      the first time it is reached with `key` (the batch or tick number it names)

Several, comma-separated (`a:3,b@17`): whichever comes first. Off unless set: `fault_point`
then returns at once (one test of an empty dict). Only tests set it.
"""

from __future__ import annotations

import os
import signal
import sys

ENV = "RIDEPOOL_FAULT_POINT"


def parse(value: str | None) -> dict[str, tuple[str, int]]:
    """`"a:3,b@1"` -> `{"a": (":", 3), "b": ("@", 1)}`; `ValueError` naming the variable."""
    armed: dict[str, tuple[str, int]] = {}
    for item in (value or "").split(","):
        item = item.strip()
        if not item:
            continue
        sep = "@" if "@" in item else ":"
        name, _, number = item.rpartition(sep)
        if not name or not number.isdigit() or (sep == ":" and int(number) < 1):
            raise ValueError(
                f"{ENV}={value!r}: use name:count (count >= 1) or name@key, comma-separated"
            )
        armed[name] = (sep, int(number))
    return armed


_ARMED = parse(os.environ.get(ENV))
_SEEN: dict[str, int] = {}


def fault_point(name: str, key: int | None = None) -> None:
    """Die here (SIGKILL) if `name` is armed and this is the armed reach of it."""
    if not _ARMED:
        return
    armed = _ARMED.get(name)
    if armed is None:
        return
    _SEEN[name] = seen = _SEEN.get(name, 0) + 1
    sep, number = armed
    if (sep == ":" and seen == number) or (sep == "@" and key == number):
        sys.stderr.write(f"ridepool: fault point {name}{sep}{number}: SIGKILL\n")
        sys.stderr.flush()
        os.kill(os.getpid(), signal.SIGKILL)
