"""The heuristic allocators beyond the paper's model: windows, services, precedences and rules.

Property: no allocator ever returns a plan the evaluator rejects; it returns a feasible plan, an
infeasible status, or refuses the model (UnsupportedModel). Then one test per rule that the
negotiation honours it where the paper's Algorithm 2 would not.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from missionopt.allocation import (
    AllocationProblem,
    Forbid,
    MaxCoalition,
    MaxTargets,
    Precedence,
    Require,
    UnsupportedModel,
    allocate,
    evaluate,
)
from missionopt.limits import SizeLimitError
from missionopt.results import SolutionStatus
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
    "milp": {"time_limit": 5},
    "milp-cg": {"time_limit": 5},
}


def constrained_problem(seed: int) -> AllocationProblem:
    """A small random instance on straight legs with random windows, services, precedences
    and rules (some of which bind)."""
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
    return AllocationProblem(
        uav_ids=tuple(f"U{i + 1}" for i in range(n)),
        target_ids=tuple(f"T{j + 1}" for j in range(m)),
        resources=rng.integers(0, 4, (n, k)), requirement=rng.integers(0, 3, (m, k)),
        value=rng.uniform(40, 120, m), speed=speed, max_range=np.full(n, 1e5),
        start_leg=start, leg=np.broadcast_to(between, (n, m, m)).copy(),
        serve_all=bool(rng.random() < 0.5), earliest=earliest, latest=latest,
        service=service, constraints=tuple(rules))


SEEDS = range(30)


@pytest.fixture(scope="module")
def problems() -> list[AllocationProblem]:
    return [constrained_problem(s) for s in SEEDS]


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_no_allocator_returns_a_plan_the_evaluator_rejects(problems, name: str) -> None:
    options = dict(ALLOCATORS[name])
    time_limit = options.pop("time_limit", None)
    answered = 0
    for seed, problem in zip(SEEDS, problems, strict=True):
        try:
            result = allocate(problem, name, seed=0, time_limit=time_limit, **options)
        except UnsupportedModel as exc:  # refused: a feature it does not honour
            assert "\n" not in str(exc)
            continue
        except SizeLimitError:  # brute beyond its enumeration limit
            continue
        answered += 1
        verdict = evaluate(problem, result.allocation)
        if result.solution_status != SolutionStatus.NONE:
            assert verdict.feasible, (seed, result.status, verdict.violations)
        else:
            assert result.status in ("infeasible", "time_limit"), (seed, result.status)
    if name in ("negotiation", "welfare", "lns", "pso"):
        assert answered == len(problems)  # they honour every feature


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
    assert result.status == "feasible"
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
    assert result.rounds[-1]["arrival_time"] == earliest or result.rounds[0]["arrival_time"] \
        == earliest


def test_negotiation_latest_nobody_meets_is_infeasible(paper) -> None:
    ruled = replace(paper, latest=np.array([5.0, np.inf]))
    result = allocate(ruled, "negotiation")
    assert result.status == "infeasible"
    assert result.solution_status == SolutionStatus.NONE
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
