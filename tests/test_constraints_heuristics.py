"""The heuristic allocators beyond the paper's model: windows, services, precedences and rules.

Property: no allocator ever returns a plan the evaluator rejects; it returns a feasible plan, an
infeasible status, or refuses the model (UnsupportedModel). Then one test per rule that the
negotiation honours it where the paper's Algorithm 2 would not.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from missionopt.allocation import (
    AllocationProblem,
    Constraint,
    Forbid,
    MaxCoalition,
    MaxTargets,
    Precedence,
    Require,
    UnsupportedModel,
    allocate,
    evaluate,
)
from missionopt.allocation.negotiation import best_coalition
from missionopt.allocation.rounds import target_rules
from missionopt.allocation.scoring import term_utility
from missionopt.budget import UNLIMITED
from missionopt.legs import LegsOnDemand
from missionopt.limits import SizeLimitError
from missionopt.pipeline.stages import _heuristic_fallback
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import load_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"

# Each allocator with options keeping it fast on 3-5 UAVs x 3-6 targets.
ALLOCATORS: dict[str, dict] = {
    "negotiation": {},
    "welfare": {},
    "lns": {"time_limit": 0.3, "iterations": 15, "milp_repair": False},
    "pso": {"population": 12, "iterations": 15},
    "cbba": {},
    "negotiation-dist": {},
    "brute": {},
    "milp": {"time_limit": 1},
    "milp-cg": {"time_limit": 1},
}


ALL_KINDS = frozenset({"precedence", "forbid", "require", "max_coalition", "max_targets"})
# What the single-UAV and decentralised allocators honour besides windows and services.
LOCAL_KINDS = frozenset({"forbid", "max_targets"})


def constrained_problem(seed: int, kinds: frozenset[str] = ALL_KINDS) -> AllocationProblem:
    """A small random instance on straight legs with random windows, services, precedences
    and rules of ``kinds`` (some of which bind)."""
    rng = np.random.default_rng(seed)
    n, m, k = int(rng.integers(3, 6)), int(rng.integers(3, 7)), 2
    uavs, targets = rng.uniform(0, 3000, (n, 2)), rng.uniform(0, 3000, (m, 2))
    between = np.linalg.norm(targets[:, None] - targets[None], axis=-1)
    speed = rng.choice([40.0, 50.0, 60.0], n)
    start = np.linalg.norm(uavs[:, None] - targets[None], axis=-1)
    earliest = np.where(rng.random(m) < 0.4, rng.uniform(0, 80, m), 0.0)
    latest = np.where(rng.random(m) < 0.3, earliest + rng.uniform(10, 150, m), np.inf)
    service = np.where(rng.random(m) < 0.4, rng.uniform(0, 15, m), 0.0)
    rules: list = []
    for _ in range(int(rng.integers(0, 3))):
        a, b = sorted(rng.choice(m, 2, replace=False).tolist())
        rules.append(Precedence(a, b, float(rng.choice([0.0, 10.0]))))
    forbidden: set[tuple[int, int]] = set()
    for _ in range(int(rng.integers(0, 3))):
        i, j = int(rng.integers(n)), int(rng.integers(m))
        forbidden.add((i, j))
        rules.append(Forbid(i, j))
    required: set[tuple[int, int]] = set()
    if rng.random() < 0.4:
        i, j = int(rng.integers(n)), int(rng.integers(m))
        if (i, j) not in forbidden:
            required.add((i, j))
            rules.append(Require(i, j))
    if rng.random() < 0.3:
        rules.append(MaxCoalition(int(rng.integers(2, 4))))
    if rng.random() < 0.3:
        rules.append(MaxTargets(int(rng.integers(1, 3)) + len(required)))
    rules = [r for r in rules if r.kind in kinds]
    return AllocationProblem(
        uav_ids=tuple(f"U{i + 1}" for i in range(n)),
        target_ids=tuple(f"T{j + 1}" for j in range(m)),
        resources=rng.integers(0, 4, (n, k)), requirement=rng.integers(0, 3, (m, k)),
        value=rng.uniform(40, 120, m), speed=speed, max_range=np.full(n, 1e5),
        start_leg=start, leg=np.broadcast_to(between, (n, m, m)).copy(),
        serve_all=bool(rng.random() < 0.5), earliest=earliest, latest=latest,
        service=service, constraints=tuple(rules))


SEEDS = range(30)
# Instances with only windows, services and the rules every heuristic honours (the first
# family mostly has precedences or requires, which cbba and negotiation-dist refuse).
LOCAL_SEEDS = range(100, 112)


@pytest.fixture(scope="module")
def problems() -> list[AllocationProblem]:
    return ([constrained_problem(s) for s in SEEDS]
            + [constrained_problem(s, LOCAL_KINDS) for s in LOCAL_SEEDS])


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_no_allocator_returns_a_plan_the_evaluator_rejects(problems, name: str) -> None:
    options = dict(ALLOCATORS[name])
    time_limit = options.pop("time_limit", None)
    answered = feasible = 0
    for seed, problem in zip([*SEEDS, *LOCAL_SEEDS], problems, strict=True):
        try:
            result = allocate(problem, name, seed=0, time_limit=time_limit, **options)
        except UnsupportedModel as exc:  # refused: a feature it does not honour
            assert "\n" not in str(exc)
            continue
        except SizeLimitError:  # brute beyond its enumeration limit
            continue
        answered += 1
        verdict = evaluate(problem, result.allocation)
        if result.solution_status is not SolutionStatus.NONE:
            assert verdict.feasible, (seed, result.termination, verdict.violations)
            feasible += 1
        else:
            assert result.termination is not Termination.ERROR, (seed, result.message)
    if name in ("negotiation", "welfare", "lns", "pso"):
        assert answered == len(problems)  # they honour every feature
    if name in ("cbba", "negotiation-dist"):
        assert answered >= len(LOCAL_SEEDS)
    if name in ("negotiation", "welfare", "lns", "cbba", "negotiation-dist"):
        assert feasible > 0  # the property is not met by refusing everything


@pytest.fixture(scope="module")
def paper() -> AllocationProblem:
    return AllocationProblem.from_scenario(load_scenario(MODELS / "paper_5_1.toml"))


def coalition(problem: AllocationProblem, result, target: str) -> set[str]:
    j = problem.target_ids.index(target)
    return {problem.uav_ids[i] for i in result.allocation.coalitions[j]}


def test_negotiation_honours_a_forbid_it_would_otherwise_choose(paper) -> None:
    plain = allocate(paper, "negotiation")
    assert "U2" in coalition(paper, plain, "T1")
    ruled = replace(paper, constraints=(Forbid(1, 0),))
    result = allocate(ruled, "negotiation")
    assert result.solution_status is SolutionStatus.FEASIBLE
    assert "U2" not in coalition(ruled, result, "T1")
    assert coalition(ruled, result, "T1") != coalition(paper, plain, "T1")
    assert evaluate(ruled, result.allocation).feasible


def test_negotiation_allocates_after_only_once_before_is_allocated(paper) -> None:
    plain = allocate(paper, "negotiation")
    assert [r["target"] for r in plain.rounds] == ["T1", "T2"]
    # T2 before T1, 5 s apart: T1 must wait for T2's round and arrive 5 s after it.
    ruled = replace(paper, constraints=(Precedence(1, 0, 5.0),))
    result = allocate(ruled, "negotiation")
    assert [r["target"] for r in result.rounds] == ["T2", "T1"]
    verdict = evaluate(ruled, result.allocation)
    assert verdict.feasible, verdict.violations
    assert verdict.arrival_times[0] >= verdict.arrival_times[1] + 5.0


def test_negotiation_waits_for_an_earliest_window(paper) -> None:
    plain = evaluate(paper, allocate(paper, "negotiation").allocation)
    earliest = plain.arrival_times[0] + 30.0  # later than any member's legs
    ruled = replace(paper, earliest=np.array([earliest, 0.0]))
    result = allocate(ruled, "negotiation")
    verdict = evaluate(ruled, result.allocation)
    assert verdict.feasible, verdict.violations
    assert verdict.arrival_times[0] == earliest
    assert {r["target"]: r["arrival_time"] for r in result.rounds}["T1"] == earliest


def test_negotiation_latest_nobody_meets_is_infeasible(paper) -> None:
    ruled = replace(paper, latest=np.array([5.0, np.inf]))
    result = allocate(ruled, "negotiation")
    assert result.solution_status is SolutionStatus.NONE
    assert result.solution_status is SolutionStatus.NONE
    assert "T1" in result.message
    assert not evaluate(ruled, result.allocation).feasible


def test_negotiation_serves_a_required_member(paper) -> None:
    plain = allocate(paper, "negotiation")
    assert "U1" not in coalition(paper, plain, "T1")
    ruled = replace(paper, constraints=(Require(0, 0),))
    for name in ("negotiation", "welfare"):
        result = allocate(ruled, name)
        assert "U1" in coalition(ruled, result, "T1"), name
        assert evaluate(ruled, result.allocation).feasible


def test_plain_problem_is_unchanged_by_empty_rules(paper) -> None:
    again = replace(paper, constraints=())
    assert again.plain
    a, b = allocate(paper, "negotiation"), allocate(again, "negotiation")
    assert a.allocation == b.allocation and a.rounds == b.rounds


def test_cbba_explains_its_single_uav_scope_and_refuses_coalition_rules(paper) -> None:
    result = allocate(paper, "cbba", seed=0)
    assert result.solution_status is SolutionStatus.NONE
    assert "cbba assigns single UAVs" in result.message and "\n" not in result.message
    with pytest.raises(UnsupportedModel, match=r"cbba.*require"):
        allocate(replace(paper, constraints=(Require(0, 0),)), "cbba")


def single_uav_problem(**model) -> AllocationProblem:
    """Two UAVs, two targets each can serve alone: U1 at 1000 m from T1, U2 at 1000 m from T2."""
    start = np.array([[1000.0, 3000.0], [3000.0, 1000.0]])
    between = np.array([[0.0, 2000.0], [2000.0, 0.0]])
    return AllocationProblem(
        uav_ids=("U1", "U2"), target_ids=("T1", "T2"), resources=np.array([[1], [1]]),
        requirement=np.array([[1], [1]]), value=np.array([100.0, 100.0]),
        speed=np.array([50.0, 50.0]), max_range=np.array([1e5, 1e5]), start_leg=start,
        leg=np.broadcast_to(between, (2, 2, 2)).copy(), **model)


@pytest.mark.parametrize("name", ["cbba", "negotiation-dist", "negotiation", "welfare"])
def test_single_uav_allocators_honour_windows_services_and_forbid(name: str) -> None:
    plain = single_uav_problem()
    base = evaluate(plain, allocate(plain, name, seed=0).allocation)
    assert base.arrival_times == {0: 20.0, 1: 20.0}
    # T1 not before 50 s, 7 s of service at T1, U1 forbidden T2: U1 serves T1 at 50 s.
    ruled = single_uav_problem(earliest=np.array([50.0, 0.0]), service=np.array([7.0, 0.0]),
                               constraints=(Forbid(0, 1),))
    result = allocate(ruled, name, seed=0)
    verdict = evaluate(ruled, result.allocation)
    assert verdict.feasible, verdict.violations
    assert verdict.arrival_times[0] == 50.0
    assert 0 not in result.allocation.coalitions[1]
    # A latest T2 window nobody meets: infeasible, never a rejected plan.
    late = single_uav_problem(latest=np.array([np.inf, 10.0]))
    result = allocate(late, name, seed=0)
    assert result.solution_status is SolutionStatus.NONE
    assert result.solution_status is SolutionStatus.NONE


@pytest.mark.parametrize("name", ["negotiation", "welfare"])
def test_rounds_on_demand_legs_match_the_table_in_the_model(problems, name: str) -> None:
    for problem in problems[:8]:
        def fill(requests, problem=problem):
            return [problem.start_leg[i, j] if o is None else problem.leg[i, o, j]
                    for i, o, j in requests]

        legs = LegsOnDemand(0.999 * problem.start_leg, 0.999 * problem.leg.min(axis=0), fill)
        bounds = problem.with_legs(legs.start_bound, np.broadcast_to(
            legs.leg_bound, problem.leg.shape))
        eager, lazy = allocate(problem, name), allocate(bounds, name, legs=legs)
        assert lazy.allocation == eager.allocation
        assert (lazy.termination, lazy.solution_status) == (eager.termination,
                                                            eager.solution_status)


def test_pipeline_fallback_never_takes_a_plan_the_model_rejects(paper) -> None:
    from missionopt.allocation import Allocation, AllocatorResult

    stopped = AllocatorResult(Allocation.empty(paper), "milp",
                              termination=Termination.TIME_LIMIT,
                              solution_status=SolutionStatus.NONE)
    # The negotiation's plan breaks a window nobody meets: the stopped result stays.
    late = replace(paper, latest=np.array([5.0, np.inf]))
    assert _heuristic_fallback(late, stopped, "negotiation", 0, UNLIMITED) is stopped
    # Under a forbid the negotiation's plan honours it, so the fallback takes it.
    ruled = replace(paper, constraints=(Forbid(1, 0),))
    fallback = _heuristic_fallback(ruled, stopped, "negotiation", 0, UNLIMITED)
    assert fallback.info["fallback"] == "negotiation"
    assert evaluate(ruled, fallback.allocation).feasible


@pytest.mark.parametrize("name", ["negotiation", "welfare"])
def test_rounds_with_a_planner_hook_never_return_a_rejected_plan(problems, name: str) -> None:
    from missionopt.allocation.negotiation import negotiation
    from missionopt.allocation.welfare import welfare_allocate

    run = negotiation if name == "negotiation" else welfare_allocate
    for problem in problems[:20]:
        def hook(target, coalition, previous, problem=problem):  # unlengthened legs
            return {i: float(problem.start_leg[i, target] if previous[i] is None
                             else problem.leg[i, previous[i], target]) for i in coalition}

        result = run(problem, feedback=hook)
        if result.solution_status is not SolutionStatus.NONE:
            assert evaluate(problem, result.allocation).feasible


class NotTogether(Constraint):
    """A user's own rule: UAVs a and b never serve a target together."""

    def __init__(self, a: int, b: int) -> None:
        self.a, self.b = a, b

    def allows_coalition(self, problem, j, members) -> bool:
        return not {self.a, self.b} <= set(members)

    def violations(self, problem, plan):
        for j, members in plan.members.items():
            if {self.a, self.b} <= members:
                yield f"not_together: {problem.target_ids[j]}"


@pytest.mark.parametrize("name", ["negotiation", "welfare", "lns", "pso"])
def test_a_users_own_rule_is_honoured(paper, name: str) -> None:
    plain = allocate(paper, "negotiation")
    assert {"U4", "U5"} <= coalition(paper, plain, "T1")
    ruled = replace(paper, constraints=(NotTogether(3, 4),))
    options = {"lns": {"time_limit": 1.0, "iterations": 10},
               "pso": {"population": 20, "iterations": 30}}.get(name, {})
    result = allocate(ruled, name, seed=0, **options)
    verdict = evaluate(ruled, result.allocation)
    if name != "pso":  # pso's few iterations may find nothing feasible
        assert verdict.feasible and (result.termination is Termination.TIME_LIMIT
                                     or result.solution_status is SolutionStatus.FEASIBLE)
    if result.solution_status is not SolutionStatus.NONE:
        assert verdict.feasible
        assert all(not {3, 4} <= set(m) for m in result.allocation.coalitions.values())


def test_coalition_search_with_rules_equals_enumeration() -> None:
    """Algorithm 2 with forced members, a size cap, a latest arrival and a service is still
    exact: its utility equals the best over every subset meeting the same rules."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(200):
        n, k = int(rng.integers(2, 9)), int(rng.integers(1, 3))
        forced = [int(i) for i in rng.choice(n, int(rng.integers(0, 3)), replace=False)]
        rules = [Require(i, 0) for i in forced]
        if rng.random() < 0.5:
            rules.append(MaxCoalition(int(rng.integers(max(1, len(forced)), 5))))
        problem = AllocationProblem(
            uav_ids=tuple(f"U{i}" for i in range(n)), target_ids=("T1",),
            resources=rng.integers(0, 4, (n, k)), requirement=rng.integers(0, 7, (1, k)),
            value=np.array([100.0]), speed=rng.uniform(10.0, 90.0, n),
            max_range=rng.uniform(2000, 8000, n), start_leg=np.zeros((n, 1)),
            leg=np.zeros((n, 1, 1)), latest=np.array([rng.uniform(40, 120)]),
            service=np.array([rng.uniform(0, 20)]), constraints=tuple(rules),
            w2=float(rng.choice([0.2, 200.0])), beta=float(rng.choice([0.05, 0.005])))
        eta = np.round(rng.uniform(10, 100, n), 1)
        target = target_rules(problem, 0)
        choice = best_coalition(problem, 0, eta, problem.resources, list(range(n)),
                                rules=target)
        best = None
        for size in range(1, n + 1):
            for members in itertools.combinations(range(n), size):
                arrival = max(eta[i] for i in members)
                if (not set(forced) <= set(members)
                        or (target.max_size is not None and size > target.max_size)
                        or np.any(problem.resources[list(members)].sum(axis=0)
                                  < problem.requirement[0])
                        or arrival > problem.latest[0]
                        or any(problem.speed[i] * (arrival + problem.service[0])
                               > problem.max_range[i] for i in members)):
                    continue
                utility = term_utility(problem, 0, arrival, members)
                best = utility if best is None else max(best, utility)
        if best is None:
            assert choice is None
            continue
        checked += 1
        assert choice is not None and set(forced) <= set(choice.members)
        assert choice.utility == pytest.approx(best, rel=1e-12, abs=1e-12)
    assert checked > 40


def test_lns_milp_repairs_are_rechecked(problems) -> None:
    """The repair MILP may or may not hold the rules' rows: its plans are kept only when the
    evaluator accepts them."""
    for problem in problems[:4]:
        result = allocate(problem, "lns", seed=1, time_limit=2.0, iterations=4,
                          milp_repair=True, milp_share=1.0, kick_share=0.0)
        if result.solution_status is not SolutionStatus.NONE:
            assert evaluate(problem, result.allocation).feasible
