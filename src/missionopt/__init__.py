"""missionopt: multi-UAV coalition mission planning (Yan, Zhu, Zhou, Chu) and beyond.

scenario -> estimate -> allocate -> plan -> evaluate. What users import lives here::

    from missionopt import load_scenario, plan, SolveOptions
    mission = plan(load_scenario("models/paper_5_1.toml"), SolveOptions(allocator="milp"))

Everything else is a submodule reached for on purpose (``missionopt.allocation.milp``,
``missionopt.paths.tables``, ...). Names are imported on first use, so ``import missionopt``
stays cheap.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

from .scenario import Scenario, ScenarioError, load_scenario, save_scenario

try:
    __version__ = version("missionopt")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

# name -> the submodule that defines it, imported when the name is first used
_LAZY = {
    **dict.fromkeys(("plan", "SolveOptions", "MissionPlan", "SolveInputError"),
                    "missionopt.pipeline"),
    **dict.fromkeys(("allocate", "evaluate", "Allocation", "AllocationProblem", "Allocator",
                     "AllocatorResult", "Evaluation", "RoundFeedback", "RoundPlan",
                     "register_allocator", "Constraint", "PlanView", "UnsupportedModel"),
                    "missionopt.allocation"),
    **dict.fromkeys(("register_estimator", "register_planner", "Estimator", "Planner",
                     "CoalitionPlan", "LegEstimate", "LegQuery", "MemberState"),
                    "missionopt.paths"),
    **dict.fromkeys(("Results", "Termination", "SolutionStatus", "relative_gap"),
                    "missionopt.results"),
    **dict.fromkeys(("Option", "OptionValueError", "Registration", "RoundHook", "SizeLimit",
                     "load_plugin"), "missionopt.registry"),
    "SolverFault": "missionopt.faults",
    **dict.fromkeys(("BenchOptions", "run_bench"), "missionopt.bench"),
    "LegTable": "missionopt.legs",
    **dict.fromkeys(("Budget", "MaxIterations", "NoImprovement", "UNLIMITED"),
                    "missionopt.budget"),
}

if TYPE_CHECKING:
    from .allocation import (
        Allocation,
        AllocationProblem,
        Allocator,
        AllocatorResult,
        Constraint,
        Evaluation,
        PlanView,
        RoundFeedback,
        RoundPlan,
        UnsupportedModel,
        allocate,
        evaluate,
        register_allocator,
    )
    from .bench import BenchOptions, run_bench
    from .budget import UNLIMITED, Budget, MaxIterations, NoImprovement
    from .faults import SolverFault
    from .legs import LegTable
    from .paths import (
        CoalitionPlan,
        Estimator,
        LegEstimate,
        LegQuery,
        MemberState,
        Planner,
        register_estimator,
        register_planner,
    )
    from .pipeline import MissionPlan, SolveInputError, SolveOptions, plan
    from .registry import (
        Option,
        OptionValueError,
        Registration,
        RoundHook,
        SizeLimit,
        load_plugin,
    )
    from .results import Results, SolutionStatus, Termination, relative_gap


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'missionopt' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    "UNLIMITED",
    "Allocation",
    "AllocationProblem",
    "Allocator",
    "AllocatorResult",
    "BenchOptions",
    "Budget",
    "CoalitionPlan",
    "Constraint",
    "Estimator",
    "Evaluation",
    "LegEstimate",
    "LegQuery",
    "LegTable",
    "MaxIterations",
    "MemberState",
    "MissionPlan",
    "NoImprovement",
    "Option",
    "OptionValueError",
    "PlanView",
    "Planner",
    "Registration",
    "Results",
    "RoundFeedback",
    "RoundHook",
    "RoundPlan",
    "Scenario",
    "ScenarioError",
    "SizeLimit",
    "SolutionStatus",
    "SolveInputError",
    "SolveOptions",
    "SolverFault",
    "Termination",
    "UnsupportedModel",
    "__version__",
    "allocate",
    "evaluate",
    "load_plugin",
    "load_scenario",
    "plan",
    "register_allocator",
    "register_estimator",
    "register_planner",
    "relative_gap",
    "run_bench",
    "save_scenario",
]
