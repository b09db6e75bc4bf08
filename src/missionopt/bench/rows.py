"""A finished run's bench row, scored by the evaluator: one definition for every run kind."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ..results import SolutionStatus, Termination, status_word

if TYPE_CHECKING:
    from ..pipeline import MissionPlan
    from .runner import RunSpec


def scored_row(spec: RunSpec, status: str, solver_status: str, termination: Termination,
               solution_status: SolutionStatus, feasible: bool, utility: float | None,
               planned_utility: float | None, mission_time: float | None, runtime: float,
               estimate_time: float | None, bound: float | None, message: str,
               plan: Mapping[str, Any]) -> dict[str, Any]:
    """The row of a finished run; ``plan`` holds its ``coalitions`` and ``sequences`` (by
    id), kept so that a bad gap can be inspected without solving again."""
    return {**spec.base_row(), "status": status, "termination": termination,
            "solution_status": solution_status, "solver_status": solver_status,
            "feasible": feasible, "utility": utility if feasible else None,
            "planned_utility": planned_utility,
            "mission_time": mission_time if feasible else None, "runtime": runtime,
            "estimate_time": estimate_time, "solver_bound": bound, "message": message,
            "coalitions": dict(plan["coalitions"]), "sequences": dict(plan["sequences"])}


def allocation_row(spec: RunSpec, mission: MissionPlan) -> dict[str, Any]:
    """The row of a mission solved without paths (scored on the estimated legs alone): its
    ``status`` is the result JSON's (the evaluator overrules a solver that calls an
    infeasible plan optimal or feasible), while ``solver_status`` is the solver's own word."""
    result, evaluation = mission.result, mission.estimated
    return scored_row(spec, mission.status,
                      status_word(result.termination, result.solution_status),
                      result.termination, mission.solution_status, mission.feasible,
                      evaluation.utility, None, evaluation.mission_time,
                      mission.timings["allocate"], mission.timings["estimate"], result.bound,
                      result.message or "; ".join(evaluation.violations[:3]),
                      result.allocation.to_ids(mission.problem))


def mission_row(spec: RunSpec, mission: MissionPlan, runtime: float) -> dict[str, Any]:
    """The row of a solved mission (paths planned, or a dynamic scenario's initial plan):
    its status is the result JSON's."""
    data = mission.to_json()
    planned = data.get("planned") or {}
    return scored_row(spec, mission.status, mission.status, mission.termination,
                      mission.solution_status, mission.feasible, data["utility"],
                      planned.get("utility"), planned.get("mission_time", data["mission_time"]),
                      runtime, (data.get("timings") or {}).get("estimate"), data.get("bound"),
                      "; ".join(data.get("violations", [])[:3]), data)
