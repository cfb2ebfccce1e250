"""Process-wide settings for ridepool's commands (set once, at start-up, by the entry points).

`tune_gc`: Python's cyclic collector runs a young-generation pass every 700 new container
objects by default, and each full pass walks every live object, the loaded scenario included. A
60 s batch allocates tens of thousands of short-lived objects (bundles, schedules, records), so the
defaults spend a noticeable share of a run collecting. Measured with
`python benchmarks/bench_replay.py --start 16h --end 18h --repositioning react` on a 2-core
machine: the embedded run 1.09 -> 1.02 s and the replay through the services 2.46 -> 2.20 s with
`GC_THRESHOLDS`. Nothing ridepool computes depends on when garbage is collected.
"""

from __future__ import annotations

import gc

GC_THRESHOLDS = (50_000, 20, 100)
"""(young, middle, old) thresholds of `gc.set_threshold`; the default is (700, 10, 10)."""


def tune_gc() -> None:
    """Collect cyclic garbage less often (see the module docstring)."""
    gc.set_threshold(*GC_THRESHOLDS)
