"""Task allocation: the problem (a table of leg lengths), the one evaluator, and allocators.

``allocate(problem, "negotiation")`` runs a registered allocator; register your own with
:func:`register_allocator`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import registry
from ..budget import Budget
from ..faults import check_allocator_result, solver_call
from ..legs import LegsOnDemand
from ..registry import Registration
from ..watchdog import watched
from .constraints import (
    Constraint,
    Forbid,
    MaxCoalition,
    MaxTargets,
    PlanView,
    Precedence,
    Require,
    UnsupportedModel,
    refuse_unhonoured,
)
from .evaluate import Evaluation, arrival_times, evaluate
from .problem import (
    Allocation,
    AllocationProblem,
    Allocator,
    AllocatorResult,
    LegTable,
    RoundFeedback,
    RoundPlan,
    assign_consumption,
    register_allocator,
    straight_legs,
)
from .scoring import Scorer, term_utility


def allocator_names() -> list[str]:
    """Names accepted by :func:`allocate`: built-in ones that are present, user ones and
    plugins' entry points."""
    return registry.ALLOCATORS.names()


def allocator_info(name: str) -> Registration:
    """The registration of allocator ``name``: its function and capabilities."""
    return registry.ALLOCATORS.get(name)


def get_allocator(name: str) -> Allocator:
    return registry.ALLOCATORS.get(name).factory


def allocate(problem: AllocationProblem, name: str, *, seed: int | None = None,
             budget: Budget | None = None, time_limit: float | None = None,
             feedback: RoundFeedback | None = None, legs: LegsOnDemand | None = None,
             **options: Any) -> AllocatorResult:
    """Run the allocator registered as ``name`` on ``problem`` under ``budget``
    (:class:`missionopt.budget.Budget`; none: no limit), or, for convenience, a budget of
    ``time_limit`` seconds from now (None or a finite number >= 0; 0: stop at the first
    check), never both. ``options`` are checked against its options schema first.
    ``feedback`` (the coalition planner's hook) goes only to an allocator registered with a
    ``hook``, ``legs`` (legs on demand) only to one whose hook has ``legs_on_demand``;
    ``seed`` is None or an int >= 0."""
    if not isinstance(problem, AllocationProblem):
        raise TypeError(f"expected an AllocationProblem, got {type(problem).__name__}")
    if not isinstance(name, str):
        raise TypeError(f"the allocator is named by a str, got {type(name).__name__}")
    if budget is not None and time_limit is not None:
        raise ValueError("give allocate a budget or a time_limit, not both")
    if budget is not None and not isinstance(budget, Budget):
        raise TypeError(f"budget must be a missionopt.budget.Budget, got "
                        f"{type(budget).__name__}")
    if budget is None:
        budget = Budget.seconds(time_limit)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                             or seed < 0):
        raise ValueError(f"seed must be an int >= 0 or None, got {seed!r}")
    entry = registry.ALLOCATORS.get(name)
    refuse_unhonoured(problem, name, entry.honours)
    checked = entry.check_options(options)
    if entry.hook is not None:
        checked["feedback"] = feedback
    elif feedback is not None:
        raise ValueError(f"allocator {name!r} takes no round hook (registered without hook)")
    if legs is not None:
        if entry.hook is None or not entry.hook.legs_on_demand:
            raise ValueError(f"allocator {name!r} does not take legs on demand")
        checked["legs"] = legs
    # What the solver returns is checked here, where it comes back into missionopt; past its
    # budget plus a grace, the watchdog stops it (missionopt.watchdog).
    with watched(f"allocator {name!r}", getattr(entry.factory, "__module__", "?"), budget), \
            solver_call("allocator", name, entry.factory):
        result = entry.factory(problem, seed=seed, budget=budget, **checked)
    return check_allocator_result(name, entry.factory, result, problem.n_uavs,
                                  problem.n_targets)


__all__ = [
    "Allocation",
    "AllocationProblem",
    "Allocator",
    "AllocatorResult",
    "Constraint",
    "Evaluation",
    "Forbid",
    "LegTable",
    "MaxCoalition",
    "MaxTargets",
    "PlanView",
    "Precedence",
    "Require",
    "RoundFeedback",
    "RoundPlan",
    "Scorer",
    "UnsupportedModel",
    "allocate",
    "allocator_info",
    "allocator_names",
    "arrival_times",
    "assign_consumption",
    "evaluate",
    "get_allocator",
    "register_allocator",
    "straight_legs",
    "term_utility",
]
