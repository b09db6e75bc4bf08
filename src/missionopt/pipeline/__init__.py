"""The hierarchical planner: ``plan(scenario, SolveOptions(...)) -> MissionPlan``.

``options`` (what a solve is asked, checked before any work),
``stages`` (estimate -> allocate -> plan -> evaluate), ``coalitions`` (path planning in the
rounds), ``mission`` (the result and its JSON), ``export`` (the MILP to a file), ``check``
(a plan made elsewhere), ``report`` (the terminal summary), ``result`` (reading a result JSON).
"""

from .export import ExportTimeLimit, export_milp
from .mission import MissionPlan
from .options import (
    ScenarioGeometryError,
    SolveInputError,
    SolveOptions,
    check_clearance,
    check_options,
)
from .report import summary_text
from .stages import estimate_legs, estimated_problem, flight_order, plan, planned_problem

__all__ = ["ExportTimeLimit", "MissionPlan", "ScenarioGeometryError", "SolveInputError",
           "SolveOptions", "check_clearance", "check_options", "estimate_legs",
           "estimated_problem", "export_milp", "flight_order", "plan", "planned_problem",
           "summary_text"]
