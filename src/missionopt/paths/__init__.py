"""Path layer: leg-length estimators and simultaneous-arrival coalition planners.

Estimators: ``estimators`` (straight, visgraph, ph-pso, answering clear legs from the
``freespace`` table that ``freespace_build`` makes) and ``nlp`` (ph-ipopt); planners:
``cpso`` and ``ipopt``; what they share: ``shape`` (PH leg parametrisation), ``pso``,
``casadi_ph``, ``loiter`` (holding loops, G2 repair), ``verify`` (the one path check) and
``tables`` (leg tables).

``get_estimator("ph-pso")`` and ``get_planner("cpso")`` return registered implementations;
register your own with :func:`register_estimator` / :func:`register_planner`.
"""

from __future__ import annotations

from typing import Any

from .. import registry
from ..budget import UNLIMITED, Budget
from ..faults import solver_call
from ..registry import Registration
from .base import (
    CoalitionPlan,
    CoalitionPlanner,
    Estimator,
    LegEstimate,
    LegQuery,
    MemberState,
    Planner,
    register_estimator,
    register_planner,
    spawn_seeds,
)
from .verify import PathCheck, verify_path


def estimator_info(name: str) -> Registration:
    """The registration of estimator ``name``: its factory and capabilities."""
    return registry.ESTIMATORS.get(name)


def planner_info(name: str) -> Registration:
    """The registration of planner ``name``: its factory and capabilities."""
    return registry.PLANNERS.get(name)


def get_estimator(name: str, *, budget: Budget = UNLIMITED, **options: Any) -> Estimator:
    """A fresh estimator registered as ``name``, its options checked against its schema; one
    registered with ``time_budget`` obeys ``budget``."""
    entry = registry.ESTIMATORS.get(name)
    checked = entry.check_options(options)
    if entry.time_budget:
        checked["budget"] = budget
    with solver_call("estimator", name, entry.factory):
        return entry.factory(**checked)


def get_planner(name: str, **options: Any) -> CoalitionPlanner:
    """A fresh coalition planner registered as ``name``, its options checked."""
    entry = registry.PLANNERS.get(name)
    checked = entry.check_options(options)
    with solver_call("planner", name, entry.factory):
        return entry.factory(**checked)


__all__ = [
    "CoalitionPlan",
    "CoalitionPlanner",
    "Estimator",
    "LegEstimate",
    "LegQuery",
    "MemberState",
    "PathCheck",
    "Planner",
    "estimator_info",
    "get_estimator",
    "get_planner",
    "planner_info",
    "register_estimator",
    "register_planner",
    "spawn_seeds",
    "verify_path",
]
