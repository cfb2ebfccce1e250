"""Deterministic kill points for the fault-injection tests: `fault_point(name)`.

`RIDEPOOL_FAULT_POINT=name:count` (read once, at import) makes the process kill itself with
SIGKILL the `count`-th time it reaches the point `name` (1 = the first time): a crash at an
exact place (between a commit and its answer, say), as `kill -9` at the worst moment would be.
Several points: `a:3,b:1` (whichever comes first). Off unless set: `fault_point` then returns
at once (one global read). Only tests set it.
"""

from __future__ import annotations

import os
import signal
import sys

ENV = "RIDEPOOL_FAULT_POINT"


def _parse(value: str | None) -> dict[str, int]:
    """`"a:3,b:1"` -> `{"a": 3, "b": 1}`; `ValueError` naming the variable for a bad one."""
    if not value:
        return {}
    armed: dict[str, int] = {}
    for item in value.split(","):
        name, _, count = item.strip().rpartition(":")
        if not name or not count.isdigit() or int(count) < 1:
            raise ValueError(f"{ENV}={value!r}: use name:count (count >= 1), comma-separated")
        armed[name] = int(count)
    return armed


_ARMED = _parse(os.environ.get(ENV))
_SEEN: dict[str, int] = {}


def fault_point(name: str) -> None:
    """Die here (SIGKILL) if `name` is armed and reached for the armed count-th time."""
    if not _ARMED or name not in _ARMED:
        return
    _SEEN[name] = _SEEN.get(name, 0) + 1
    if _SEEN[name] == _ARMED[name]:
        sys.stderr.write(f"ridepool: fault point {name} #{_SEEN[name]}: SIGKILL\n")
        sys.stderr.flush()
        os.kill(os.getpid(), signal.SIGKILL)
