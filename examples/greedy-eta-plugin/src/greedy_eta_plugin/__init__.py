"""A missionopt plugin: the ``greedy-eta`` allocator and the ``detour`` estimator.

Both register with their capabilities and options when this module is imported; the
entry points in ``pyproject.toml`` point at them, so missionopt imports the module the first
time either name is asked for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from missionopt import (
    UNLIMITED,
    Allocation,
    AllocationProblem,
    AllocatorResult,
    Budget,
    LegEstimate,
    LegQuery,
    Option,
    OptionValueError,
    SolutionStatus,
    Termination,
    register_allocator,
    register_estimator,
)

ORDERS = ("value", "index")


@register_allocator("greedy-eta", options=[
    Option("order", str, "value", "serve targets by descending value or by index",
           choices=ORDERS)])
def greedy_eta(problem: AllocationProblem, *, seed: int | None = None,
               budget: Budget = UNLIMITED, order: str = "value") -> AllocatorResult:
    """Targets one by one; each takes the UAVs that can reach it earliest (from where they
    stand, when they are free) until its requirement is covered, or stays unserved. Once
    ``budget`` has expired the targets left stay unserved, its termination ``TIME_LIMIT``."""
    n, m = problem.n_uavs, problem.n_targets
    free_at = np.zeros(n)  # when each UAV is free to leave its last target
    last: list[int | None] = [None] * n
    left = problem.resources.copy()
    sequences: list[list[int]] = [[] for _ in range(n)]
    consumption: dict[int, dict[int, tuple[int, ...]]] = {}
    targets = np.argsort(-problem.value, kind="stable") if order == "value" else range(m)
    stop = Termination.OPTIMAL
    for j in map(int, targets):
        if budget.expired():
            stop = Termination.TIME_LIMIT
            break
        eta = np.array([free_at[i] + problem.travel_time(i, last[i], j) for i in range(n)])
        need, row = problem.requirement[j].copy(), {}
        for i in map(int, np.argsort(eta, kind="stable")):
            give = np.minimum(left[i], need)
            if give.any():
                row[i] = tuple(int(g) for g in give)
                need -= give
            if not (need > 0).any():
                break
        if (need > 0).any():
            continue  # not coverable by what is left: unserved
        arrival = max(eta[i] for i in row)  # members wait for each other (synchronised)
        for i, give in row.items():
            left[i] -= np.array(give)
            free_at[i], last[i] = arrival, j
            sequences[i].append(j)
        consumption[j] = row
    allocation = Allocation.from_sequences(problem, sequences, consumption)
    # It completes its construction (its own stopping rule), or is stopped by its budget,
    # with a plan it does not check: missionopt's evaluator confirms or overrules the claim.
    return AllocatorResult(allocation, "greedy-eta", termination=stop,
                           solution_status=SolutionStatus.FEASIBLE, seed=seed,
                           info={"order": order})


@dataclass
class DetourEstimator:
    """Straight-line length times ``factor``: a crude allowance for going around obstacles."""

    factor: float = 1.2
    name: str = "detour"

    def estimate_many(self, queries: Sequence[LegQuery], world: object,
                      seed: int | None = None) -> list[LegEstimate]:
        return [LegEstimate(length=self.factor * math.dist(q.start, q.goal), status="ok")
                for q in queries]


@register_estimator("detour", options=[
    Option("factor", float, 1.2, "length = factor x straight-line distance (>= 1)")])
def make_detour(factor: float = 1.2) -> DetourEstimator:
    if factor < 1:
        raise OptionValueError(f"detour: factor must be >= 1, got {factor}")
    return DetourEstimator(factor)
