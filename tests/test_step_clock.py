"""Step times leave out numba's compiling and cache loading (services/step_clock.py)."""

from __future__ import annotations

import subprocess
import sys
import threading

import pytest
from numba.core import event

from services import step_clock


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """A hand-driven `time.perf_counter` (the step clock reads it at each call)."""
    now = [100.0]
    monkeypatch.setattr(step_clock.time, "perf_counter", lambda: now[0])
    step_clock.install()
    return now


def _hold_lock(clock: list[float], seconds: float, *, nested: bool = False) -> None:
    """numba's compiler-lock events as a compilation sends them, `seconds` long."""
    event.start_event("numba:compiler_lock")
    if nested:  # the lock is re-entrant: a kernel's callees are compiled inside its compilation
        clock[0] += seconds / 4
        event.start_event("numba:compiler_lock")
        clock[0] += seconds / 2
        event.end_event("numba:compiler_lock")
        clock[0] += seconds / 4
    else:
        clock[0] += seconds
    event.end_event("numba:compiler_lock")


def test_a_step_does_not_count_the_compiling_inside_it(clock: list[float]) -> None:
    started = step_clock.step_started()
    clock[0] += 0.25
    _hold_lock(clock, 3.0, nested=True)
    clock[0] += 0.5
    assert step_clock.step_seconds(started) == pytest.approx(0.75)


def test_compiling_before_a_step_is_not_taken_off_it(clock: list[float]) -> None:
    _hold_lock(clock, 2.0)
    started = step_clock.step_started()
    clock[0] += 1.5
    assert step_clock.step_seconds(started) == pytest.approx(1.5)


def test_another_threads_compiling_is_not_taken_off_this_threads_step(
    clock: list[float],
) -> None:
    started = step_clock.step_started()
    other = threading.Thread(target=_hold_lock, args=(clock, 2.0))
    other.start()
    other.join()
    clock[0] += 1.0  # the step took 3 s of wall time, of which another thread compiled 2
    assert step_clock.step_seconds(started) == pytest.approx(3.0)


def test_a_real_compilation_is_counted_once_the_kernels_are_imported() -> None:
    code = (
        "import numba\n"
        "import services.schedule_kernel\n"
        "from services import step_clock\n"
        "before = step_clock.compiled_s()\n"
        "numba.njit(lambda x: x + 1)(1)\n"
        "print(step_clock.compiled_s() - before)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert float(out) > 0.0
