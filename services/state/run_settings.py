"""The run's settings: every process of a run claims the ones it runs with, and refuses to run
with others (`FleetStore.claim_run`, `rules.settings_mismatch`).

The dispatcher claims its slice, batch and repositioning intervals, scenario and seed; the
repositioner worker its slice, interval, scenario and seed. Whichever starts first sets them;
the other compares the keys both name. Values are strings: floats as `repr`, ints as `str`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from services.state import rules

if TYPE_CHECKING:
    from services.state.protocol import FleetStore


class RunMismatch(ValueError):
    """A process's settings differ from the run's; the message names each key and both values."""


def seconds(value: float) -> str:
    """A time or interval as a run setting: the float's repr (`21600.0`)."""
    return repr(float(value))


def claim_or_refuse(
    store: FleetStore, mine: Mapping[str, str], *, who: str, run: str | None = None
) -> dict[str, str]:
    """The run's settings after claiming `mine`; `RunMismatch` if they differ from `mine`.

    `who` ("this worker") and `run` (its name, if known) go into the message."""
    stored = store.claim_run(mine)
    differ = rules.settings_mismatch(stored, mine, who=who)
    if differ is not None:
        name = "" if run is None else f"run {run!r}: "
        raise RunMismatch(
            f"{name}{differ} (start the {who.removeprefix('this ')} with the run's settings, or "
            "give another --run)"
        )
    return stored
