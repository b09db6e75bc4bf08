"""The solve's wall-clock budget: a start, a limit and the share of what is left each stage gets."""

from __future__ import annotations

import time


class Clock:
    """The solve's budget, counted from ``started`` (:meth:`now` when ``plan`` was entered,
    so that validation and solver imports are inside it)."""

    def __init__(self, time_limit: float | None,
                 started: tuple[float, float, float] | None = None) -> None:
        self.start, self.cpu_start, monotonic = started or self.now()
        self.time_limit = time_limit
        # The hard deadline (time.monotonic) every stage's loops check (missionopt.deadline).
        self.deadline = None if time_limit is None else monotonic + time_limit

    @staticmethod
    def now() -> tuple[float, float, float]:
        return time.perf_counter(), time.process_time(), time.monotonic()

    def remaining(self, share: float = 1.0) -> float | None:
        if self.time_limit is None:
            return None
        left = self.time_limit - (time.perf_counter() - self.start)
        return max(left * share, 0.05)
