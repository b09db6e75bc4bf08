"""The hierarchical planner (the paper's Figure 1): estimate -> allocate -> plan -> evaluate."""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import deadline
from ..allocation import (
    Allocation,
    AllocationProblem,
    AllocatorResult,
    Evaluation,
    LegTable,
    RoundPlan,
    allocate,
    evaluate,
)
from ..faults import check_coalition_plan, solver_call, table_legs
from ..jsonsafe import finite
from ..legs import LegsOnDemand
from ..limits import SizeLimitError, check_obstacles, check_size
from ..registry import ALLOCATORS, ESTIMATORS, NO_PLANNER, Registration, planner_registration
from ..results import Results, SolutionStatus, Termination, confirmed, relative_gap
from ..scenario import Scenario, check_scenario, scenario_to_dict, write_atomic


class SolveInputError(ValueError):
    """The solve cannot start: an unknown method name or an instance beyond a solver's
    documented size limit. Raised before any work is done."""


class SolveSizeError(SolveInputError, SizeLimitError):
    """The instance is beyond a documented size limit (``missionopt.limits``)."""


class ScenarioGeometryError(SolveInputError):
    """The scenario is valid, but its geometry rules out the path-based methods asked for
    (a UAV or target within an obstacle's safety margin, a UAV walled off from a target).
    ``field`` names the scenario field (``""`` when the problem names its own records)."""

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}" if field else problem)


def check_clearance(scenario: Scenario) -> None:
    """Every UAV and target outside the obstacles inflated by the safety margin: the paths
    layer can neither start nor end a path inside one. Every target where a UAV can turn:
    not so deep in a corner of the region that every path through it leaves the region."""
    from ..geometry import World

    world = World.from_scenario(scenario)
    radius = min(u.min_turn_radius for u in scenario.uavs)
    xy = np.array([t.position for t in scenario.targets], dtype=float)
    excess = world.corner_excess(xy, radius)
    if (excess > 1e-9).any():
        n = int(np.argmax(excess))
        raise ScenarioGeometryError(
            f"targets[{n}].position",
            f"{tuple(xy[n].tolist())} lies {excess[n]:.1f} m too deep in a corner of the region: "
            f"every path through it leaves the region (the smallest turning radius, "
            f"{radius:g} m, needs it within the circle of that radius touching both walls; "
            "move it or use --estimator straight --planner none)")
    if not scenario.obstacles:
        return
    import shapely

    margin = scenario.params.safety_margin
    shapes = [o.shape() for o in scenario.obstacles]
    for key, records in (("uavs", scenario.uavs), ("targets", scenario.targets)):
        xy = np.array([r.position for r in records], dtype=float)
        inside = world.collides(xy, respect_region=False)
        if inside.any():
            n = int(np.argmax(inside))
            k = int(np.argmin(shapely.distance(shapes, shapely.Point(xy[n]))))
            raise ScenarioGeometryError(
                f"{key}[{n}].position",
                f"{tuple(xy[n].tolist())} lies within the safety margin ({margin:g} m, "
                f"params.safety_margin) of obstacles[{k}]: no flyable path can start or end "
                "there (move it or use --estimator straight --planner none)")


def check_option_values(options: SolveOptions) -> None:
    """``TypeError`` for an option of the wrong type, ``SolveInputError`` for a bad value
    (the CLI's flags are checked the same way)."""
    if not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a SolveOptions, got {type(options).__name__}")
    for name in ("estimator", "allocator", "planner"):
        if not isinstance(getattr(options, name), str):
            raise TypeError(f"SolveOptions.{name} must be a name (str), got "
                            f"{type(getattr(options, name)).__name__}")
    for name, value, kinds in (("seed", options.seed, "an int >= 0 or None"),
                               ("jobs", options.jobs, "an int >= 1")):
        if value is None and name == "seed":
            continue
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise TypeError(f"SolveOptions.{name} must be {kinds}, got {type(value).__name__}")
    if options.seed is not None and options.seed < 0:
        raise SolveInputError(f"seed must be >= 0, got {options.seed}")
    if options.jobs < 1:
        raise SolveInputError(f"jobs must be at least 1, got {options.jobs}")
    limit = options.time_limit
    if limit is not None:
        if isinstance(limit, bool) or not isinstance(limit, int | float):
            raise TypeError(f"SolveOptions.time_limit must be seconds (a number) or None, got "
                            f"{type(limit).__name__}")
        if not (math.isfinite(limit) and limit > 0):
            raise SolveInputError(f"time_limit must be a finite number of seconds > 0 (None for "
                                  f"no limit), got {limit}")
    if not isinstance(options.follow, bool):
        raise TypeError(f"SolveOptions.follow must be a bool, got {type(options.follow).__name__}")
    if options.follow and options.planner == NO_PLANNER:
        raise SolveInputError("follow needs planned paths to fly: choose a --planner (cpso, "
                              "ipopt), not none")
    if not isinstance(options.allocator_options, Mapping):
        raise TypeError("SolveOptions.allocator_options must be a mapping, got "
                        f"{type(options.allocator_options).__name__}")


@dataclass(frozen=True)
class _Stages:
    """The registrations of a solve's estimator, allocator and planner (None: no planner)."""

    estimator: Registration
    allocator: Registration
    planner: Registration | None

    @classmethod
    def of(cls, options: SolveOptions) -> _Stages:
        return cls(ESTIMATORS.get(options.estimator), ALLOCATORS.get(options.allocator),
                   planner_registration(options.planner))


def check_options(scenario: Scenario, options: SolveOptions) -> None:
    """Refuse unknown method names, options outside their solver's schema and oversized
    instances up front."""
    check_option_values(options)
    try:
        stages = _Stages.of(options)
        stages.allocator.check_options(options.allocator_options)
        stages.estimator.check_options(options.estimator_options)
        if stages.planner is not None:
            stages.planner.check_options(options.planner_options)
        elif options.planner_options:
            raise ValueError("planner options given, but --planner is none")
        check_size(scenario, options.allocator, options.estimator, options.planner)
        if stages.estimator.table is None or stages.planner is not None:
            check_obstacles(scenario)
    except SizeLimitError as exc:
        raise SolveSizeError(str(exc)) from None
    except ValueError as exc:
        raise SolveInputError(str(exc)) from None
    if stages.estimator.table is None or stages.planner is not None:
        check_clearance(scenario)


@dataclass(frozen=True)
class SolveOptions:
    """How to solve: which estimator, allocator and planner, with what seed and budget.
    ``planner = "none"`` scores the plan on estimated lengths only."""

    estimator: str = "ph-pso"
    allocator: str = "negotiation"
    planner: str = "cpso"
    seed: int | None = 0
    time_limit: float | None = None
    follow: bool = False
    allocator_options: Mapping[str, Any] = field(default_factory=dict)
    jobs: int = 1  # worker processes for the leg table (the same table for any number)
    estimator_options: Mapping[str, Any] = field(default_factory=dict)
    planner_options: Mapping[str, Any] = field(default_factory=dict)
    # Legs on demand and the free-space table (docs/paths.md); False (or the environment
    # variable MISSIONOPT_FAST_LEGS=0) estimates the eager table of every leg up front.
    fast_legs: bool = True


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
    def status(self) -> str:
        """The allocator's status; ``infeasible`` when the plan is not, except that a solver
        stopped by its time limit before it held a feasible plan reports ``time_limit``
        (the mission itself may well be feasible)."""
        if self.feasible:
            return "time_limit" if self.out_of_time else self.result.status
        return "time_limit" if self.timed_out_without_plan else "infeasible"

    @property
    def timed_out_without_plan(self) -> bool:
        short = self.problem.shortfall()
        return (self.result.status == "time_limit" and not self.failed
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
    def termination(self) -> str:
        """Why the allocator stopped (:class:`missionopt.results.Termination`)."""
        return str(self.result.termination)

    @property
    def solution_status(self) -> SolutionStatus:
        """The allocator's claim as the evaluator (and the planner) confirm it: ``none`` for
        an infeasible mission."""
        return confirmed(self.result.solution_status, self.feasible)

    @property
    def results(self) -> Results:
        """The solve as a :class:`missionopt.results.Results`: termination, solution status,
        utility, certified bound and gap, wall and CPU seconds, the allocator's ``info``."""
        return Results(Termination(self.result.termination), self.solution_status,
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
            "termination": self.termination,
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
        if self.result.termination == Termination.INFEASIBLE and self.result.message:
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


class _Clock:
    """The solve's budget, counted from ``started`` (:meth:`now` when ``plan`` was entered,
    so that validation and solver imports are inside it)."""

    def __init__(self, time_limit: float | None,
                 started: tuple[float, float, float] | None = None) -> None:
        self.start, self.cpu_start, monotonic = started or self.now()
        self.time_limit = time_limit
        # The hard deadline (time.monotonic) every stage's loops check (missionopt.deadline).
        self.deadline = None if time_limit is None else monotonic + time_limit

    @staticmethod
    def now() -> tuple[float, float, float]:
        return time.perf_counter(), time.process_time(), time.monotonic()

    def remaining(self, share: float = 1.0) -> float | None:
        if self.time_limit is None:
            return None
        left = self.time_limit - (time.perf_counter() - self.start)
        return max(left * share, 0.05)


def fast_legs_enabled(options: SolveOptions) -> bool:
    """Whether the solve uses legs on demand and the free-space table (``fast_legs``, unless
    the environment sets MISSIONOPT_FAST_LEGS=0 to measure the eager path beside it)."""
    return options.fast_legs and os.environ.get("MISSIONOPT_FAST_LEGS", "1") != "0"


def _estimator(name: str, fast: bool, **options: Any) -> Any:
    """The estimator ``name``; one that declares a ``freespace`` option gets ``fast`` there
    unless the options set it."""
    from ..paths import get_estimator

    if ESTIMATORS.get(name).option("freespace") is not None:
        options.setdefault("freespace", fast)
    return get_estimator(name, **options)


def estimate_legs(scenario: Scenario, estimator: str, seed: int | None,
                  budget: float | None = None, jobs: int = 1,
                  options: Mapping[str, Any] | None = None, fast: bool = True) -> LegTable:
    """The leg table for ``estimator`` (with its ``options``), by ``jobs`` processes; an
    estimator registered with a ``table`` needs no geometry. With a ``budget`` (seconds) an
    estimator registered with ``time_budget`` gets a matching per-batch time limit, so results
    then depend on machine speed. ``fast`` lets an estimator with a ``freespace`` option
    (ph-pso) answer legs in clear corridors from its free-space table."""
    entry = ESTIMATORS.get(estimator)
    if entry.table is not None:
        return table_legs(entry, scenario)
    from ..limits import distinct_legs, instance_size
    from ..paths.tables import leg_table

    options = dict(options or {})
    est = _estimator(estimator, fast, **options)
    if budget is not None and entry.time_budget and "time_limit" not in options:
        batches = max(math.ceil(distinct_legs(instance_size(scenario)) / est.batch_size), 1)
        est = _estimator(estimator, fast, **options, time_limit=max(budget / batches, 0.05))
    return leg_table(scenario, est, seed=seed, jobs=jobs).table


def _reestimator(scenario: Scenario, options: SolveOptions, seed: int | None, world: Any):
    """Legs from target j to ``targets`` for UAV i leaving j with heading ``heading``; a leg
    the estimator cannot fly keeps its table value (``fallback``)."""
    from ..paths.tables import estimate_legs as estimate_queries
    from ..paths.tables import target_leg_query

    est = _estimator(options.estimator, fast_legs_enabled(options),
                     **options.estimator_options)
    cache: dict[Any, Any] = {}

    def reestimate(i: int, j: int, heading: float, targets: list[int],
                   fallback: np.ndarray) -> np.ndarray:
        tic = time.perf_counter()
        radius = scenario.uavs[i].min_turn_radius
        queries = [target_leg_query(scenario, j, k, float(heading), radius, world)
                   for k in targets]
        answers = estimate_queries(queries, est, world, seed, cache)
        reestimate.seconds += time.perf_counter() - tic  # type: ignore[attr-defined]
        return np.array([a.length if a.feasible and math.isfinite(a.length) else f
                         for a, f in zip(answers, fallback, strict=True)])

    reestimate.seconds = 0.0  # type: ignore[attr-defined]
    return reestimate


class _CoalitionPlanning:
    """Plans coalitions in flight order, keeping each UAV's pose and planned length."""

    def __init__(self, scenario: Scenario, options: SolveOptions, seed: int | None,
                 clock: _Clock, world: Any = None,
                 start_lengths: np.ndarray | None = None) -> None:
        from ..geometry import World
        from ..paths import get_planner

        self.scenario = scenario
        self.world = World.from_scenario(scenario) if world is None else world
        self.planner = get_planner(options.planner, **options.planner_options)
        backup = planner_registration(options.planner).backup  # type: ignore[union-attr]
        # The planner tried when this one finds no flyable paths (the paper's backs up others).
        self.backup = None if backup in (None, options.planner) else get_planner(backup)
        self.seed = seed
        self.clock = clock
        self.pose = {i: (u.position, u.heading) for i, u in enumerate(scenario.uavs)}
        self.start_lengths = (np.zeros(len(scenario.uavs)) if start_lengths is None
                              else np.asarray(start_lengths, dtype=float))
        self.length_before = {i: float(a) for i, a in enumerate(self.start_lengths)}
        self.plans: dict[int, Any] = {}
        # Each planned target's members' (pose, length flown) and earliest common arrival
        # when it was planned.
        self.inputs: dict[int, tuple[dict[int, Any], float]] = {}
        self.reused: list[int] = []
        self.elapsed = 0.0
        self.out_of_time = False
        self.notes: list[str] = []
        self.failed: dict[int, str] = {}
        # Legs from a target re-estimated from the UAV's real arrival heading (Algorithm 1
        # line 12 feeding later rounds); None for estimators blind to headings.
        self.reestimator: Any = None
        self.next_rows: dict[tuple[int, int | None], np.ndarray] = {}
        # With legs on demand: each planned member's arrival heading at the target, read by
        # the legs' fill instead of re-estimating whole rows.
        self.legs: Any = None
        self.arrivals: dict[tuple[int, int], float] = {}
        # The model's timing (windows, services, waits) once the problem exists; each
        # planned (or advanced) target's common arrival time, read by the waits after it.
        self.timing: AllocationProblem | None = None
        self.times: dict[int, float] = {}

    def not_before(self, j: int) -> float:
        """The earliest common arrival at j the model allows: its window's earliest time and
        t_a + gap for each wait a -> j on a target already planned (0 on the paper's model)."""
        problem = self.timing
        if problem is None or not problem.timed:
            return 0.0
        return max([float(problem.earliest[j]),
                    *(self.times[a] + gap for a, b, gap in problem.waits
                      if b == j and a in self.times)])

    def plan_target(self, j: int, coalition: tuple[int, ...], budget: float | None) -> Any:
        """The coalition's plan, or None (recorded in ``failed``) when no planner finds paths
        for all members; the members then stand at the target, heading along their approach.
        Paths that break the curvature bound or the clearance are kept (for inspection) but
        recorded in ``failed`` too: such a mission cannot be flown."""
        from ..geometry import NoPathError
        from ..paths import MemberState, spawn_seeds
        from ..paths.tables import arrival_sector

        target = self.scenario.targets[j]
        radius = max(self.scenario.uavs[i].min_turn_radius for i in coalition)
        members = [MemberState(uav=i, position=self.pose[i][0], heading=self.pose[i][1],
                               length_before=self.length_before[i],
                               speed=self.scenario.uavs[i].speed,
                               min_turn_radius=self.scenario.uavs[i].min_turn_radius)
                   for i in sorted(coalition)]  # the plan must not depend on the members' order
        seed = None if self.seed is None else spawn_seeds(self.seed + 7919 * j, 1)[0]
        self.inputs[j] = self._state(coalition, j)
        not_before = self.not_before(j)
        timed = {"not_before": not_before} if not_before > 0 else {}
        tic = time.perf_counter()
        planners = [self.planner] + ([self.backup] if self.backup is not None else [])
        unflyable = None  # the first plan whose paths exist but break curvature or clearance
        notes_before = len(self.notes)
        for planner in planners:
            if planner is not self.planner and deadline.passed():
                continue  # no time for the backup: the coalition counts as not planned
            try:
                name = str(getattr(planner, "name", type(planner).__name__))
                with solver_call("planner", name, planner):
                    plan = planner.plan(j, target.position, members, self.world,
                                        goal_sector=arrival_sector(target, self.world, radius),
                                        smooth_weight=self.scenario.params.smooth_weight,
                                        seed=seed, time_limit=budget, **timed)
                plan = check_coalition_plan(name, planner, plan, j, coalition)
                missing, message = [i for i in coalition if i not in plan.paths], plan.message
            except NoPathError as exc:  # a planner that raises instead of reporting
                missing, message = list(coalition), str(exc)
            if not missing and plan.feasible:
                break
            if missing:
                self.notes.append(f"{target.id}: {planner.name} found no flyable path for "
                                  + ", ".join(self.scenario.uavs[i].id for i in missing)
                                  + (f" ({message})" if message else ""))
            else:
                unflyable = unflyable or plan
                self.notes.append(f"{target.id}: {planner.name}'s paths are not flyable"
                                  + (f" ({message})" if message else ""))
        else:
            if deadline.passed():
                # Cut short by the deadline, not shown unflyable: scored on estimated legs.
                del self.notes[notes_before:]
                self.elapsed += time.perf_counter() - tic
                self.out_of_time = True
                return None
            self.failed[j] = "; ".join(self.notes[-len(planners):])
            if unflyable is None:
                self.elapsed += time.perf_counter() - tic
                self._stand_at(j, coalition)
                return None
            # Keep the unflyable paths in the result (to be inspected); the mission fails.
            plan = unflyable
        if j not in self.failed and planner is not self.planner:
            self.notes.append(f"{target.id}: planned by {planner.name} instead")
        self.elapsed += time.perf_counter() - tic
        self._adopt(j, coalition, plan)
        return plan

    def _state(self, coalition: tuple[int, ...], j: int) -> tuple[dict[int, Any], float]:
        return {i: (self.pose[i], self.length_before[i]) for i in coalition}, self.not_before(j)

    def _stand_at(self, j: int, coalition: tuple[int, ...]) -> None:
        """Members of a coalition nobody could fly stand at the target, heading along their
        approach."""
        target = self.scenario.targets[j].position
        for i in coalition:
            (x, y), heading = self.pose[i]
            dx, dy = target[0] - x, target[1] - y
            self.pose[i] = (target, math.atan2(dy, dx) if dx or dy else heading)

    def _adopt(self, j: int, coalition: tuple[int, ...], plan: Any) -> None:
        self.plans[j] = plan
        for i in coalition:
            self.length_before[i] += float(plan.leg_lengths[i])
            self.pose[i] = (self.scenario.targets[j].position, float(plan.arrival_headings[i]))
        self.times[j] = plan.arrival_time
        self._leave(j, coalition)

    def _leave(self, j: int, coalition: tuple[int, ...]) -> None:
        """Members loiter (fly) while they serve j: the service counts as flown before their
        next leg, which is not lengthened by it (the recursion adds the service itself)."""
        service = 0.0 if self.timing is None else float(self.timing.service[j])
        if service > 0:
            for i in coalition:
                self.length_before[i] += self.scenario.uavs[i].speed * service

    def reuse(self, earlier: _CoalitionPlanning, j: int, coalition: tuple[int, ...]) -> bool:
        """Take ``earlier``'s plan of target ``j`` when it was made for the same members
        starting from the same poses and lengths flown as now: it is then exactly what planning
        again would give. False otherwise (a coalition nobody could fly is planned again: how
        far its members got depends on the caller's estimate)."""
        plan = earlier.plans.get(j)
        state = self._state(coalition, j)
        if plan is None or set(plan.paths) != set(coalition) or earlier.inputs.get(j) != state:
            return False
        if j in earlier.failed:  # flown, but not flyable: the mission still fails on it
            self.failed[j] = earlier.failed[j]
        self.inputs[j] = state
        self._adopt(j, coalition, plan)
        self.reused.append(j)
        return True

    def advance_unplanned(self, j: int, coalition: tuple[int, ...], legs: Mapping[int, float]
                          ) -> dict[int, float]:
        """Members fly estimated ``legs`` into j to a synchronised arrival, not before the
        model allows: the lengths flown."""
        speed = {i: self.scenario.uavs[i].speed for i in coalition}
        arrival = max((self.length_before[i] + legs[i]) / speed[i] for i in coalition)
        not_before = self.not_before(j)
        if not_before > arrival:
            arrival = not_before
        grown = {i: float(speed[i] * arrival - self.length_before[i]) for i in coalition}
        for i in coalition:
            self.length_before[i] += grown[i]
        self.times[j] = arrival
        self._leave(j, coalition)
        return grown

    def estimated_leg(self, problem: AllocationProblem, i: int, previous: int | None,
                      j: int) -> float:
        """UAV i's estimated leg into j (the table's start leg less its start length)."""
        own = self.start_lengths[i] if previous is None else 0.0
        return problem.travel_time(i, previous, j) * float(problem.speed[i]) - float(own)

    def feedback(self, problem: AllocationProblem):
        """Algorithm 1 line 12. Once the budget is spent, rounds get synchronised estimates
        instead of planned paths, and the pipeline reports those coalitions as unplanned."""
        self.timing = problem

        def estimated_leg(i: int, previous: int | None, target: int) -> float:
            if self.legs is not None:
                return float(self.legs.get([(i, previous, target)])[0])
            row = self.next_rows.get((i, previous))
            if row is not None:
                return float(row[target])
            return self.estimated_leg(problem, i, previous, target)

        def hook(target: int, coalition: tuple[int, ...],
                 previous: Mapping[int, int | None]) -> dict[int, float] | RoundPlan:
            left = max(problem.n_targets - len(self.plans), 1)
            budget = self.clock.remaining(0.5 / left)
            plan = None
            if self.out_of_time or (budget is not None and (budget <= 0.05
                                                            or deadline.passed())):
                self.out_of_time = True
            else:
                plan = self.plan_target(target, tuple(coalition), budget)
            if plan is None:
                return self.advance_unplanned(target, tuple(coalition), {
                    i: estimated_leg(i, previous[i], target) for i in coalition})
            lengths = {i: float(plan.leg_lengths[i]) for i in coalition}
            if self.legs is not None:
                for i in coalition:
                    self.arrivals[(i, target)] = float(plan.arrival_headings[i])
                return RoundPlan(lengths, reposed=tuple(coalition))
            if self.reestimator is None:
                return lengths
            still_open = [k for k in range(problem.n_targets)
                          if k not in self.plans and k != target]
            next_legs = {}
            for i in coalition:
                row = problem.leg[i, target].copy()
                row[still_open] = self.reestimator(i, target, plan.arrival_headings[i],
                                                   still_open, row[still_open])
                next_legs[i] = self.next_rows[(i, target)] = row
            return RoundPlan(lengths, next_legs)

        return hook


def _heuristic_fallback(problem: AllocationProblem, stopped: AllocatorResult, fallback: str,
                        seed: int | None) -> AllocatorResult:
    """An allocator stopped by its time limit without a feasible plan: its registered
    ``fallback``'s plan (a fast heuristic) instead, keeping the stopped solver's name, bound
    and ``time_limit`` status, so that a feasible mission is never reported infeasible for
    lack of time. The stopped result when the fallback finds no feasible plan either."""
    from dataclasses import replace

    backup = allocate(problem, fallback, seed=seed)
    if not evaluate(problem, backup.allocation).feasible:
        return stopped
    message = (f"{stopped.message or 'time limit reached'}; no feasible plan of its own, so "
               f"the plan is the {fallback} heuristic's")
    return replace(stopped, allocation=backup.allocation, message=message,
                   info={**stopped.info, "fallback": fallback})


def _previous(sequence: tuple[int, ...], j: int) -> int | None:
    k = sequence.index(j)
    return sequence[k - 1] if k else None


def flight_order(allocation: Allocation, times: Mapping[int, float],
                 waits: Sequence[tuple[int, int, float]] = ()) -> list[int]:
    """Served targets in an order every member's sequence and every wait ``(before, after,
    gap)`` among them respects, earliest first."""
    order: list[int] = []
    done: set[int] = set()
    pending = sorted(allocation.coalitions, key=lambda j: (times.get(j, math.inf), j))
    after: dict[int, set[int]] = {}
    for a, b, _ in waits:
        if a in allocation.coalitions and b in allocation.coalitions:
            after.setdefault(b, set()).add(a)
    while pending:
        for j in pending:
            if after.get(j, set()) <= done and all(
                    seq.index(j) == 0 or seq[seq.index(j) - 1] in done
                    for seq in allocation.sequences if j in seq):
                order.append(j)
                done.add(j)
                pending.remove(j)
                break
        else:  # cyclic waiting: the evaluator reports it; plan the rest in time order
            order.extend(pending)
            break
    return order


def planned_problem(problem: AllocationProblem, allocation: Allocation,
                    plans: Mapping[int, Any], start_lengths: np.ndarray | None = None
                    ) -> AllocationProblem:
    """The problem with every flown leg replaced by its planned length (first legs after
    each UAV's ``start_lengths``, as in :func:`plan`)."""
    start_leg, leg = problem.start_leg.copy(), problem.leg.copy()
    own = np.zeros(problem.n_uavs) if start_lengths is None else start_lengths
    for i, seq in enumerate(allocation.sequences):
        previous: int | None = None
        for j in seq:
            plan = plans.get(j)
            if plan is not None and i in plan.leg_lengths:
                if previous is None:
                    start_leg[i, j] = own[i] + plan.leg_lengths[i]
                else:
                    leg[i, previous, j] = plan.leg_lengths[i]
            previous = j
    return problem.with_legs(start_leg, leg, estimator="planned")


def estimated_problem(scenario: Scenario, options: SolveOptions, seed: Any,
                      budget: float | None = None) -> AllocationProblem:
    """The allocation problem on ``options.estimator``'s legs (``seed``: the estimator's)."""
    from ..geometry import NoPathError

    try:
        legs = estimate_legs(scenario, options.estimator, seed, budget, options.jobs,
                             options.estimator_options, fast_legs_enabled(options))
    except NoPathError as exc:  # e.g. a UAV walled off from a target by obstacles
        raise ScenarioGeometryError("", f"estimator {options.estimator}: {exc}") from None
    return AllocationProblem.from_scenario(scenario, legs)


def export_milp(scenario: Scenario, path: str | os.PathLike[str], fmt: str = "lp",
                options: SolveOptions | None = None, **overrides: Any) -> AllocatorResult:
    """Write the allocation MILP of ``scenario`` as the exact method solves it: legs from
    ``options.estimator`` (seeded as :func:`plan` seeds it, without a time limit), the
    ``milp`` allocator's refinement run within ``options.time_limit``, then the model with
    its final breakpoints written to ``path`` (``lp`` or ``mps``). Returns that solve's
    result, whose ``bound`` and plan the file's optimum can be checked against."""
    from dataclasses import replace

    from ..allocation.milp import EXPORT_FORMATS, AllocationMILP
    from ..paths import spawn_seeds

    options = replace(options or SolveOptions(), allocator="milp", planner="none", **overrides)
    if fmt not in EXPORT_FORMATS:
        raise SolveInputError(f"unknown model format {fmt!r} "
                              f"(use {' or '.join(EXPORT_FORMATS)})")
    check_options(scenario, options)
    seeds = spawn_seeds(options.seed, 3) if options.seed is not None else [None] * 3
    started = time.perf_counter()
    # The budget covers the leg estimates too (legs after it get their visibility-graph
    # length, as in solve); the model is always built and written whole.
    stop = None if options.time_limit is None else time.monotonic() + options.time_limit
    with deadline.deadline_at(stop):
        problem = estimated_problem(scenario, options, seeds[0])
    milp = AllocationMILP(problem)
    remaining = (None if options.time_limit is None
                 else max(0.0, options.time_limit - (time.perf_counter() - started)))
    result = milp.solve(remaining, seed=seeds[1])
    milp.write(path, fmt)
    return result


def plan(scenario: Scenario, options: SolveOptions | None = None, *,
         start_lengths: Mapping[str, float] | None = None, **overrides: Any) -> MissionPlan:
    """Solve ``scenario``: estimate leg lengths, allocate, plan coalition paths, evaluate.

    ``start_lengths`` ({uav id: metres}, default 0) counts as flown before a UAV's first leg:
    its arrival times and range include them (a replan from mid-flight: the UAV is free only
    once it has flown its remaining commitments, ``docs/dynamic.md``).

    The scenario and options are validated as the CLI validates a file and its flags. Python
    warnings raised by the numerical work (numpy, shapely) are not shown: they are recorded,
    counted, in the plan's ``warnings``."""
    from dataclasses import replace

    entered = _Clock.now()
    check_scenario(scenario)
    if options is not None and not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a SolveOptions, got {type(options).__name__}")
    options = replace(options or SolveOptions(), **overrides)
    check_options(scenario, options)
    check_start_lengths(scenario, start_lengths)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mission = _plan(scenario, options, start_lengths, entered)
    counts = Counter(f"{type(w.message).__name__}: {w.message}" for w in caught
                     if isinstance(w.message, Warning))
    mission.warnings.extend(f"python warning: {text}" + (f" ({n} times)" if n > 1 else "")
                            for text, n in counts.items())
    return mission


def check_start_lengths(scenario: Scenario, start_lengths: Any) -> None:
    """Refuse ``start_lengths`` that are not {uav id: metres >= 0} for the scenario's UAVs:
    ValueError naming the key (TypeError for a value that is not a mapping)."""
    if start_lengths is None:
        return
    if not isinstance(start_lengths, Mapping):
        raise TypeError(f"start_lengths must map UAV ids to metres, got "
                        f"{type(start_lengths).__name__}")
    known = {u.id for u in scenario.uavs}
    for key, value in start_lengths.items():
        if key not in known:
            raise ValueError(f"start_lengths[{key!r}]: no UAV {key!r} in the scenario "
                             f"(UAVs: {', '.join(sorted(known))})")
        if (isinstance(value, bool) or not isinstance(value, int | float | np.integer
                                                      | np.floating)
                or not math.isfinite(value) or value < 0):
            raise ValueError(f"start_lengths[{key!r}]: must be a finite number of metres "
                             f">= 0, got {value!r}")


def _plan(scenario: Scenario, options: SolveOptions,
          start_lengths: Mapping[str, float] | None = None,
          entered: tuple[float, float, float] | None = None) -> MissionPlan:
    clock = _Clock(options.time_limit, entered)
    with deadline.deadline_at(clock.deadline):
        return _plan_within(scenario, options, clock, start_lengths)


def _plan_within(scenario: Scenario, options: SolveOptions, clock: _Clock,
                 start_lengths: Mapping[str, float] | None) -> MissionPlan:
    """``_plan`` under the solve's deadline: a stage it cuts short is recorded in
    ``out_of_time`` and its warning."""
    from ..paths import spawn_seeds

    stages = _Stages.of(options)
    seeds = spawn_seeds(options.seed, 3) if options.seed is not None else [None] * 3
    timings: dict[str, float] = {}

    own = np.array([float((start_lengths or {}).get(u.id, 0.0)) for u in scenario.uavs])
    rounds = None
    if stages.planner is not None:
        rounds = _CoalitionPlanning(scenario, options, seeds[2], clock, start_lengths=own)
    problem, lazy = _estimate(scenario, options, stages, own, rounds, seeds[0], clock, timings)
    cut_legs = deadline.passed()
    result, problem = _allocate(scenario, options, stages, problem, rounds, lazy, seeds, clock,
                                timings)
    cut_legs = cut_legs or (lazy is not None and lazy.fill.late > 0)  # type: ignore[attr-defined]
    tic = time.perf_counter()
    estimated = evaluate(problem, result.allocation)
    timings["evaluate"] = time.perf_counter() - tic
    mission = MissionPlan(scenario, options, problem, result, estimated, timings=timings,
                          on_demand=lazy)
    if cut_legs:
        mission.out_of_time = "estimate"
        mission.warnings.append(
            f"time limit: the {options.time_limit:g} s budget ran out while legs were "
            "estimated: their lengths are the best the PSO held when it stopped")
    if rounds is not None:
        _plan_paths(mission, rounds, seeds[2], clock, own)
    if not mission.feasible:
        mission.warnings.append(f"{mission.status}: {mission.reason}")
    if result.termination == Termination.TIME_LIMIT:
        mission.warnings.append("allocator stopped at its time limit: plan not proven optimal")
    if options.follow and mission.coalition_plans:
        _follow(mission)
    timings["total"] = time.perf_counter() - clock.start
    mission.cpu_time = time.process_time() - clock.cpu_start
    return mission


def _estimate(scenario: Scenario, options: SolveOptions, stages: _Stages, own: np.ndarray,
              rounds: _CoalitionPlanning | None, seed: int | None, clock: _Clock,
              timings: dict[str, float]) -> tuple[AllocationProblem, LegsOnDemand | None]:
    """The allocation problem on the estimator's leg table, and the legs on demand when the
    allocator fetches them itself (its problem then holds only their lower bounds)."""
    # Legs on demand: the rounds fetch only the legs Algorithm 1 reads, from real poses
    # (not with lengths already flown before the start, which shift the start legs).
    on_demand = (fast_legs_enabled(options) and stages.allocator.legs_on_demand
                 and stages.estimator.table is None and not own.any())
    tic = time.perf_counter()
    lazy = None
    if on_demand:
        from ..geometry import World
        from ..paths.tables import LegsFromPoses

        # One process: the batches are small, and a worker pool per batch costs more than it
        # saves (``jobs`` parallelises the eager table).
        fill = LegsFromPoses(scenario, _estimator(options.estimator, True,
                                                  **options.estimator_options),
                             World.from_scenario(scenario) if rounds is None
                             else rounds.world, seed,
                             None if rounds is None else rounds.arrivals)
        lazy = fill.on_demand()
        if rounds is not None:
            rounds.legs = lazy
        problem = AllocationProblem.from_scenario(scenario, LegTable(
            lazy.start_bound, np.broadcast_to(lazy.leg_bound, (
                len(scenario.uavs), *lazy.leg_bound.shape)), lazy.estimator))
    else:
        problem = estimated_problem(scenario, options, seed, clock.remaining(0.4))
        if own.any():
            problem = problem.with_legs(problem.start_leg + own[:, None], problem.leg)
    timings["estimate"] = time.perf_counter() - tic
    return problem, lazy


def _allocate(scenario: Scenario, options: SolveOptions, stages: _Stages,
              problem: AllocationProblem, rounds: _CoalitionPlanning | None,
              lazy: LegsOnDemand | None, seeds: list[int | None], clock: _Clock,
              timings: dict[str, float]) -> tuple[AllocatorResult, AllocationProblem]:
    """Run the allocator, with the planning hook when it takes one (Algorithm 1 line 12).
    Returns its result and the problem to score it on: for a round-planning allocator the
    legs its rounds used (fetched on demand, or re-estimated from the real arrival
    headings)."""
    from ..geometry import NoPathError

    feedback = None
    if rounds is not None and stages.allocator.takes_feedback:
        feedback = rounds.feedback(problem)
        if stages.estimator.table is None and lazy is None:
            rounds.reestimator = _reestimator(scenario, options, seeds[0], rounds.world)
    round_planned = feedback is not None and stages.allocator.round_planning
    tic = time.perf_counter()
    # A round-planning allocator is fast; its budget is enforced through the planning hook.
    # Otherwise the allocator gets 60% of what is left when paths are planned after it, and
    # all of it when they are not (docs/user-guide.md, "Time limits").
    extra = {} if lazy is None else {"legs": lazy}
    try:
        result = allocate(problem, options.allocator, seed=seeds[1],
                          time_limit=None if round_planned
                          else clock.remaining(0.6 if rounds is not None else 1.0),
                          feedback=feedback, **dict(options.allocator_options), **extra)
    except NoPathError as exc:  # a leg fetched on demand that no path reaches
        raise ScenarioGeometryError("", f"estimator {options.estimator}: {exc}") from None
    fallback = stages.allocator.fallback
    if (fallback is not None and result.status == "time_limit"
            and not evaluate(problem, result.allocation).feasible):
        result = _heuristic_fallback(problem, result, fallback, seeds[1])
    timings["allocate"] = time.perf_counter() - tic - (rounds.elapsed if rounds else 0.0)
    # Legs estimated during the rounds count as estimation, not allocation.
    reestimated = (lazy.fill.seconds if lazy is not None  # type: ignore[attr-defined]
                   else getattr(getattr(rounds, "reestimator", None), "seconds", 0.0))
    timings["estimate"] += reestimated
    timings["allocate"] -= reestimated
    if lazy is not None:
        # The legs the rounds fetched (chord bounds elsewhere, never on a flown sequence).
        fetched = lazy.table()
        problem = problem.with_legs(fetched.start_leg, fetched.leg)
    elif round_planned and rounds is not None and rounds.next_rows:
        # Score on the legs the rounds used: re-estimated from real arrival headings.
        leg = problem.leg.copy()
        for (i, j), row in rounds.next_rows.items():
            if j is not None:
                leg[i, j] = row
        problem = problem.with_legs(problem.start_leg, leg)
    return result, problem


def _plan_paths(mission: MissionPlan, rounds: _CoalitionPlanning, seed: int | None,
                clock: _Clock, own: np.ndarray) -> None:
    """Plan every coalition in flight order and score the planned legs. A coalition the
    allocator's rounds already planned from the same member states is taken as it is, so
    only coalitions that changed are replanned."""
    problem, allocation = mission.problem, mission.allocation
    order = flight_order(allocation, mission.estimated.arrival_times, problem.waits)
    planning = _CoalitionPlanning(mission.scenario, mission.options, seed, clock, rounds.world,
                                  own)
    planning.timing = problem
    planning.notes, planning.elapsed = list(rounds.notes), rounds.elapsed
    for n, j in enumerate(order):
        coalition = allocation.coalitions[j]
        if planning.out_of_time or planning.reuse(rounds, j, coalition):
            continue
        budget = clock.remaining(0.9 / max(len(order) - n, 1))
        if budget is not None and (budget <= 0.05 or deadline.passed()):
            planning.out_of_time = True  # later legs start from this one's pose
            continue
        if planning.plan_target(j, coalition, budget) is None:
            planning.advance_unplanned(j, coalition, {
                i: planning.estimated_leg(problem, i, _previous(allocation.sequences[i], j), j)
                for i in coalition})
    mission.unplanned = [j for j in order if j not in planning.plans]
    mission.reused = list(planning.reused)
    mission.failed = dict(planning.failed)
    timed_out = [j for j in mission.unplanned if j not in planning.failed]
    if timed_out:
        mission.out_of_time = mission.out_of_time or "plan"
        mission.warnings.append(
            "time limit: coalitions not planned (scored on estimated legs): "
            + ", ".join(problem.target_ids[j] for j in timed_out))
    mission.warnings.extend(dict.fromkeys(planning.notes))  # a replanned failure repeats
    mission.timings["plan"] = planning.elapsed
    mission.coalition_plans = dict(planning.plans)
    mission.member_arrivals = {j: dict(p.arrival_times) for j, p in planning.plans.items()}
    mission.planned = evaluate(planned_problem(problem, allocation, planning.plans, own),
                               allocation)
    for j, p in sorted(planning.plans.items()):
        if j not in mission.failed and (not p.synchronised or not p.feasible):
            mission.warnings.append(
                f"{problem.target_ids[j]}: coalition paths "
                f"{'not synchronised' if not p.synchronised else 'infeasible'} "
                f"(spread {p.spread * 1000:.1f} ms) {p.message}".strip())


def _follow(mission: MissionPlan) -> None:
    """Simulate path following and add the tracks."""
    from ..follow import follow_mission

    tic = time.perf_counter()
    report = follow_mission(mission)
    mission.tracks = report.tracks_json()
    mission.following = report.summary_json()
    mission.follow_report = report
    mission.timings["follow"] = time.perf_counter() - tic
