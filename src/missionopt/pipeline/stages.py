"""The hierarchical planner (the paper's Figure 1): estimate -> allocate -> plan -> evaluate.

:func:`plan` is the one orchestration path: ``solve``, every bench row and every plan and
replan of ``simulate`` go through it, so a ``--time-limit`` is split between the stages one
way everywhere (:func:`missionopt.budget.stage_budget`, ``docs/reliability.md``)."""

from __future__ import annotations

import math
import time
import warnings
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..allocation import (
    Allocation,
    AllocationProblem,
    AllocatorResult,
    LegTable,
    allocate,
    evaluate,
)
from ..budget import UNLIMITED, Budget, stage_budget, too_short
from ..faults import table_legs
from ..legs import LegsOnDemand
from ..registry import ESTIMATORS
from ..results import SolutionStatus, Termination
from ..scenario import Scenario, check_scenario
from .coalitions import CoalitionPlanning
from .mission import MissionPlan
from .options import (
    ScenarioGeometryError,
    SolveOptions,
    Stages,
    check_options,
    check_start_lengths,
    fast_legs_enabled,
)


def _estimator(name: str, fast: bool, budget: Budget, **options: Any) -> Any:
    """The estimator ``name``; one registered with ``freespace`` gets ``fast`` there unless
    the options set it, one registered with ``time_budget`` gets ``budget``."""
    from ..paths import get_estimator

    if ESTIMATORS.get(name).freespace:
        options.setdefault("freespace", fast)
    return get_estimator(name, budget=budget, **options)


def estimate_legs(scenario: Scenario, estimator: str, seed: int | None,
                  budget: Budget = UNLIMITED, jobs: int = 1,
                  options: Mapping[str, Any] | None = None, fast: bool = True) -> LegTable:
    """The leg table for ``estimator`` (with its ``options``), by ``jobs`` processes; an
    estimator registered with a ``table`` needs no geometry. An estimator registered with
    ``time_budget`` obeys ``budget``, so results then depend on machine speed when it has a
    deadline. ``fast`` lets an estimator registered with ``freespace`` (ph-pso) answer legs
    in clear corridors from its free-space table."""
    entry = ESTIMATORS.get(estimator)
    if entry.table is not None:
        return table_legs(entry, scenario)
    from ..paths.tables import leg_table

    est = _estimator(estimator, fast, budget, **dict(options or {}))
    return leg_table(scenario, est, seed=seed, jobs=jobs, budget=budget).table


def _reestimator(scenario: Scenario, options: SolveOptions, seed: int | None, world: Any,
                 budget: Budget):
    """Legs from target j to ``targets`` for UAV i leaving j with heading ``heading``; a leg
    the estimator cannot fly keeps its table value (``fallback``)."""
    from ..paths.tables import estimate_legs as estimate_queries
    from ..paths.tables import target_leg_query

    est = _estimator(options.estimator, fast_legs_enabled(options), budget,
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


def _heuristic_fallback(problem: AllocationProblem, stopped: AllocatorResult, fallback: str,
                        seed: int | None, budget: Budget) -> AllocatorResult:
    """An allocator stopped by its time limit without a feasible plan: its registered
    ``fallback``'s plan (a fast heuristic, under ``budget``) instead, keeping the stopped
    solver's name, bound and ``time_limit`` status, so that a feasible mission is never
    reported infeasible for lack of time. The stopped result when the fallback finds no
    feasible plan either."""
    from dataclasses import replace

    backup = allocate(problem, fallback, seed=seed, budget=budget)
    if not evaluate(problem, backup.allocation).feasible:
        return stopped
    message = (f"{stopped.message or 'time limit reached'}; no feasible plan of its own, so "
               f"the plan is the {fallback} heuristic's")
    return replace(stopped, allocation=backup.allocation,
                   solution_status=SolutionStatus.FEASIBLE, message=message,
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
                      budget: Budget = UNLIMITED) -> AllocationProblem:
    """The allocation problem on ``options.estimator``'s legs (``seed``: the estimator's)."""
    entry = ESTIMATORS.get(options.estimator)
    if entry.table is not None:  # no geometry: nothing to import for it (bench rows)
        return AllocationProblem.from_scenario(scenario, table_legs(entry, scenario))
    from ..geometry import NoPathError

    try:
        legs = estimate_legs(scenario, options.estimator, seed, budget, options.jobs,
                             options.estimator_options, fast_legs_enabled(options))
    except NoPathError as exc:  # e.g. a UAV walled off from a target by obstacles
        raise ScenarioGeometryError("", f"estimator {options.estimator}: {exc}") from None
    return AllocationProblem.from_scenario(scenario, legs)


def plan(scenario: Scenario, options: SolveOptions | None = None, *,
         start_lengths: Mapping[str, float] | None = None,
         seeds: Sequence[int | None] | None = None, budget: Budget | None = None,
         **overrides: Any) -> MissionPlan:
    """Solve ``scenario``: estimate leg lengths, allocate, plan coalition paths, evaluate,
    within ``options.time_limit`` seconds from the call (or within ``budget`` when given: a
    replan's, shared with its re-timings), split between the stages by
    :func:`missionopt.budget.stage_budget`.

    ``start_lengths`` ({uav id: metres}, default 0) counts as flown before a UAV's first leg:
    its arrival times and range include them (a replan from mid-flight: the UAV is free only
    once it has flown its remaining commitments, ``docs/dynamic.md``). ``seeds`` (estimator,
    allocator, planner) replaces the three spawned from ``options.seed`` (the bench's rows
    without a planner keep their solver's own run seed).

    The scenario and options are validated as the CLI validates a file and its flags. Python
    warnings raised by the numerical work (numpy, shapely) are not shown: they are recorded,
    counted, in the plan's ``warnings``."""
    from dataclasses import replace

    entered = _Started.now()
    check_scenario(scenario)
    if options is not None and not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a SolveOptions, got {type(options).__name__}")
    options = replace(options or SolveOptions(), **overrides)
    check_options(scenario, options)
    check_start_lengths(scenario, start_lengths)
    if seeds is not None and len(seeds) != 3:
        raise ValueError(f"seeds are three (estimator, allocator, planner), got {len(seeds)}")
    if budget is None:  # the limit counts from the call: validation and imports inside it
        budget = Budget(None if options.time_limit is None
                        else entered.monotonic + options.time_limit)
    elif not isinstance(budget, Budget):
        raise TypeError(f"budget must be a Budget, got {type(budget).__name__}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mission = _plan(scenario, options, budget, entered, start_lengths, seeds)
    counts = Counter(f"{type(w.message).__name__}: {w.message}" for w in caught
                     if isinstance(w.message, Warning))
    mission.warnings.extend(f"python warning: {text}" + (f" ({n} times)" if n > 1 else "")
                            for text, n in counts.items())
    return mission


@dataclass(frozen=True)
class _Started:
    """When :func:`plan` was entered: wall (perf_counter), processor and monotonic time."""

    wall: float
    cpu: float
    monotonic: float

    @classmethod
    def now(cls) -> _Started:
        return cls(time.perf_counter(), time.process_time(), time.monotonic())


def _plan(scenario: Scenario, options: SolveOptions, budget: Budget, entered: _Started,
          start_lengths: Mapping[str, float] | None,
          given_seeds: Sequence[int | None] | None) -> MissionPlan:
    """The stages under the solve's ``budget``: a stage it cuts short is recorded in
    ``out_of_time`` and its warning."""
    stages = Stages.of(options)
    if given_seeds is not None:
        seeds = list(given_seeds)
    else:
        from ..paths import spawn_seeds

        seeds = spawn_seeds(options.seed, 3) if options.seed is not None else [None] * 3
    timings: dict[str, float] = {}

    own = np.array([float((start_lengths or {}).get(u.id, 0.0)) for u in scenario.uavs])
    rounds = None
    if stages.planner is not None:
        rounds = CoalitionPlanning(scenario, options, seeds[2], budget, start_lengths=own)
    problem, lazy = _estimate(scenario, options, stages, own, rounds, seeds[0], budget,
                              timings)
    cut_legs = budget.expired()
    result, problem = _allocate(scenario, options, stages, problem, rounds, lazy, seeds, budget,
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
        _plan_paths(mission, rounds, seeds[2], budget, own)
    if not mission.feasible:
        mission.warnings.append(f"{mission.status}: {mission.reason}")
    if result.termination is Termination.TIME_LIMIT:
        mission.warnings.append("allocator stopped at its time limit: plan not proven optimal")
    if options.follow and mission.coalition_plans:
        _follow(mission)
    timings["total"] = time.perf_counter() - entered.wall
    mission.cpu_time = time.process_time() - entered.cpu
    return mission


def _estimate(scenario: Scenario, options: SolveOptions, stages: Stages, own: np.ndarray,
              rounds: CoalitionPlanning | None, seed: int | None, budget: Budget,
              timings: dict[str, float]) -> tuple[AllocationProblem, LegsOnDemand | None]:
    """The allocation problem on the estimator's leg table, and the legs on demand when the
    allocator fetches them itself (its problem then holds only their lower bounds)."""
    # Legs on demand: the rounds fetch only the legs Algorithm 1 reads, from real poses
    # (not with lengths already flown before the start, which shift the start legs).
    hook = stages.allocator.hook
    on_demand = (fast_legs_enabled(options) and hook is not None and hook.legs_on_demand
                 and stages.estimator.table is None and not own.any())
    tic = time.perf_counter()
    lazy = None
    if on_demand:
        from ..geometry import World
        from ..paths.tables import LegsFromPoses

        # One process: the batches are small, and a worker pool per batch costs more than it
        # saves (``jobs`` parallelises the eager table).
        fill = LegsFromPoses(scenario, _estimator(options.estimator, True, budget,
                                                  **options.estimator_options),
                             World.from_scenario(scenario) if rounds is None
                             else rounds.world, seed,
                             None if rounds is None else rounds.arrivals, budget=budget)
        lazy = fill.on_demand()
        if rounds is not None:
            rounds.legs = lazy
        problem = AllocationProblem.from_scenario(scenario, LegTable(
            lazy.start_bound, np.broadcast_to(lazy.leg_bound, (
                len(scenario.uavs), *lazy.leg_bound.shape)), lazy.estimator))
    else:
        problem = estimated_problem(scenario, options, seed, stage_budget(budget, "estimate"))
        if own.any():
            problem = problem.with_legs(problem.start_leg + own[:, None], problem.leg)
    timings["estimate"] = time.perf_counter() - tic
    return problem, lazy


def _allocate(scenario: Scenario, options: SolveOptions, stages: Stages,
              problem: AllocationProblem, rounds: CoalitionPlanning | None,
              lazy: LegsOnDemand | None, seeds: list[int | None], budget: Budget,
              timings: dict[str, float]) -> tuple[AllocatorResult, AllocationProblem]:
    """Run the allocator, with the planning hook when it takes one (Algorithm 1 line 12).
    Returns its result and the problem to score it on: for an allocator whose round hook runs
    every round (``RoundHook.every_round``) the legs its rounds used (fetched on demand, or
    re-estimated from the real arrival headings)."""
    unreachable: tuple[type[Exception], ...] = ()
    if lazy is not None:  # a leg fetched on demand may have no path
        from ..geometry import NoPathError

        unreachable = (NoPathError,)
    feedback, hook = None, stages.allocator.hook
    if rounds is not None and hook is not None:
        feedback = rounds.feedback(problem)
        if stages.estimator.table is None and lazy is None:
            rounds.reestimator = _reestimator(scenario, options, seeds[0], rounds.world,
                                              budget)
    round_planned = feedback is not None and hook is not None and hook.every_round
    tic = time.perf_counter()
    # An allocator planning every round is fast; its budget is enforced through the hook.
    # Otherwise the allocator gets its share of what is left (missionopt.budget.SPLIT).
    extra = {} if lazy is None else {"legs": lazy}
    try:
        result = allocate(problem, options.allocator, seed=seeds[1],
                          budget=UNLIMITED if round_planned
                          else stage_budget(budget, "allocate", planned=rounds is not None),
                          feedback=feedback, **dict(options.allocator_options), **extra)
    except unreachable as exc:
        raise ScenarioGeometryError("", f"estimator {options.estimator}: {exc}") from None
    fallback = stages.allocator.fallback
    if (fallback is not None and result.termination is Termination.TIME_LIMIT
            and not evaluate(problem, result.allocation).feasible):
        result = _heuristic_fallback(problem, result, fallback, seeds[1],
                                     stage_budget(budget, "fallback",
                                                  limit=options.time_limit))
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


def _plan_paths(mission: MissionPlan, rounds: CoalitionPlanning, seed: int | None,
                budget: Budget, own: np.ndarray) -> None:
    """Plan every coalition in flight order and score the planned legs. A coalition the
    allocator's rounds already planned from the same member states is taken as it is, so
    only coalitions that changed are replanned."""
    problem, allocation = mission.problem, mission.allocation
    order = flight_order(allocation, mission.estimated.arrival_times, problem.waits)
    planning = CoalitionPlanning(mission.scenario, mission.options, seed, budget, rounds.world,
                                  own)
    planning.timing = problem
    planning.notes, planning.elapsed = list(rounds.notes), rounds.elapsed
    for n, j in enumerate(order):
        coalition = allocation.coalitions[j]
        if planning.out_of_time or planning.reuse(rounds, j, coalition):
            continue
        share = stage_budget(budget, "plan", left=len(order) - n)
        if too_short(share):
            planning.out_of_time = True  # later legs start from this one's pose
            continue
        if planning.plan_target(j, coalition, share) is None:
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
