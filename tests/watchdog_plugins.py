"""Allocators that ignore their time limit and a run slow after allocation, for the watchdog
tests (``--plugin watchdog_plugins``; importable by spawned workers)."""

from __future__ import annotations

import contextlib
import signal
import time
from dataclasses import dataclass

from missionopt import watchdog
from missionopt.allocation import AllocationProblem, AllocatorResult, register_allocator
from missionopt.budget import Budget


@register_allocator("test-sleepy", options=[])
def sleepy(problem: AllocationProblem, **_: object) -> AllocatorResult:
    time.sleep(3600)
    raise AssertionError("slept an hour")


@register_allocator("test-spinner", options=[])
def spinner(problem: AllocationProblem, **_: object) -> AllocatorResult:
    while True:
        with contextlib.suppress(Exception):  # a solver that swallows what it can
            sum(range(1000))


@register_allocator("test-stuck", options=[])
def stuck(problem: AllocationProblem, **_: object) -> AllocatorResult:
    # As native code that never returns to Python: the watchdog's signal cannot reach it.
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
    time.sleep(3600)
    raise AssertionError("slept an hour")


@dataclass(frozen=True)
class Run:
    """A run spec for :func:`missionopt.bench.watched.run_watched`: a key and its budget."""

    key: str
    time_limit: float


def slow_after_allocation(spec: Run) -> dict[str, object]:
    """A run whose allocator returns at once under a cap far below the run's, then plans
    paths for longer than that cap (but within the run's): the run is not an overrun."""
    watchdog.GRACE = 0.0  # this worker's allocator cap: 1.5 x its 0.1 s
    with watchdog.watched("allocator 'quick'", __name__, Budget.seconds(0.1)):
        pass
    time.sleep(3.0)  # well past the allocator's cap + KILL_AFTER, inside the run's cap
    return {"key": spec.key, "status": "feasible"}
