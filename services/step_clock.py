"""Step times that leave out numba's compiling and cache loading of the kernels.

A process compiles (first run) or loads from its cache (later runs) each compiled kernel the first
time it is called, i.e. inside the first assignment batch or repositioning step that needs it:
74-81 s on a first run with sampling (2 cores), 0.5-1 s warm. Counted in that step, it is the
step's maximum and says nothing about the step. The kernel modules call `install()` when they
import numba; from then on the wall time numba holds its compiler lock (its "numba:compiler_lock"
events, outermost only, by thread: compiling, loading a cached kernel, its target's set-up on the
first load) is summed, and `step_seconds` subtracts what fell inside a step from its time.
`compiled_s()` is this thread's sum, reported beside the step times (`kernel_compile_s`).

This module imports no numba: a run that never calls a kernel never installs the clock and
reads 0. Times are `time.perf_counter` read at each call (a benchmark that replaces it with a
CPU clock gets CPU seconds here too).
"""

from __future__ import annotations

import threading
import time

_state = threading.local()
_installed = False
_lock = threading.Lock()


def _depth() -> int:
    return getattr(_state, "depth", 0)


def compiled_s() -> float:
    """Seconds this thread has held numba's compiler lock so far (compiling, cache loading)."""
    return getattr(_state, "total_s", 0.0)


def step_started() -> tuple[float, float]:
    """The clock and the compile sum at a step's start, for `step_seconds`."""
    return time.perf_counter(), compiled_s()


def step_seconds(started: tuple[float, float]) -> float:
    """Wall seconds since `started` (`step_started`), less the kernel compilation inside them."""
    t0, compiled0 = started
    return max(0.0, (time.perf_counter() - t0) - (compiled_s() - compiled0))


def _on_start() -> None:
    if _depth() == 0:
        _state.started = time.perf_counter()
    _state.depth = _depth() + 1


def _on_end() -> None:
    _state.depth = _depth() - 1
    if _state.depth == 0:
        _state.total_s = compiled_s() + (time.perf_counter() - _state.started)


def install() -> None:
    """Start summing numba's compiler-lock time (once per process; the kernel modules call it)."""
    global _installed
    with _lock:
        if _installed:
            return
        from numba.core import event

        class _Clock(event.Listener):
            def on_start(self, event: object) -> None:
                _on_start()

            def on_end(self, event: object) -> None:
                _on_end()

        event.register("numba:compiler_lock", _Clock())
        _installed = True


__all__ = ["compiled_s", "install", "step_seconds", "step_started"]
