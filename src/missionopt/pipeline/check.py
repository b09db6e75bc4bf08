"""Checking a plan made elsewhere against a scenario's full model, with the one evaluator.

A plan is a result JSON of ``missionopt solve`` or any JSON object with ``coalitions`` (target
id -> member ids) and ``sequences`` (UAV id -> target ids); ``consumption`` (target id -> UAV
id -> amounts) is optional: without it the exact transportation problem finds one if any exists.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..allocation import Allocation, AllocationProblem, Evaluation, assign_consumption, evaluate
from ..scenario import Scenario
from .options import SolveOptions
from .stages import estimated_problem


class PlanError(ValueError):
    """A plan file that cannot be read as a plan of the scenario: ``field: problem``."""

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


@dataclass(frozen=True)
class PlanCheck:
    """The evaluator's verdict on a plan, with the leg table it was scored on."""

    problem: AllocationProblem
    allocation: Allocation
    evaluation: Evaluation
    estimator: str

    def to_json(self) -> dict[str, Any]:
        ev = self.evaluation
        return {**self.allocation.to_ids(self.problem),
                "utility": ev.utility, "objective": ev.objective,
                "mission_time": ev.mission_time,
                "arrival_times": ev.arrival_times_by_id(self.problem),
                "feasible": ev.feasible, "violations": list(ev.violations),
                "estimator": self.estimator}


def default_estimator(plan: Mapping[str, Any]) -> str:
    """The estimator a result JSON was solved with, else ``straight``."""
    solver = plan.get("solver")
    name = solver.get("estimator") if isinstance(solver, Mapping) else None
    return name if isinstance(name, str) and name else "straight"


def check_plan(scenario: Scenario, plan: Any, estimator: str | None = None,
               seed: int | None = 0) -> PlanCheck:
    """Score ``plan`` (a parsed plan JSON) on ``scenario`` with legs from ``estimator``
    (default: the plan's own, else straight); :class:`PlanError` when it is not a plan of
    this scenario."""
    if not isinstance(plan, Mapping):
        raise PlanError("", f"must be a JSON object, got {type(plan).__name__}")
    name = estimator or default_estimator(plan)
    problem = estimated_problem(scenario, SolveOptions(estimator=name, seed=seed), seed)
    allocation = read_plan(problem, plan)
    return PlanCheck(problem, allocation, evaluate(problem, allocation), name)


def read_plan(problem: AllocationProblem, plan: Mapping[str, Any]) -> Allocation:
    """The :class:`Allocation` a plan JSON describes, its ids checked against ``problem``."""
    uav = _Ids(problem.uav_ids, "UAV")
    target = _Ids(problem.target_ids, "target")
    for key in ("coalitions", "sequences"):
        if key not in plan:
            raise PlanError(key, "missing (a plan gives coalitions and sequences)")
    coalitions = {target(t, f"coalitions.{t}"): tuple(
        uav(u, f"coalitions.{t}[{n}]")
        for n, u in enumerate(_ids(members, f"coalitions.{t}")))
        for t, members in _table(plan["coalitions"], "coalitions").items()}
    sequences = [()] * problem.n_uavs
    for u, targets in _table(plan["sequences"], "sequences").items():
        sequences[uav(u, f"sequences.{u}")] = tuple(
            target(t, f"sequences.{u}[{n}]")
            for n, t in enumerate(_ids(targets, f"sequences.{u}")))
    if "consumption" in plan and plan["consumption"] is not None:
        consumption = {}
        for t, row in _table(plan["consumption"], "consumption").items():
            consumption[target(t, f"consumption.{t}")] = {
                uav(u, f"consumption.{t}.{u}"): _amounts(problem, amounts,
                                                         f"consumption.{t}.{u}")
                for u, amounts in _table(row, f"consumption.{t}").items()}
    else:
        consumption = assign_consumption(problem, coalitions) or {}
    return Allocation(coalitions=coalitions, sequences=tuple(sequences),
                      consumption=consumption,
                      unserved=tuple(j for j in range(problem.n_targets) if j not in coalitions))


class _Ids:
    """Index of an id among the problem's UAVs or targets, or a :class:`PlanError`."""

    def __init__(self, ids: tuple[str, ...], what: str) -> None:
        self.index = {ident: n for n, ident in enumerate(ids)}
        self.what = what

    def __call__(self, ident: Any, field: str) -> int:
        if not isinstance(ident, str) or ident not in self.index:
            raise PlanError(field, f"unknown {self.what} {ident!r}")
        return self.index[ident]


def _table(value: Any, field: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise PlanError(field, f"must be an object, got {type(value).__name__}")
    return value


def _ids(value: Any, field: str) -> list[Any]:
    if not isinstance(value, list):
        raise PlanError(field, f"must be a list of ids, got {type(value).__name__}")
    return value


def _amounts(problem: AllocationProblem, value: Any, field: str) -> tuple[int, ...]:
    if not isinstance(value, list) or len(value) != problem.n_types:
        raise PlanError(field, f"must list {problem.n_types} amounts")
    out = []
    for k, amount in enumerate(value):
        if (isinstance(amount, bool) or not isinstance(amount, int | float)
                or not math.isfinite(amount) or amount != int(amount) or amount < 0):
            raise PlanError(f"{field}[{k}]", f"must be a whole number >= 0, got {amount!r}")
        out.append(int(amount))
    return tuple(out)
