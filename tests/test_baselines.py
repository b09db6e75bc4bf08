"""The paper's two baselines: PSO allocation (Eq. 32) and modified resource-welfare allocation."""

from __future__ import annotations

import itertools
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from missionopt.allocation import Allocation, AllocationProblem, allocate, evaluate
from missionopt.allocation.pso import decode_sequences, particle_fitness
from missionopt.allocation.welfare import balanced_splits, resource_welfare
from missionopt.results import SolutionStatus
from missionopt.scenario import load_scenario

MODEL = Path(__file__).resolve().parents[1] / "models" / "paper_5_1.toml"
PSO_BUDGET = {"population": 40, "iterations": 80}


@pytest.fixture(scope="module")
def paper() -> AllocationProblem:
    return AllocationProblem.from_scenario(load_scenario(MODEL))


def random_problem(seed: int, n: int = 5, m: int = 3, *, forcing: bool = True,
                   speeds: np.ndarray | None = None, max_range: float = 1e9,
                   serve_all: bool = True, short: bool = False) -> AllocationProblem:
    """Straight legs between random points. ``forcing``: every requirement exceeds what any
    single UAV carries in some type; totals cover all requirements unless ``short``."""
    rng = np.random.default_rng(seed)
    resources = rng.integers(1, 4, size=(n, 2))
    requirement = np.zeros((m, 2), dtype=np.int64)
    budget = resources.sum(axis=0)
    for j in range(m):
        share = budget // (m - j)
        requirement[j] = np.maximum(1, rng.integers(share // 2, share + 1))
        if forcing:
            k = j % 2
            requirement[j, k] = max(requirement[j, k], resources[:, k].max() + 1)
        budget = budget - requirement[j]
    if short:
        requirement[0, 0] += resources[:, 0].sum()
    starts, goals = rng.uniform(0, 3000, (n, 2)), rng.uniform(0, 3000, (m, 2))
    between = np.linalg.norm(goals[:, None] - goals[None], axis=-1)
    return AllocationProblem(
        uav_ids=tuple(f"U{i + 1}" for i in range(n)),
        target_ids=tuple(f"T{j + 1}" for j in range(m)),
        resources=resources, requirement=requirement, value=rng.uniform(50, 100, m),
        speed=np.full(n, 50.0) if speeds is None else speeds, max_range=np.full(n, max_range),
        start_leg=np.linalg.norm(starts[:, None] - goals[None], axis=-1),
        leg=np.broadcast_to(between, (n, m, m)).copy(), serve_all=serve_all)


def covered(problem: AllocationProblem) -> bool:
    return bool(np.all(problem.requirement.sum(axis=0) <= problem.resources.sum(axis=0)))


FORCING = [p for p in (random_problem(s) for s in range(12)) if covered(p)][:4]


def test_forcing_instances_force_coalitions() -> None:
    assert len(FORCING) == 4
    for problem in FORCING:
        assert np.all(np.any(problem.requirement > problem.resources.max(axis=0), axis=1))


@pytest.mark.parametrize("name, options", [("pso", PSO_BUDGET), ("welfare", {})])
def test_paper_scenario_plans_are_feasible(paper: AllocationProblem, name: str,
                                           options: dict) -> None:
    result = allocate(paper, name, seed=3, **options)
    verdict = evaluate(paper, result.allocation)
    assert result.solution_status is SolutionStatus.FEASIBLE
    assert verdict.feasible, verdict.violations
    assert not result.allocation.unserved


@pytest.mark.parametrize("index", range(len(FORCING)))
@pytest.mark.parametrize("name, options", [("pso", PSO_BUDGET), ("welfare", {})])
def test_coalition_forcing_plans_are_feasible(index: int, name: str, options: dict) -> None:
    problem = FORCING[index]
    result = allocate(problem, name, seed=index, **options)
    verdict = evaluate(problem, result.allocation)
    assert result.solution_status is SolutionStatus.FEASIBLE
    assert verdict.feasible, verdict.violations
    assert any(len(c) > 1 for c in result.allocation.coalitions.values())


def test_pso_is_deterministic_for_a_seed(paper: AllocationProblem) -> None:
    first = allocate(paper, "pso", seed=11, population=20, iterations=30)
    again = allocate(paper, "pso", seed=11, population=20, iterations=30)
    assert first.allocation == again.allocation
    assert first.info["best_fitness"] == again.info["best_fitness"]
    assert first.info["best_fitness"][-1][1] == evaluate(paper, first.allocation).utility


def test_pso_decoding_drops_zeros_and_repeats() -> None:
    entries = np.array([[2, 0, 2, 1], [0, 0, 0, 0], [3, 3, 1, 4]])
    assert decode_sequences(entries) == ((1, 0), (), (2, 0, 3))


@pytest.mark.parametrize("case", ["paper", "mixed"])
def test_pso_inline_fitness_matches_the_evaluator(paper: AllocationProblem, case: str) -> None:
    if case == "paper":
        problem = paper
    else:  # unequal speeds, finite ranges and optional service: every check gets exercised
        problem = random_problem(5, n=5, m=4, speeds=np.array([40.0, 55.5, 61.25, 47.0, 70.0]),
                                 max_range=5000.0, serve_all=False, forcing=False)
    rng = np.random.default_rng(7)
    n, m = problem.n_uavs, problem.n_targets
    entries = np.where(rng.random((400, n, m)) < 0.45, rng.integers(1, m + 1, (400, n, m)), 0)
    fitness, feasible = particle_fitness(problem, entries)
    assert 10 < feasible.sum() < 400
    for row, fit, ok in zip(entries, fitness, feasible, strict=True):
        verdict = evaluate(problem, Allocation.from_sequences(problem, decode_sequences(row)))
        assert verdict.feasible == bool(ok), verdict.violations
        if ok:
            if case == "paper":
                assert fit == verdict.utility
            else:  # only the order of summing unequal speeds may differ
                assert fit == pytest.approx(verdict.utility, rel=1e-12, abs=1e-12)
        else:
            assert fit == -100.0


def kept_fractions(capacity: np.ndarray, stock: np.ndarray, given: np.ndarray) -> tuple:
    return tuple(sorted(Fraction(int(r - x), int(c))
                        for c, r, x in zip(capacity, stock, given, strict=True) if c > 0))


def test_welfare_split_is_the_leximin_balanced_split() -> None:
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(60):
        n = int(rng.integers(2, 5))
        capacity = rng.integers(0, 6, (n, 2))
        stock = np.minimum(capacity, rng.integers(0, 6, (n, 2)))
        need = np.array([rng.integers(0, stock[:, k].sum() + 1) for k in range(2)])
        problem = AllocationProblem(
            tuple(f"U{i}" for i in range(n)), ("T",), capacity, need[None], np.array([10.0]),
            np.full(n, 50.0), np.full(n, 1e9), np.ones((n, 1)), np.zeros((n, 1, 1)))
        split = balanced_splits(problem, 0, [tuple(range(n))], stock)[0]
        assert np.array_equal(split.sum(axis=0), need)
        assert np.all((split >= 0) & (split <= stock))
        for k in np.flatnonzero(need):
            best = max(kept_fractions(capacity[:, k], stock[:, k], np.array(x))
                       for x in itertools.product(*(range(r + 1) for r in stock[:, k]))
                       if sum(x) == need[k])
            assert kept_fractions(capacity[:, k], stock[:, k], split[:, k]) == best
            checked += 1
        if need.any() and (capacity[:, need > 0] > 0).any():
            level = min(min(f) for k in np.flatnonzero(need)
                        if (f := kept_fractions(capacity[:, k], stock[:, k], split[:, k])))
            assert resource_welfare(problem, 0, range(n), stock, split) == pytest.approx(
                float(level))
    assert checked > 40


def test_welfare_rounds_are_recorded(paper: AllocationProblem) -> None:
    result = allocate(paper, "welfare")
    assert [r["target"] for r in result.rounds] == ["T1", "T2"]
    for record in result.rounds:
        members = [paper.uav_ids.index(u) for u in record["coalition"]]
        spent = np.array([record["consumption"][u] for u in record["coalition"]])
        j = paper.target_ids.index(record["target"])
        assert np.array_equal(spent.sum(axis=0), paper.requirement[j])
        assert 0.0 <= record["welfare"] <= 1.0 and record["candidates"] >= 1
        assert set(members) == set(result.allocation.coalitions[j])


@pytest.mark.parametrize("name", ["pso", "welfare"])
def test_short_resources_give_status_infeasible(name: str) -> None:
    problem = random_problem(1, short=True)
    assert not covered(problem)
    result = allocate(problem, name, seed=0, population=10, iterations=5) if name == "pso" \
        else allocate(problem, name)
    assert result.solution_status is SolutionStatus.NONE
    assert not evaluate(problem, result.allocation).feasible
    assert result.message
