"""Why a solver stopped and what it holds, modelled on Pyomo ``contrib.solver`` results.

``termination`` says why the solver stopped:

==================  =============================================================
``optimal``         its own stopping rule was met (an exact solver proved the optimum;
                    a heuristic completed its construction or its search converged)
``time_limit``      the time budget stopped it
``iteration_limit`` an iteration or round cap stopped it
``infeasible``      it proved or found that no plan meets the constraints
``error``           it failed
``interrupted``     the user stopped it
==================  =============================================================

``solution_status`` says what the returned plan is: ``none`` (no plan meeting the
constraints), ``feasible`` or ``optimal`` (feasible and proven optimal). A solver's claim is
overruled by the evaluator: a plan :func:`~missionopt.allocation.evaluate` finds infeasible has
solution status ``none`` whatever the solver said.

Solvers return these enums only; the one-word ``status`` of result files and bench rows
(``optimal``, ``time_limit``, ``feasible``, ``infeasible``, ``error``) is derived from them
by :func:`status_word`, where the JSON is written.

The one gap definition, used by the solvers, the pipeline and the bench:
``gap = (bound - objective) / max(|bound|, 1e-9)`` for a maximised objective and a certified
upper ``bound``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class Termination(StrEnum):
    OPTIMAL = "optimal"
    TIME_LIMIT = "time_limit"
    ITERATION_LIMIT = "iteration_limit"
    INFEASIBLE = "infeasible"
    ERROR = "error"
    INTERRUPTED = "interrupted"


class SolutionStatus(StrEnum):
    NONE = "none"
    FEASIBLE = "feasible"
    OPTIMAL = "optimal"


GAP_EPS = 1e-9


def relative_gap(bound: float | None, objective: float | None) -> float | None:
    """``(bound - objective) / max(|bound|, 1e-9)``; None when either is missing."""
    if bound is None or objective is None:
        return None
    return float((bound - objective) / max(abs(bound), GAP_EPS))


def status_word(termination: Termination, solution_status: SolutionStatus,
                has_plan: bool = True) -> str:
    """The one-word ``status`` of result files and bench rows, derived from a solve's typed
    outcome at the JSON edge (the table in docs/reliability.md). ``solution_status`` is the
    solver's claim; ``has_plan`` False when the evaluator rules its plan out (the claim of a
    feasible or optimal plan then counts for nothing)."""
    if termination is Termination.TIME_LIMIT:
        return "time_limit"
    if termination is Termination.ERROR and solution_status is SolutionStatus.NONE:
        return "error"
    if has_plan and solution_status is SolutionStatus.OPTIMAL:
        return "optimal"
    if has_plan and solution_status is SolutionStatus.FEASIBLE:
        return "feasible"
    return "infeasible"


def confirmed(claim: SolutionStatus, feasible: bool) -> SolutionStatus:
    """The solver's claimed solution status as the evaluator confirms it."""
    if not feasible:
        return SolutionStatus.NONE
    return SolutionStatus.OPTIMAL if claim is SolutionStatus.OPTIMAL else SolutionStatus.FEASIBLE


@dataclass(frozen=True)
class Results:
    """A solve's outcome: why it stopped, what it holds, its objective and certified bound
    (None where there is none), wall and CPU seconds, and solver-specific ``extra``."""

    termination: Termination
    solution_status: SolutionStatus
    incumbent_objective: float | None
    objective_bound: float | None
    wall_time: float
    cpu_time: float
    solver: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def gap(self) -> float | None:
        return relative_gap(self.objective_bound, self.incumbent_objective)
