"""The lns allocator: never worse than its negotiation start, reaches the brute-force optimum on
tiny instances, deterministic for a seed and an iteration budget, anytime under a time limit."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import pytest
from instances import random_problem

from missionopt.allocation import AllocationProblem, allocate, evaluate
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import load_scenario


def _utility(problem, result) -> float:
    verdict = evaluate(problem, result.allocation)
    assert verdict.feasible, verdict.violations
    assert verdict.utility is not None
    return verdict.utility


@pytest.mark.parametrize("seed", range(8))
def test_never_worse_than_negotiation(seed: int) -> None:
    problem = random_problem(300 + seed, 5, 6, 3, force_coalitions=True, detours=seed % 2 == 1)
    start = allocate(problem, "negotiation")
    assert start.solution_status is SolutionStatus.FEASIBLE
    result = allocate(problem, "lns", seed=seed, iterations=15, milp_repair=seed % 2 == 0,
                      time_limit=3, milp_share=0.2)
    assert result.solution_status is SolutionStatus.FEASIBLE  # its cap or, if slow, its budget
    start_utility = evaluate(problem, start.allocation).utility
    assert start_utility is not None
    assert _utility(problem, result) >= start_utility - 1e-9
    assert result.info["utility"] == pytest.approx(_utility(problem, result), rel=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_reaches_brute_force_optimum_on_tiny_instances(seed: int) -> None:
    n_uavs, n_targets = (3, 2) if seed % 3 == 0 else (4, 3) if seed % 3 == 1 else (3, 3)
    problem = random_problem(500 + seed, n_uavs, n_targets, force_coalitions=True,
                             detours=seed % 2 == 1)
    brute = allocate(problem, "brute")
    assert brute.solution_status is SolutionStatus.OPTIMAL
    result = allocate(problem, "lns", seed=seed, iterations=25)
    assert _utility(problem, result) == pytest.approx(brute.bound, rel=1e-6)


def test_serve_all_false_drops_targets_only_when_it_pays() -> None:
    problem = random_problem(77, 4, 3, serve_all=False, scarce=True)
    brute = allocate(problem, "brute")
    result = allocate(problem, "lns", seed=3, iterations=40)
    assert _utility(problem, result) == pytest.approx(brute.bound, rel=1e-6)


def test_deterministic_for_a_seed_and_iteration_budget() -> None:
    problem = random_problem(901, 6, 5, 3, force_coalitions=True)
    runs = [allocate(problem, "lns", seed=11, iterations=8, time_limit=600, max_stall=None)
            for _ in range(2)]
    assert runs[0].allocation == runs[1].allocation
    assert runs[0].info["iterations"] == runs[1].info["iterations"] == 8
    assert (runs[0].termination, runs[0].solution_status) == (Termination.ITERATION_LIMIT,
                                                              SolutionStatus.FEASIBLE)
    assert [u for _, u in runs[0].info["trajectory"]] == [u for _, u in runs[1].info["trajectory"]]


def test_tiny_time_limit_returns_a_feasible_plan() -> None:
    problem = random_problem(902, 8, 8, 3, force_coalitions=True)
    # No iteration or stall limit: the deadline is the search's only way out.
    result = allocate(problem, "lns", seed=1, time_limit=0.05, max_stall=None)
    assert (result.termination, result.solution_status) == (Termination.TIME_LIMIT,
                                                            SolutionStatus.FEASIBLE)
    assert 0.0 < result.info["budget"] <= 0.05
    _utility(problem, result)


@pytest.mark.parametrize("allocator", ["lns", "milp-cg"])
def test_an_expired_budget_leaves_the_repair_model_unbuilt(allocator: str) -> None:
    # The MILP stops building once its budget has expired; the repair model used to be
    # completed on the missing objective (AttributeError, exit 1 from solve).
    import time

    from missionopt.budget import Budget

    problem = random_problem(902, 8, 8, 3, force_coalitions=True)
    result = allocate(problem, allocator, seed=1, budget=Budget(time.monotonic() - 1.0))
    _utility(problem, result)  # milp-cg runs lns first: the same crash
    if allocator == "lns":
        # The budget given caps lns's own default: no search iteration after it (lns used
        # to search on for its whole default, or until it stalled, and then say "feasible").
        assert result.termination is Termination.TIME_LIMIT
        assert result.info["iterations"] == 0
        assert "budget expired" in result.info["milp_error"]


def test_trajectory_is_non_decreasing_and_ends_at_the_result() -> None:
    problem = random_problem(903, 6, 6, 3, force_coalitions=True)
    result = allocate(problem, "lns", seed=5, iterations=10, time_limit=3)
    trajectory = result.info["trajectory"]
    assert trajectory
    times = [t for t, _ in trajectory]
    utilities = [u for _, u in trajectory]
    assert times == sorted(times)
    assert all(b >= a for a, b in pairwise(utilities))
    assert utilities[-1] == pytest.approx(_utility(problem, result), rel=1e-12)
    assert utilities[0] == pytest.approx(result.info["start_utility"], rel=1e-12)


def test_greedy_repair_alone_is_never_worse() -> None:
    problem = random_problem(904, 6, 7, 3, force_coalitions=True, detours=True)
    start = evaluate(problem, allocate(problem, "negotiation").allocation).utility
    result = allocate(problem, "lns", seed=2, iterations=30, milp_repair=False)
    assert result.info["milp_repair"] is False
    assert start is not None and _utility(problem, result) >= start - 1e-9


def test_infeasible_instance_is_reported() -> None:
    problem = random_problem(905, 3, 3, scarce=True)
    result = allocate(problem, "lns", seed=0, iterations=5)
    assert result.termination is Termination.INFEASIBLE
    assert not evaluate(problem, result.allocation).feasible


def test_bad_options_are_refused() -> None:
    problem = random_problem(906, 3, 2)
    with pytest.raises(ValueError, match="allocator 'lns' has no option 'bogus'"):
        allocate(problem, "lns", bogus=1)  # refused by the options schema, before it runs
    with pytest.raises(ValueError, match="option 'iterations': must be int"):
        allocate(problem, "lns", iterations=2.5)
    with pytest.raises(ValueError, match="destroy_min"):
        allocate(problem, "lns", destroy_min=3, destroy_max=2)


def test_default_budget_caps_a_given_time_limit() -> None:
    problem = random_problem(902, 4, 3, force_coalitions=True)
    capped = allocate(problem, "lns", seed=0, time_limit=1000.0, default_budget=True,
                      iterations=3)
    negotiation_seconds = capped.info["negotiation_seconds"]
    assert capped.info["budget"] == pytest.approx(10.0 + 10.0 * negotiation_seconds)
    tighter = allocate(problem, "lns", seed=0, time_limit=0.25, default_budget=True,
                       iterations=3)
    # What the given budget had left when lns started (allocate checked the options first).
    assert 0.0 < tighter.info["budget"] <= 0.25
    plain = allocate(problem, "lns", seed=0, time_limit=1000.0, iterations=3)
    assert 999.0 < plain.info["budget"] <= 1000.0


def _search(problem, **settings):
    import time

    import numpy as np

    from missionopt.allocation.lns import LnsOptions, _Search

    options = LnsOptions(milp_share=0.0, kick_share=0.0, anneal_steps=0, **settings)
    return _Search(problem, np.random.default_rng(0), time.perf_counter() + 600, options,
                   seed=0, use_milp=False)


def _optima_with_moved_coalitions(seeds):
    """(problem, search, optimum utility, a plan one exchange or one member trade away from
    the brute-force optimum, the target the move touched) for every such plan the evaluator
    accepts."""
    for seed in seeds:
        problem = random_problem(700 + seed, 4, 3, force_coalitions=True)
        brute = allocate(problem, "brute")
        assert brute.solution_status is SolutionStatus.OPTIMAL
        search = _search(problem)
        optimum = search.confirm(tuple(tuple(s) for s in brute.allocation.sequences), None)
        assert optimum is not None
        coalitions = optimum.allocation.coalitions
        for a in coalitions:
            for b in coalitions:
                if a < b:
                    seqs, _ = search.exchanged(optimum, a, b)
                    yield problem, search, optimum.utility, search.confirm(seqs, None), a
                for giver, k, taker in search.trades(optimum, a):
                    seqs, _ = search.traded(optimum, a, giver, k, taker)
                    yield problem, search, optimum.utility, search.confirm(seqs, None), a


def test_exchange_and_trade_moves_climb_back_to_the_optimum() -> None:
    """From a plan one coalition exchange or member trade away from the brute-force optimum,
    the best cheap move on the touched target is that optimum (no other plan is better)."""
    checked = 0
    for _, search, optimum, moved, j in _optima_with_moved_coalitions(range(12)):
        if moved is None or not search.better(optimum, moved.utility):
            continue
        found = search.best_move(moved, j)
        assert found is not None
        assert found.utility == pytest.approx(optimum, rel=1e-9)
        checked += 1
    assert checked >= 5


def test_neighbourhood_takes_outsiders_when_members_fill_it() -> None:
    problem = random_problem(911, 7, 4, 3, force_coalitions=True)
    search = _search(problem, neighbourhood_uavs=3)
    start = allocate(problem, "negotiation").allocation
    plan = search.confirm(tuple(tuple(s) for s in start.sequences), start.consumption)
    assert plan is not None
    coalitions = plan.allocation.coalitions
    destroyed = sorted(coalitions)[:2]
    members = {i for j in destroyed for i in coalitions[j]}
    assert len(members) >= 3
    outsiders = {i for j in destroyed for i in range(problem.n_uavs)
                 if search.cand[i, j]} - members
    assert outsiders
    for _ in range(10):
        chosen = set(search.neighbourhood(plan, destroyed))
        assert len(chosen) == 3
        assert chosen - members and chosen & members


def test_restarts_keep_the_best_plan_and_the_determinism() -> None:
    problem = random_problem(912, 6, 5, 3, force_coalitions=True)
    start = evaluate(problem, allocate(problem, "negotiation").allocation).utility
    runs = [allocate(problem, "lns", seed=4, iterations=40, restart_after=5, max_stall=None,
                     milp_repair=False, time_limit=600) for _ in range(2)]
    assert runs[0].info["restarts"] >= 3
    assert runs[0].allocation == runs[1].allocation
    utilities = [u for _, u in runs[0].info["trajectory"]]
    assert all(b >= a for a, b in pairwise(utilities))
    assert start is not None and _utility(problem, runs[0]) >= start - 1e-9


def test_options_are_validated_once_and_printable() -> None:
    from missionopt.allocation.lns import LnsOptions

    with pytest.raises(ValueError, match="destroy_min <= destroy_max"):
        LnsOptions(destroy_min=3, destroy_max=2)
    with pytest.raises(ValueError, match="kick_share must be in"):
        LnsOptions(kick_share=1.5)
    with pytest.raises(ValueError, match="has no option 'colour'"):
        allocate(random_problem(1, 3, 2), "lns", colour="red")
    text = str(LnsOptions(iterations=7))
    assert "iterations = 7" in text and "max_stall = 20" in text and "stall_share = 0.5" in text


def test_an_options_object_and_keywords_run_the_same_search() -> None:
    from missionopt.allocation.lns import LnsOptions

    problem = random_problem(44, 4, 3, force_coalitions=True)
    by_keywords = allocate(problem, "lns", seed=3, iterations=12, milp_repair=False)
    by_object = allocate(problem, "lns", seed=3,
                         options=LnsOptions(iterations=12, milp_repair=False))
    assert by_object.allocation == by_keywords.allocation
    assert by_object.info["iterations"] == by_keywords.info["iterations"] == 12
    assert by_object.info["stopped"] == "iterations"
    stalled = allocate(problem, "lns", seed=3, max_stall=3, milp_repair=False, time_limit=600)
    assert stalled.info["stopped"] == "stall"


SMALL = Path(__file__).resolve().parents[1] / "benchmarks" / "small"
# Repairs without the MILP's time limit and short annealing: the iterations (and where the
# stall criterion can stop them, never before max_stall quiet ones) depend on the seed alone.
QUICK = {"milp_repair": False, "anneal_steps": 2000, "time_limit": 30}


def test_lns_stops_early_where_the_negotiation_plan_is_already_optimal() -> None:
    problem = AllocationProblem.from_scenario(load_scenario(SMALL / "cf-3x2-s32-000.toml"))
    optimum = _utility(problem, allocate(problem, "brute"))
    assert _utility(problem, allocate(problem, "negotiation")) == pytest.approx(optimum)
    result = allocate(problem, "lns", seed=0, **QUICK)
    # No new best ever: the quiet share is 1, so max_stall (20) quiet iterations end it (the
    # criterion used to be 500 iterations: the whole budget).
    assert result.info["stopped"] == "stall" and result.info["iterations"] == 20
    assert (result.termination, result.solution_status) == (Termination.OPTIMAL,
                                                            SolutionStatus.FEASIBLE)
    assert _utility(problem, result) == pytest.approx(optimum)


@pytest.mark.parametrize("name", ["cf-3x3-s33-000", "cf-5x3-s53-000", "cf-4x3-s43-001"])
def test_lns_stopped_by_its_stall_criterion_still_finds_its_improvements(name) -> None:
    problem = AllocationProblem.from_scenario(load_scenario(SMALL / f"{name}.toml"))
    optimum = _utility(problem, allocate(problem, "brute"))
    start = _utility(problem, allocate(problem, "negotiation"))
    result = allocate(problem, "lns", seed=0, **QUICK)
    assert result.info["stopped"] == "stall"
    assert start < optimum - 1.0 and _utility(problem, result) == pytest.approx(optimum)


def test_lns_builds_its_repair_model_within_its_own_budget() -> None:
    """Without a solve deadline, lns's own budget bounds the repair model's build and its
    hand-over to HiGHS too (1.8 s at 6 x 20: 'solve --allocator lns --time-limit 2' ended
    at 3.9 s); out of it lns repairs greedily."""
    problem = random_problem(902, 8, 8, 3, force_coalitions=True)
    result = allocate(problem, "lns", seed=1, time_limit=1e-4)
    _utility(problem, result)
    assert "expired while the repair MILP was" in result.info["milp_error"]
    assert "milp" not in result.info.get("operators", {})


def test_no_reward_at_stake_is_searched_without_annealing() -> None:
    # Every value 0: the annealer's start temperature, a share of the mean reward, was 0 and
    # lns divided by it (ZeroDivisionError); now the greedy plan stands for that step.
    from dataclasses import replace

    problem = random_problem(903, 4, 4, 2, force_coalitions=True)
    unvalued = replace(problem, value=problem.value * 0.0)
    # Restarting after every iteration reaches the annealing restart at once.
    result = allocate(unvalued, "lns", seed=2, iterations=6, time_limit=60, max_stall=None,
                      restart_after=1)
    assert result.solution_status is SolutionStatus.FEASIBLE
    assert _utility(unvalued, result) <= 0.0  # only the cost term of Eq. 6 is left
