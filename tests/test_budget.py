"""The budget every solver obeys: shares never outlast their parent, criteria compose, an
expired budget stops a solver at its first look, and ``solve`` and ``bench`` hand an
allocator the same share of the same ``--time-limit``."""

from __future__ import annotations

import pickle
import time
from pathlib import Path
from typing import Any

import pytest
from instances import random_problem

from missionopt.allocation import Allocation, AllocatorResult, allocate, register_allocator
from missionopt.bench.runner import RunSpec, execute
from missionopt.budget import (
    SPLIT,
    UNLIMITED,
    Budget,
    MaxIterations,
    NoImprovement,
    stage_budget,
    too_short,
)
from missionopt.pipeline import SolveOptions, plan
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
INSTANCE = ROOT / "benchmarks" / "small" / "cf-3x2-s32-000.toml"


class FakeClock:
    """A monotonic clock moved on by hand: no timed assertions."""

    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_a_budget_expires_at_its_deadline_and_not_before() -> None:
    clock = FakeClock()
    budget = Budget.seconds(10.0, clock=clock)
    assert budget.limited and budget.remaining() == 10.0 and not budget.expired()
    clock.now += 9.5
    assert budget.remaining() == pytest.approx(0.5) and not budget.expired()
    clock.now += 0.5
    assert budget.expired() and budget.remaining() == 0.0
    clock.now += 5.0
    assert budget.remaining() == 0.0  # never negative


def test_no_limit_never_expires() -> None:
    assert not UNLIMITED.limited and UNLIMITED.remaining() is None and not UNLIMITED.expired()
    assert Budget.seconds(None).remaining() is None
    assert UNLIMITED.share(0.5).remaining() is None


def test_a_share_takes_its_fraction_of_what_is_left_and_never_ends_after_its_parent() -> None:
    clock = FakeClock()
    parent = Budget.seconds(10.0, clock=clock)
    clock.now += 4.0  # 6 s left
    child = parent.share(0.5)
    assert child.remaining() == pytest.approx(3.0)
    assert parent.share(1.0).deadline == parent.deadline
    grandchild = child.share(1.0)
    assert grandchild.deadline <= child.deadline <= parent.deadline
    assert parent.capped(100.0).deadline == parent.deadline  # capped never extends it
    assert parent.capped(1.0).remaining() == pytest.approx(1.0)
    clock.now += 3.0
    assert child.expired() and not parent.expired()
    with pytest.raises(ValueError, match="fraction"):
        parent.share(1.5)


def test_a_child_is_expired_whenever_its_parent_is() -> None:
    clock = FakeClock()
    parent = Budget.seconds(None, clock=clock).until(MaxIterations(2))
    child = parent.share(0.5)
    assert not child.expired()
    parent.update()
    parent.update()
    assert parent.expired() and child.expired()


def test_criteria_compose_with_the_deadline() -> None:
    clock = FakeClock()
    budget = Budget.seconds(60.0, clock=clock).until(MaxIterations(5), NoImprovement(2))
    for best in (1.0, 2.0, 3.0):  # improving: neither criterion met
        budget.update(best)
        assert not budget.expired()
    budget.update(3.0)
    assert not budget.expired()
    budget.update(3.0)  # two iterations without improvement
    assert budget.expired()

    counted = Budget.seconds(60.0, clock=clock).until(MaxIterations(3))
    for best in (1.0, 2.0, 3.0):
        assert not counted.expired()
        counted.update(best)
    assert counted.expired()

    timed = Budget.seconds(1.0, clock=clock).until(MaxIterations(1000))
    clock.now += 2.0
    assert timed.expired()  # the deadline alone ends it


def test_the_tolerance_of_no_improvement() -> None:
    budget = Budget().until(NoImprovement(1, tolerance=0.5))
    budget.update(1.0)
    budget.update(1.4)  # within the tolerance: not an improvement
    assert budget.expired()


def test_a_budget_pickled_into_a_worker_keeps_its_instant() -> None:
    budget = Budget.seconds(30.0)
    copy = pickle.loads(pickle.dumps(budget.share(0.5)))
    assert copy.deadline == pytest.approx(budget.share(0.5).deadline, abs=1.0)
    assert copy.deadline <= budget.deadline and not copy.expired()


def test_the_split_of_a_solve() -> None:
    clock = FakeClock()
    budget = Budget.seconds(10.0, clock=clock)
    assert stage_budget(budget, "estimate").remaining() == pytest.approx(SPLIT.estimate * 10)
    assert stage_budget(budget, "allocate", planned=True).remaining() == pytest.approx(6.0)
    assert stage_budget(budget, "allocate").remaining() == pytest.approx(10.0)
    assert stage_budget(budget, "plan", left=3).remaining() == pytest.approx(3.0)
    assert stage_budget(budget, "rounds", left=5).remaining() == pytest.approx(1.0)
    clock.now += 100.0
    fallback = stage_budget(budget, "fallback", limit=10.0)
    assert fallback.remaining() == pytest.approx(1.0)  # its own, past the deadline
    assert too_short(stage_budget(budget, "plan"))
    assert not too_short(stage_budget(UNLIMITED, "plan"))
    with pytest.raises(ValueError, match="no stage"):
        stage_budget(budget, "follow")


@pytest.mark.parametrize("name", ["negotiation", "welfare", "pso", "lns", "negotiation-dist",
                                  "cbba"])
def test_a_solver_given_an_expired_budget_stops_at_its_first_look(name: str) -> None:
    problem = random_problem(5, 4, 5, 2, force_coalitions=True)
    result = allocate(problem, name, seed=0, budget=Budget(time.monotonic() - 1.0))
    assert result.termination is Termination.TIME_LIMIT, (name, result.termination,
                                                          result.message)


def test_allocate_takes_seconds_or_a_budget_never_both() -> None:
    problem = random_problem(5, 3, 3, 2)
    with pytest.raises(ValueError, match="not both"):
        allocate(problem, "negotiation", budget=UNLIMITED, time_limit=1.0)
    with pytest.raises(TypeError, match="Budget"):
        allocate(problem, "negotiation", budget=1.0)  # type: ignore[arg-type]


@pytest.fixture
def recorder():
    """An allocator that records the budget it is given and stops without a plan, so that
    the stage after it (the fallback) runs too."""
    seen: list[dict[str, Any]] = []

    def record(problem, *, seed=None, budget=UNLIMITED, feedback=None):
        seen.append({"limited": budget.limited, "remaining": budget.remaining(),
                     "parent": budget.parent})
        return AllocatorResult(Allocation.empty(problem), "t-recorder",
                               termination=Termination.TIME_LIMIT,
                               solution_status=SolutionStatus.NONE, seed=seed,
                               message="stopped at once")

    register_allocator("t-recorder", record, fallback="negotiation", replace=True)
    return seen


def test_solve_and_bench_give_the_allocator_the_same_share_of_the_same_limit(recorder) -> None:
    limit = 600.0
    scenario = load_scenario(INSTANCE)
    mission = plan(scenario, SolveOptions(estimator="straight", allocator="t-recorder",
                                          planner="none", seed=0, time_limit=limit))
    spec = RunSpec(suite="small", instance=INSTANCE.stem, path=str(INSTANCE),
                   n_uavs=len(scenario.uavs), n_targets=len(scenario.targets),
                   solver="t-recorder", seed=0, run_seed=1, estimator_seed=2,
                   estimator="straight", planner="none", time_limit=limit)
    row = execute(spec)
    solve_seen, bench_seen = recorder
    for seen in (solve_seen, bench_seen):
        # A share of the run's budget: all of what the (instant) estimator left, no more.
        assert seen["limited"] and seen["parent"] is not None
        assert 0.5 * limit < seen["remaining"] <= limit
    # The fallback stage runs in both: the plan is the negotiation heuristic's.
    assert mission.feasible and "negotiation heuristic" in mission.result.message
    assert row["feasible"] and "negotiation heuristic" in row["message"]
    assert row["utility"] == pytest.approx(mission.utility)
