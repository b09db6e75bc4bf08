"""The solve's hard deadline: one instant that every long loop checks, whoever called it.

Stage budgets (``time_limit`` arguments) are shares of a solve's ``--time-limit``; a stage that
overruns its share would still push the whole solve past the limit. ``pipeline.plan`` therefore
also sets the absolute deadline here, and the loops that can run long (every PSO iteration,
each coalition planner, the leg fill on demand) stop once it has passed, returning what they
hold. A context variable, so threads running other solves (Dask's) each have their own;
spawned workers get the parent's instant through :func:`current` (``time.monotonic`` is one
clock for all processes of a machine).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from contextvars import ContextVar

from .interrupts import check as check_interrupt

_DEADLINE: ContextVar[float | None] = ContextVar("missionopt_deadline", default=None)


@contextlib.contextmanager
def deadline_at(instant: float | None) -> Iterator[None]:
    """Within the block, :func:`passed` is true from ``instant`` (``time.monotonic``) on; an
    enclosing earlier deadline still holds. None leaves the current deadline as it is."""
    outer = _DEADLINE.get()
    effective = outer if instant is None else instant if outer is None else min(outer, instant)
    token = _DEADLINE.set(effective)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def current() -> float | None:
    """The deadline in force (``time.monotonic`` seconds), or None."""
    return _DEADLINE.get()


def passed() -> bool:
    """Whether the deadline in force (if any) has passed. Every long loop asks, so this is
    also where an interrupt that native code swallowed is raised again."""
    check_interrupt()
    instant = _DEADLINE.get()
    return instant is not None and time.monotonic() >= instant


def left() -> float | None:
    """Seconds until the deadline in force (0 once passed), or None without one."""
    instant = _DEADLINE.get()
    return None if instant is None else max(0.0, instant - time.monotonic())
