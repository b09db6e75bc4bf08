"""A solved mission: the allocation, its estimated and planned scores, its paths, and its JSON."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

from ..allocation import (
    Allocation,
    AllocationProblem,
    AllocatorResult,
    Evaluation,
)
from ..jsonsafe import finite
from ..legs import LegsOnDemand
from ..results import (
    Results,
    SolutionStatus,
    Termination,
    confirmed,
    relative_gap,
    status_word,
)
from ..scenario import Scenario, scenario_to_dict, write_atomic
from .options import SolveOptions


@dataclass
class MissionPlan:
    """A solved mission: the allocation, its two scores, and the planned paths."""

    scenario: Scenario
    options: SolveOptions
    problem: AllocationProblem
    result: AllocatorResult
    estimated: Evaluation
    planned: Evaluation | None = None
    coalition_plans: dict[int, Any] = field(default_factory=dict)
    member_arrivals: dict[int, dict[int, float]] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    tracks: dict[str, Any] | None = None
    following: dict[str, Any] | None = None
    follow_report: Any = None  # the FollowReport behind ``following`` (not written)
    unplanned: list[int] = field(default_factory=list)
    reused: list[int] = field(default_factory=list)  # coalitions planned during the rounds
    # Targets whose coalition no planner could fly, with why: the mission is then infeasible.
    failed: dict[int, str] = field(default_factory=dict)
    cpu_time: float = 0.0  # seconds of this process's CPU over the whole solve
    # The legs fetched on demand (their fill holds the estimator and the arrival poses);
    # None when the solve estimated the eager table.
    on_demand: LegsOnDemand | None = None
    # The stage the solve's deadline (--time-limit) cut short ("" when none did).
    out_of_time: str = ""

    @property
    def allocation(self) -> Allocation:
        return self.result.allocation

    @property
    def legs_estimated(self) -> int | None:
        """Distinct legs estimated on demand (None for an eager table)."""
        return None if self.on_demand is None else len(self.on_demand.known)

    @property
    def feasible(self) -> bool:
        return self.estimated.feasible and not self.failed

    @property
    def stopped(self) -> Termination:
        """Why the solve stopped: the allocator's termination, ``time_limit`` when the
        deadline cut a stage short; for an infeasible mission ``infeasible``, except that an
        allocator stopped by its time limit before it held a feasible plan gives
        ``time_limit`` (the mission itself may well be feasible), and one that failed
        (``error``) keeps it: neither proves the mission infeasible."""
        if self.feasible:
            return Termination.TIME_LIMIT if self.out_of_time else self.result.termination
        if self.timed_out_without_plan:
            return Termination.TIME_LIMIT
        if self.result.termination is Termination.ERROR:
            return Termination.ERROR
        return Termination.INFEASIBLE

    @property
    def status(self) -> str:
        """The one-word status of the result JSON (:func:`missionopt.results.status_word`)."""
        return status_word(self.stopped, self.result.solution_status, self.feasible)

    @property
    def timed_out_without_plan(self) -> bool:
        short = self.problem.shortfall()
        return (self.result.termination is Termination.TIME_LIMIT and not self.failed
                and not short["short_types"] and not short["unservable_targets"]
                and not short["out_of_range_targets"])

    @property
    def violations(self) -> list[str]:
        """The evaluator's violations and the coalitions no planner could fly."""
        return [*self.estimated.violations, *self.failed.values()]

    @property
    def utility(self) -> float | None:
        """Eq. 6 on estimated legs; None for an infeasible mission (never a silent number)."""
        return self.estimated.utility if self.feasible else None

    @property
    def gap(self) -> float | None:
        return relative_gap(self.result.bound, self.utility)

    @property
    def termination(self) -> Termination:
        """Why the allocator stopped."""
        return self.result.termination

    @property
    def solution_status(self) -> SolutionStatus:
        """The allocator's claim as the evaluator (and the planner) confirm it: ``none`` for
        an infeasible mission."""
        return confirmed(self.result.solution_status, self.feasible)

    @property
    def results(self) -> Results:
        """The solve as a :class:`missionopt.results.Results`: termination, solution status,
        utility, certified bound and gap, wall and CPU seconds, the allocator's ``info``."""
        return Results(self.result.termination, self.solution_status,
                       self.utility, self.result.bound, self.timings.get("total", 0.0),
                       self.cpu_time, self.result.solver, dict(self.result.info))

    def paths_json(self) -> dict[str, Any]:
        """{uav id: {"legs": [{"target", "segments", "length", "arrival_time"}], "length"}}."""
        out: dict[str, Any] = {}
        problem = self.problem
        for i, uav_id in enumerate(problem.uav_ids):
            legs = []
            for j in self.allocation.sequences[i]:
                plan = self.coalition_plans.get(j)
                if plan is None or i not in plan.paths:
                    continue
                legs.append({"target": problem.target_ids[j],
                             "segments": plan.paths[i].to_list(),
                             "length": float(plan.leg_lengths[i]),
                             "arrival_time": float(plan.arrival_times[i])})
            out[uav_id] = {"legs": legs, "length": float(sum(leg["length"] for leg in legs))}
        return out

    def to_json(self) -> dict[str, Any]:
        problem, est = self.problem, self.estimated
        doc: dict[str, Any] = dict(self.allocation.to_ids(problem))
        failures = list(self.failed.values())
        doc.update({
            "utility": self.utility,
            "mission_time": est.mission_time,
            "arrival_times": est.arrival_times_by_id(problem),
            "feasible": self.feasible,
            "violations": self.violations,
            "status": self.status,
            "termination": str(self.termination),
            "solution_status": str(self.solution_status),
            "bound": self.result.bound,
            "gap": self.gap,
            "rounds": None if self.result.rounds is None else [dict(r)
                                                                for r in self.result.rounds],
            "timings": dict(self.timings),
            "estimated": _score_json(problem, est),
            "planned": None if self.planned is None else {
                **_score_json(problem, self.planned, failures),
                "member_arrival_times": {
                    problem.target_ids[j]: {problem.uav_ids[i]: t for i, t in row.items()}
                    for j, row in sorted(self.member_arrivals.items())},
                "spread": {problem.target_ids[j]: float(p.spread)
                           for j, p in sorted(self.coalition_plans.items())},
                "synchronised": all(p.synchronised for p in self.coalition_plans.values()),
                "unplanned": [problem.target_ids[j] for j in self.unplanned],
                "reused": [problem.target_ids[j] for j in self.reused],
            },
            "planned_utility": (None if self.planned is None or failures
                                else self.planned.utility),
            "paths": self.paths_json() if self.coalition_plans else {},
            "tracks": self.tracks,
            "warnings": list(self.warnings),
            "solver": {"estimator": self.options.estimator, "allocator": self.result.solver,
                       "planner": self.options.planner, "seed": self.options.seed,
                       "time_limit": self.options.time_limit, "message": self.result.message},
            "scenario": scenario_to_dict(self.scenario),
        })
        if not self.feasible:
            doc["reason"] = self.reason
        if self.following is not None:
            doc["following"] = self.following
        if "comms" in self.result.info:  # decentralised allocators: what the radios carried
            doc["comms"] = self.result.info["comms"]
        return doc

    @property
    def reason(self) -> str:
        """Why the mission is not feasible ("" when it is)."""
        if self.feasible:
            return ""
        why = _infeasibility_reason(self.problem, self.estimated, list(self.failed.values()))
        if self.result.termination is Termination.INFEASIBLE and self.result.message:
            why = f"{self.result.message}; {why}"  # the allocator says why first
        if self.timed_out_without_plan:
            return (f"allocator {self.result.solver} stopped at its time limit without a "
                    f"feasible plan ({self.result.message or 'no incumbent'}): {why}")
        return why

    def write_json(self, path: str | os.PathLike[str]) -> None:
        write_atomic(path, json.dumps(finite(self.to_json()), indent=1) + "\n")


def _score_json(problem: AllocationProblem, evaluation: Evaluation,
                failures: list[str] | None = None) -> dict[str, Any]:
    """The evaluator's score; ``failures`` (coalitions not flown) make it infeasible."""
    feasible = evaluation.feasible and not failures
    return {"utility": evaluation.utility if feasible else None,
            "objective": evaluation.objective, "mission_time": evaluation.mission_time,
            "arrival_times": evaluation.arrival_times_by_id(problem), "feasible": feasible,
            "violations": [*evaluation.violations, *(failures or [])]}


def _infeasibility_reason(problem: AllocationProblem, evaluation: Evaluation,
                          failures: list[str] | None = None) -> str:
    short = problem.shortfall()
    parts = []
    if short["short_types"]:
        parts.append("total resources short of the total requirement: " + ", ".join(
            f"type {k} by {v}" for k, v in sorted(short["short_types"].items())))
    if short["unservable_targets"]:
        parts.append("targets needing more than all UAVs hold: "
                     + ", ".join(short["unservable_targets"]))
    if short["out_of_range_targets"]:
        parts.append("targets needing more than the UAVs that can reach them within range hold: "
                     + ", ".join(short["out_of_range_targets"]))
    parts.extend(evaluation.violations)
    parts.extend(failures or [])
    return "; ".join(parts)
