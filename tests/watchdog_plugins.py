"""Allocators that ignore their time limit, for the watchdog tests (``--plugin
watchdog_plugins``; importable by spawned workers)."""

from __future__ import annotations

import contextlib
import signal
import time

from missionopt.allocation import AllocationProblem, AllocatorResult, register_allocator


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
