"""The negotiation heuristic (Algorithms 1-2): paper round, exact coalition search, feedback."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from missionopt.allocation import AllocationProblem, allocate, evaluate, term_utility
from missionopt.allocation.negotiation import (
    NegotiationFormation,
    best_coalition,
    format_rounds,
    negotiation,
)
from missionopt.allocation.rounds import FormedCoalition, run_rounds
from missionopt.results import SolutionStatus
from missionopt.scenario import load_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"


def planar_problem(uavs, targets, resources, requirement, value, *, speed=None, max_range=None,
                   serve_all=True, beta=0.05, w1=0.8, w2=0.2) -> AllocationProblem:
    uavs, targets = np.asarray(uavs, float), np.asarray(targets, float)
    n, m = len(uavs), len(targets)
    between = np.linalg.norm(targets[:, None] - targets[None], axis=-1)
    return AllocationProblem(
        uav_ids=tuple(f"U{i + 1}" for i in range(n)),
        target_ids=tuple(f"T{j + 1}" for j in range(m)),
        resources=np.asarray(resources, np.int64),
        requirement=np.asarray(requirement, np.int64),
        value=np.asarray(value, float),
        speed=np.full(n, 50.0) if speed is None else np.asarray(speed, float),
        max_range=np.full(n, 1e9) if max_range is None else np.asarray(max_range, float),
        start_leg=np.linalg.norm(uavs[:, None] - targets[None], axis=-1),
        leg=np.broadcast_to(between, (n, m, m)).copy(),
        beta=beta, w1=w1, w2=w2, serve_all=serve_all)


def random_problem(rng: np.random.Generator, n: int, m: int, k: int, *,
                   scale: int = 1) -> AllocationProblem:
    return planar_problem(rng.uniform(0, 4000, (n, 2)), rng.uniform(0, 4000, (m, 2)),
                          rng.integers(0, 4, (n, k)) * scale, rng.integers(0, 4, (m, k)),
                          rng.uniform(40, 120, m), speed=rng.choice([40.0, 50.0, 60.0], n))


@pytest.fixture(scope="module")
def paper() -> AllocationProblem:
    return AllocationProblem.from_scenario(load_scenario(MODELS / "paper_5_1.toml"))


def test_paper_first_round(paper: AllocationProblem) -> None:
    result = negotiation(paper)
    first, second = result.rounds
    assert first["manager"] == "U5" and first["target"] == "T1"
    assert set(first["coalition"]) == {"U2", "U4", "U5"}
    # Eq. 19 order is descending reward: U5 is nearest T1, then U4, then U2.
    assert first["coalition"] == ["U5", "U4", "U2"]
    assert first["consumption"] == {"U5": [1, 1], "U4": [2, 1], "U2": [1, 0]}
    assert second["target"] == "T2"
    verdict = evaluate(paper, result.allocation)
    assert result.solution_status is SolutionStatus.FEASIBLE
    assert verdict.feasible, verdict.violations
    assert first["utility"] == pytest.approx(verdict.terms[0])
    assert first["arrival_time"] == pytest.approx(verdict.arrival_times[0])
    table = format_rounds(paper, result.rounds)
    assert "U5 U4 U2" in table and "pre-allocations" in table


def test_deterministic() -> None:
    problem = random_problem(np.random.default_rng(3), 8, 12, 2, scale=2)
    a, b = negotiation(problem), negotiation(problem)
    assert a.rounds == b.rounds
    assert a.allocation == b.allocation


def brute_best(problem, target, eta, remaining, applicants, max_size):
    """Plain enumeration of every subset of the applicants."""
    best, count = None, 0
    for size in range(1, len(applicants) + 1):
        if max_size is not None and size > max_size:
            break
        for members in itertools.combinations(applicants, size):
            arrival = max(eta[i] for i in members)
            if np.any(remaining[list(members)].sum(axis=0) < problem.requirement[target]):
                continue
            if any(problem.speed[i] * arrival > problem.max_range[i] for i in members):
                continue
            count += 1
            utility = term_utility(problem, target, arrival, members)
            if best is None or utility > best:
                best = utility
    return best, count


def test_coalition_search_equals_plain_enumeration() -> None:
    rng = np.random.default_rng(11)
    for case in range(150):
        n = int(rng.integers(1, 11))
        k = int(rng.integers(1, 4))
        problem = random_problem(rng, n, 1, k)
        if case % 3 == 0:  # some UAVs cannot fly this far
            problem = planar_problem(
                rng.uniform(0, 4000, (n, 2)), rng.uniform(0, 4000, (1, 2)),
                problem.resources, problem.requirement, problem.value,
                speed=problem.speed, max_range=rng.uniform(500, 6000, n))
        eta = rng.uniform(10, 100, n)
        if case % 4 == 0:  # ties in ETA
            eta = np.round(eta / 30) * 30
        remaining = problem.resources
        applicants = list(range(n))
        max_size = None if case % 2 else int(rng.integers(1, 4))
        choice = best_coalition(problem, 0, eta, remaining, applicants, max_size=max_size)
        expected, count = brute_best(problem, 0, eta, remaining, applicants, max_size)
        if expected is None:
            assert choice is None
            continue
        assert choice is not None
        assert choice.candidates == count
        assert choice.utility == pytest.approx(expected, rel=1e-12, abs=1e-12)
        members = list(choice.members)
        assert np.all(remaining[members].sum(axis=0) >= problem.requirement[0])
        assert max_size is None or len(members) <= max_size
        assert choice.arrival_time == max(eta[i] for i in members)
        assert members == sorted(members, key=lambda i: (eta[i], i))


def test_feedback_lengths_drive_later_etas() -> None:
    problem = random_problem(np.random.default_rng(5), 5, 8, 2, scale=3)
    calls = []
    last: dict[int, int | None] = {i: None for i in range(problem.n_uavs)}
    length = np.zeros(problem.n_uavs)

    def planner(target, coalition, previous):
        calls.append((target, coalition, dict(previous)))
        assert previous == {i: last[i] for i in coalition}
        # The planner's legs: synchronised and 300 m longer than the estimate's.
        arrival = max((length[i] + leg(i, last[i], target)) / problem.speed[i]
                      for i in coalition)
        planned = {i: problem.speed[i] * arrival - length[i] + 300.0 for i in coalition}
        for i in coalition:
            last[i] = target
            length[i] += planned[i]
        return planned

    def leg(i, previous, j):
        return problem.start_leg[i, j] if previous is None else problem.leg[i, previous, j]

    result = negotiation(problem, feedback=planner)
    assert len(calls) == len(result.rounds) >= 3
    ti = {t: j for j, t in enumerate(problem.target_ids)}
    replay = np.zeros(problem.n_uavs)
    before: dict[int, int | None] = {i: None for i in range(problem.n_uavs)}
    repeated = False
    for record, (target, coalition, previous) in zip(result.rounds, calls, strict=True):
        assert ti[record["target"]] == target
        assert [problem.uav_ids[i] for i in coalition] == record["coalition"]
        expected = max((replay[i] + leg(i, before[i], target)) / problem.speed[i]
                       for i in coalition)
        assert record["arrival_time"] == pytest.approx(expected)
        repeated |= any(previous[i] is not None for i in coalition)
        for i in coalition:
            replay[i] += record["planned_lengths"][problem.uav_ids[i]]
            before[i] = target
    assert repeated, "instance should reuse a UAV so that planned lengths matter"
    plain = negotiation(problem)
    assert [r["arrival_time"] for r in plain.rounds] != [r["arrival_time"] for r in result.rounds]


def test_short_resources_give_infeasible_status() -> None:
    problem = planar_problem([[0, 0], [1000, 0]], [[500, 500], [0, 800]],
                             [[1, 0], [1, 1]], [[1, 1], [2, 0]], [100, 80])
    result = negotiation(problem)
    assert result.solution_status is SolutionStatus.NONE
    assert len(result.allocation.unserved) == 1
    dropped = problem.target_ids[result.allocation.unserved[0]]
    assert dropped in result.info["dropped"] and dropped in result.message
    verdict = evaluate(problem, result.allocation)
    assert not verdict.feasible
    assert any("serve_all" in v for v in verdict.violations)

    optional = planar_problem([[0, 0], [1000, 0]], [[500, 500], [0, 800]],
                              [[1, 0], [1, 1]], [[1, 1], [2, 0]], [100, 80], serve_all=False)
    relaxed = negotiation(optional)
    assert relaxed.solution_status is SolutionStatus.FEASIBLE
    assert evaluate(optional, relaxed.allocation).feasible


def test_negative_utility_target_skipped_only_when_optional() -> None:
    # T2 lies 60 km away: its reward has decayed to nothing while the flight cost stays.
    args = ([[0, 0], [100, 0]], [[500, 0], [60000, 0]], [[2], [2]], [[1], [1]], [100, 100])
    optional = planar_problem(*args, serve_all=False)
    result = negotiation(optional)
    assert result.allocation.unserved == (1,)
    assert "negative utility" in result.info["dropped"]["T2"]
    assert result.solution_status is SolutionStatus.FEASIBLE
    assert evaluate(optional, result.allocation).feasible
    required = planar_problem(*args, serve_all=True)
    forced = negotiation(required)
    assert forced.allocation.unserved == ()
    assert forced.rounds[-1]["utility"] < 0


def test_range_size_and_empty_requirement() -> None:
    # U1 is nearest but cannot reach T1; T2 needs nothing and is served by one UAV.
    problem = planar_problem([[0, 0], [3000, 0], [0, 3000]], [[100, 2000], [500, 500]],
                             [[1], [1], [1]], [[2], [0]], [90, 50],
                             max_range=[1500, 1e9, 1e9])
    result = negotiation(problem)
    assert result.allocation.coalitions[0] == (2, 1)
    assert len(result.allocation.coalitions[1]) == 1
    assert evaluate(problem, result.allocation).feasible
    capped = negotiation(problem, max_coalition_size=1)
    assert capped.solution_status is SolutionStatus.NONE and 0 in capped.allocation.unserved



@pytest.mark.parametrize("solver", ["negotiation", "welfare"])
def test_a_target_needing_nothing_is_served_after_resources_run_out(solver: str) -> None:
    # U1 spends its one unit on T2 first (nearer); T1 needs nothing and must still be served.
    # Was left unserved ("no UAV has resources left"), an infeasible mission with serve_all.
    problem = planar_problem([[0, 0]], [[500, 500], [600, 300]], [[1]], [[0], [1]], [10, 10])
    result = allocate(problem, solver, seed=0)
    assert result.allocation.unserved == ()
    assert set(result.allocation.coalitions) == {0, 1}
    assert evaluate(problem, result.allocation).feasible
    # Nobody left with resources and a target that needs some: dropped, with the reason.
    short = planar_problem([[0, 0]], [[500, 500], [600, 300], [900, 900]], [[1]],
                           [[0], [1], [1]], [10, 10, 10])
    dropped = allocate(short, solver, seed=0)
    assert len(dropped.allocation.unserved) == 1 and dropped.allocation.unserved[0] in (1, 2)
    assert 0 in dropped.allocation.coalitions and dropped.solution_status is SolutionStatus.NONE


def test_large_instance_completes() -> None:
    problem = random_problem(np.random.default_rng(7), 30, 100, 3, scale=12)
    result = allocate(problem, "negotiation")
    verdict = evaluate(problem, result.allocation)
    assert result.solution_status is SolutionStatus.FEASIBLE
    assert verdict.feasible, verdict.violations[:3]
    assert len(result.rounds) == 100
    assert math.isfinite(verdict.utility)


def test_unknown_option_rejected(paper: AllocationProblem) -> None:
    with pytest.raises(ValueError, match="unknown options"):
        negotiation(paper, colour="red")


class _Fixed:
    """A formation strategy giving every target to UAV 0 with the given consumption."""

    def __init__(self, give: tuple[int, ...] | None) -> None:
        self.give = give

    def form(self, problem, target, eta, remaining, applicants) -> FormedCoalition | None:
        assert not remaining.flags.writeable
        if self.give is None:
            return None
        return FormedCoalition((0,), {0: self.give}, 1.0, float(eta[0]), 1)


def test_shared_round_loop_with_a_custom_strategy() -> None:
    problem = planar_problem([[0, 0], [1000, 0]], [[500, 500], [0, 800]],
                             [[3, 1], [1, 1]], [[1, 1], [2, 0]], [100, 80])
    # The negotiation allocator is the loop with its own strategy.
    same, reference = run_rounds(problem, NegotiationFormation(), solver="negotiation"), \
        negotiation(problem)
    assert same.allocation == reference.allocation and same.rounds == reference.rounds

    nobody = run_rounds(problem, _Fixed(None), solver="none", no_coalition_reason="why not",
                        info={"extra": 1})
    assert nobody.solution_status is SolutionStatus.NONE and nobody.allocation.unserved == (0, 1)
    assert all(why.startswith("why not") for why in nobody.info["dropped"].values())
    assert nobody.info["extra"] == 1

    with pytest.raises(ValueError, match="does not cover"):
        run_rounds(problem, _Fixed((0, 0)), solver="short")
    with pytest.raises(ValueError, match="exceeds"):
        run_rounds(problem, _Fixed((4, 1)), solver="greedy")


def test_sparse_coalition_search_equals_dense_and_enumeration(monkeypatch) -> None:
    """Forced onto the sparse table (the one for large amounts), the search picks the same
    coalition, utility and count as the dense table and as plain enumeration."""
    from missionopt.allocation import negotiation as module

    rng = np.random.default_rng(5)
    for case in range(60):
        n, k = int(rng.integers(1, 9)), int(rng.integers(1, 4))
        problem = random_problem(rng, n, 1, k)
        eta = rng.uniform(10, 100, n)
        if case % 4 == 0:
            eta = np.round(eta / 30) * 30
        max_size = None if case % 2 else int(rng.integers(1, 4))
        args = (problem, 0, eta, problem.resources, list(range(n)))
        dense = best_coalition(*args, max_size=max_size)
        monkeypatch.setattr(module, "MAX_TABLE_CELLS", 0)
        sparse = best_coalition(*args, max_size=max_size)
        monkeypatch.undo()
        assert sparse == dense
        expected, count = brute_best(problem, 0, eta, problem.resources, list(range(n)),
                                     max_size)
        assert (sparse is None) == (expected is None)
        if sparse is not None:
            assert sparse.candidates == count
            assert sparse.utility == pytest.approx(expected, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(("resources", "requirement"), [
    ([[5000, 3000], [5000, 3000]], [[5000, 3000], [4000, 2000]]),  # large amounts
    ([[1] * 64, [1] * 64], [[1] * 64, [0] * 64]),  # many types (the int64 product overflowed)
])
def test_large_amounts_and_many_types_match_milp(resources, requirement) -> None:
    problem = planar_problem([[0.0, 0.0], [3000.0, 0.0]], [[1000.0, 1000.0], [2000.0, 1500.0]],
                             resources, requirement, [100.0, 80.0])
    result = allocate(problem, "negotiation")
    exact = allocate(problem, "milp")
    assert result.solution_status is SolutionStatus.FEASIBLE
    verdict = evaluate(problem, result.allocation)
    assert verdict.feasible, verdict.violations
    assert verdict.utility == pytest.approx(evaluate(problem, exact.allocation).utility,
                                            rel=1e-6)
