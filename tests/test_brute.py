"""The brute-force oracle: exhaustive, agreeing with the evaluator, refusing oversize input."""

from __future__ import annotations

import numpy as np
import pytest
from instances import random_problem

from missionopt.allocation import allocate, evaluate
from missionopt.allocation.brute import count_joint_plans, count_ordered_subsets
from missionopt.results import SolutionStatus, Termination

KINDS = [
    {},
    {"force_coalitions": True},
    {"scarce": True, "serve_all": False},
    {"detours": True, "tight_range": True, "serve_all": False},
    {"coincident": True, "serve_all": False},
]


def test_ordered_subset_count() -> None:
    assert [count_ordered_subsets(n) for n in range(5)] == [1, 2, 5, 16, 65]


@pytest.mark.parametrize("kind", range(len(KINDS)))
def test_pruned_search_equals_plain_enumeration(kind: int) -> None:
    for seed in range(8):
        problem = random_problem(seed, 2 + seed % 2, 1 + seed % 3, **KINDS[kind])
        pruned = allocate(problem, "brute")
        plain = allocate(problem, "brute", prune=False)
        assert (pruned.termination, pruned.solution_status) == (
            plain.termination, plain.solution_status), problem.name
        if plain.solution_status is SolutionStatus.OPTIMAL:
            assert pruned.bound == pytest.approx(plain.bound, rel=1e-12, abs=1e-12)


def test_result_is_scored_by_the_evaluator() -> None:
    for seed in range(10):
        problem = random_problem(seed, 3, 2, force_coalitions=True, serve_all=seed % 2 == 0)
        result = allocate(problem, "brute")
        assert result.solution_status is SolutionStatus.OPTIMAL
        evaluation = evaluate(problem, result.allocation)
        assert evaluation.feasible
        assert result.bound == pytest.approx(evaluation.utility, rel=1e-12)
        assert result.info["search_utility"] == pytest.approx(evaluation.utility, rel=1e-12)


def test_forced_coalitions_have_two_or_more_members() -> None:
    problem = random_problem(3, 4, 2, force_coalitions=True)
    result = allocate(problem, "brute")
    assert result.solution_status is SolutionStatus.OPTIMAL
    assert all(len(members) >= 2 for members in result.allocation.coalitions.values())


def test_infeasible_when_resources_run_out_and_all_must_be_served() -> None:
    problem = random_problem(5, 3, 2, scarce=True, serve_all=True)
    result = allocate(problem, "brute")
    assert result.termination is Termination.INFEASIBLE
    assert result.bound is None


def test_scarce_resources_leave_targets_unserved() -> None:
    problem = random_problem(5, 3, 3, scarce=True, serve_all=False)
    result = allocate(problem, "brute")
    assert result.solution_status is SolutionStatus.OPTIMAL
    assert result.allocation.unserved


def test_uav_without_useful_resources_stays_home() -> None:
    problem = random_problem(2, 3, 2)
    resources = problem.resources.copy()
    resources[1] = 0
    problem = type(problem)(**{**problem.__dict__, "resources": resources})
    for prune in (True, False):
        result = allocate(problem, "brute", prune=prune)
        assert result.allocation.sequences[1] == ()


def test_refuses_oversize_instances_with_the_limit_in_the_message() -> None:
    problem = random_problem(0, 6, 4, force_coalitions=True)
    assert count_joint_plans(problem) > 2_000_000
    with pytest.raises(ValueError, match=r"brute force refuses .*exceed the limit of 2,000,000"):
        allocate(problem, "brute")
    small = random_problem(0, 2, 2)
    with pytest.raises(ValueError, match="limit of 3"):
        allocate(small, "brute", max_plans=3)


def test_time_limit_returns_best_so_far_without_claiming_optimality() -> None:
    problem = random_problem(1, 4, 3, serve_all=False)
    result = allocate(problem, "brute", prune=False, time_limit=0.0)
    assert (result.termination is Termination.TIME_LIMIT
            or result.solution_status is SolutionStatus.OPTIMAL)
    if result.termination is Termination.TIME_LIMIT:
        assert result.bound is None
    assert np.isfinite(result.timings["solve"])
