"""The budget every solver, estimator and planner obeys: a deadline, shares of it, criteria.

A :class:`Budget` is how long a run may go on, in the manner of ``pyvrp.stop`` and pymoo's
``Termination``: an instant on ``time.monotonic`` (None: no time limit), and stopping criteria
that compose (:class:`MaxIterations`, :class:`NoImprovement`, or any :class:`Criterion`). A
solver asks :meth:`Budget.expired` wherever it may stop, tells :meth:`Budget.update` its
incumbent once an iteration when it takes criteria, and hands a sub-run
:meth:`Budget.share` of what is left, which never ends after its parent. ``time.monotonic``
is one clock for every process of a machine, so a budget pickled into a worker keeps its
instant.

:meth:`Budget.expired` is also where an interrupt that native code swallowed (a HiGHS or
numba callback) is raised again (:func:`missionopt.interrupts.check`): every long loop asks.

A solve's ``--time-limit`` is converted once, at the edge, to a budget; :func:`stage_budget`
and :data:`SPLIT` are the one split of it between the stages, the same in ``solve``,
``bench`` and ``simulate`` (``docs/reliability.md``, "Time limits").
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from .interrupts import check as check_interrupt

Now = Callable[[], float]  # a monotonic clock in seconds (time.monotonic, or a test's)


class Criterion(Protocol):
    """A stopping criterion besides the deadline: told each iteration's incumbent (larger is
    better; None when there is none yet), and met once the run should stop."""

    def update(self, best: float | None) -> None: ...

    def met(self) -> bool: ...


class MaxIterations:
    """Met after ``limit`` iterations (calls of :meth:`update`)."""

    def __init__(self, limit: int) -> None:
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 0:
            raise ValueError(f"MaxIterations needs an int >= 0, got {limit!r}")
        self.limit, self.done = limit, 0

    def update(self, best: float | None) -> None:
        self.done += 1

    def met(self) -> bool:
        return self.done >= self.limit


class NoImprovement:
    """Met after ``iterations`` iterations in a row in which the incumbent did not grow by
    more than ``tolerance``."""

    def __init__(self, iterations: int, tolerance: float = 0.0) -> None:
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ValueError(f"NoImprovement needs an int >= 1, got {iterations!r}")
        self.iterations, self.tolerance = iterations, tolerance
        self.best, self.since = -math.inf, 0

    def update(self, best: float | None) -> None:
        if best is not None and best > self.best + self.tolerance:
            self.best, self.since = best, 0
        else:
            self.since += 1

    def met(self) -> bool:
        return self.since >= self.iterations


class Budget:
    """How long a run may go on: until ``deadline`` (``clock`` seconds; None: no time limit)
    and until any of ``criteria`` is met; a share's parent still bounds it."""

    __slots__ = ("clock", "criteria", "deadline", "parent")

    def __init__(self, deadline: float | None = None, criteria: Sequence[Criterion] = (), *,
                 clock: Now = time.monotonic, parent: Budget | None = None) -> None:
        self.deadline = deadline
        self.criteria = tuple(criteria)
        self.clock = clock
        self.parent = parent

    @classmethod
    def seconds(cls, limit: float | None, *, clock: Now = time.monotonic) -> Budget:
        """A budget of ``limit`` seconds from now (None: no time limit); ValueError unless a
        finite number >= 0."""
        if limit is None:
            return cls(clock=clock)
        if (isinstance(limit, bool) or not isinstance(limit, int | float)
                or not (math.isfinite(limit) and limit >= 0)):
            raise ValueError(f"time_limit must be a finite number of seconds >= 0 or None, "
                             f"got {limit!r}")
        return cls(clock() + float(limit), clock=clock)

    @property
    def limited(self) -> bool:
        """Whether a deadline bounds it (criteria aside)."""
        return self.deadline is not None

    def remaining(self) -> float | None:
        """Seconds until the deadline (0 once passed); None without one."""
        if self.deadline is None:
            return None
        return max(0.0, self.deadline - self.clock())

    def share(self, fraction: float) -> Budget:
        """A child budget with ``fraction`` (0 to 1) of the time left, ending no later than
        this one and expired whenever this one is (its criteria are its own)."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"a budget's share is a fraction in [0, 1], got {fraction!r}")
        left = self.remaining()
        deadline = None if left is None else self.clock() + fraction * left
        if deadline is not None and self.deadline is not None:
            deadline = min(deadline, self.deadline)
        return Budget(deadline, clock=self.clock, parent=self)

    def capped(self, seconds: float) -> Budget:
        """A child budget ending ``seconds`` from now, or when this one does if sooner."""
        deadline = self.clock() + max(0.0, seconds)
        if self.deadline is not None:
            deadline = min(deadline, self.deadline)
        return Budget(deadline, clock=self.clock, parent=self)

    def until(self, *criteria: Criterion) -> Budget:
        """This budget with ``criteria`` as well: expired when it is or any of them is met."""
        return Budget(self.deadline, criteria, clock=self.clock, parent=self)

    def update(self, best: float | None = None) -> None:
        """One iteration is done, with incumbent ``best``: told to every criterion."""
        for criterion in self.criteria:
            criterion.update(best)

    def expired(self) -> bool:
        """Whether the run must stop: the deadline passed or a criterion (here or in a
        parent) is met. Raises an interrupt that native code swallowed."""
        check_interrupt()
        budget: Budget | None = self
        while budget is not None:
            if budget.deadline is not None and budget.clock() >= budget.deadline:
                return True
            if any(c.met() for c in budget.criteria):
                return True
            budget = budget.parent
        return False

    def __repr__(self) -> str:
        left = self.remaining()
        return ("Budget(no time limit)" if left is None else f"Budget({left:.3f} s left)") + (
            f" with {len(self.criteria)} criteria" if self.criteria else "")

    def __reduce__(self) -> tuple[object, ...]:
        # Into a worker process: the instant and the clock; criteria count this process's loop.
        return (_restored, (self.deadline, self.clock))


def _restored(deadline: float | None, clock: Now) -> Budget:
    return Budget(deadline, clock=clock)


UNLIMITED = Budget()  # no deadline and no criteria: never expires


@dataclass(frozen=True)
class Split:
    """The one split of a solve's budget between its stages (fractions of what is left when
    the stage starts). ``estimate``: the eager leg table (estimators that take a budget).
    ``allocate``: the allocator when paths are planned after it (all that is left when not;
    an allocator that plans coalitions in its rounds is bounded by ``rounds`` instead).
    ``rounds``: each coalition planned inside the allocator's rounds, spread over the targets
    not yet planned. ``plan``: each coalition planned after allocation, spread over those not
    yet planned. ``retime``: a replan's re-timings of the coalitions it keeps, together (each
    spread over those not yet re-timed, as ``plan``); the replan's residual solve gets what
    they leave of its one budget. ``fallback``: the fallback heuristic of an allocator stopped
    without a feasible plan gets this fraction of the whole limit, even past the deadline (it
    is fast; a feasible mission is not reported infeasible for lack of time). ``least``:
    seconds below which a coalition is not started at all (counted out of time)."""

    estimate: float = 0.4
    allocate: float = 0.6
    rounds: float = 0.5
    plan: float = 0.9
    retime: float = 0.5
    fallback: float = 0.1
    least: float = 0.05


SPLIT = Split()


def stage_budget(budget: Budget, stage: str, *, planned: bool = False, left: int = 1,
                 limit: float | None = None) -> Budget:
    """The share of ``budget`` that ``stage`` (``estimate``, ``allocate``, ``rounds``,
    ``plan``, ``retime`` or ``fallback``) gets under :data:`SPLIT`: ``planned`` when paths
    are planned after allocation, ``left`` the coalitions still to plan, ``limit`` the
    solve's whole ``--time-limit`` (seconds; for the fallback)."""
    if stage == "estimate":
        return budget.share(SPLIT.estimate)
    if stage == "allocate":
        return budget.share(SPLIT.allocate if planned else 1.0)
    if stage == "retime":
        return budget.share(SPLIT.retime)
    if stage in ("rounds", "plan"):
        return budget.share(getattr(SPLIT, stage) / max(left, 1))
    if stage == "fallback":
        return Budget.seconds(None if limit is None else SPLIT.fallback * limit,
                              clock=budget.clock)
    raise ValueError(f"no stage {stage!r} in a solve's budget split")


def too_short(budget: Budget) -> bool:
    """Whether a coalition's share is too short to start planning it (or the solve's
    deadline passed): that coalition counts as out of time."""
    left = budget.remaining()
    return (left is not None and left <= SPLIT.least) or budget.expired()
