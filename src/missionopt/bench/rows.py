"""A finished run's bench row, scored by the evaluator: one definition for every run kind."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ..results import confirmed

if TYPE_CHECKING:
    from .runner import RunSpec


def scored_row(spec: RunSpec, solver_status: str, feasible: bool, utility: float | None,
               planned_utility: float | None, mission_time: float | None, runtime: float,
               estimate_time: float | None, bound: float | None, message: str,
               termination: str, solution_claim: str, plan: Mapping[str, Any]
               ) -> dict[str, Any]:
    """The row of a finished run; ``plan`` holds its ``coalitions`` and ``sequences`` (by
    id), kept so that a bad gap can be inspected without solving again."""
    # The evaluator overrules a solver that calls an infeasible plan optimal or feasible.
    status = solver_status
    if not feasible and solver_status in ("optimal", "feasible"):
        status = "infeasible"
    return {**spec.base_row(), "status": status, "termination": termination,
            "solution_status": str(confirmed(solution_claim, feasible)),
            "solver_status": solver_status,
            "feasible": feasible, "utility": utility if feasible else None,
            "planned_utility": planned_utility,
            "mission_time": mission_time if feasible else None, "runtime": runtime,
            "estimate_time": estimate_time, "solver_bound": bound, "message": message,
            "coalitions": dict(plan["coalitions"]), "sequences": dict(plan["sequences"])}
