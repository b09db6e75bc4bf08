"""Legs on demand (issue 14): the rounds fetch only the legs they read, and get exactly the
numbers the eager table holds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import MODELS
from instances import random_problem

from missionopt.allocation import RoundPlan, allocate
from missionopt.geometry import World
from missionopt.legs import LegsOnDemand
from missionopt.limits import Size, check_size, distinct_legs
from missionopt.paths import get_estimator
from missionopt.paths.tables import LegsFromPoses, leg_table
from missionopt.scenario import load_scenario


def _on_demand(problem) -> tuple[LegsOnDemand, list[int]]:
    """The problem's own legs served on demand, bounded below by 0.999 times the shortest
    over the UAVs; ``calls`` counts the legs fetched per call."""
    calls: list[int] = []

    def fill(requests):
        calls.append(len(requests))
        return [problem.start_leg[i, j] if o is None else problem.leg[i, o, j]
                for i, o, j in requests]

    return LegsOnDemand(0.999 * problem.start_leg, 0.999 * problem.leg.min(axis=0), fill), calls


def _records(rounds, allocator: str) -> list[dict]:
    """Round records; negotiation on demand counts only the coalitions of the applicants it
    fetched (``run_rounds``), so its ``candidates`` are left out."""
    drop = {"candidates"} if allocator == "negotiation" else set()
    return [{k: v for k, v in r.items() if k not in drop} for r in rounds]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("allocator", ["negotiation", "welfare"])
def test_rounds_on_demand_are_the_eager_rounds(seed: int, allocator: str) -> None:
    problem = random_problem(seed, 6, 9, detours=True)
    legs, calls = _on_demand(problem)
    eager = allocate(problem, allocator)
    lazy = allocate(problem, allocator, legs=legs)
    assert lazy.allocation == eager.allocation
    assert _records(lazy.rounds, allocator) == _records(eager.rounds, allocator)
    fetched = len(legs.known)
    assert fetched < problem.start_leg.size + problem.leg.size
    assert len(calls) < fetched  # batched across UAVs
    # Every fetched value is the table's, and every leg a sequence flies was fetched.
    table = legs.table()
    for i, seq in enumerate(lazy.allocation.sequences):
        for k, j in enumerate(seq):
            origin = seq[k - 1] if k else None
            assert (i, origin, j) in legs.known
            expected = problem.start_leg[i, j] if origin is None else problem.leg[i, origin, j]
            assert (table.start_leg[i, j] if origin is None
                    else table.leg[i, origin, j]) == expected


def test_rounds_on_demand_follow_a_hook_that_reestimates_rows() -> None:
    problem = random_problem(2, 5, 7, detours=True)

    def hook(target, coalition, previous):
        lengths = {i: problem.travel_time(i, previous[i], target) * problem.speed[i]
                   for i in coalition}
        rows = {i: problem.leg[i, target] * 1.3 for i in coalition if i % 2 == 0}
        return RoundPlan(lengths, rows)

    legs, _ = _on_demand(problem)
    eager = allocate(problem, "negotiation", feedback=hook)
    lazy = allocate(problem, "negotiation", feedback=hook, legs=legs)
    assert lazy.allocation == eager.allocation
    assert _records(lazy.rounds, "negotiation") == _records(eager.rounds, "negotiation")


@pytest.mark.parametrize("freespace", [False, True])
def test_on_demand_fill_matches_the_eager_table_on_the_legs_both_compute(freespace: bool) -> None:
    scenario = load_scenario(MODELS / "paper_5_2.toml")
    world = World.from_scenario(scenario)
    est = get_estimator("ph-pso", population=12, iterations=8, freespace=freespace)
    eager = leg_table(scenario, est, seed=5, world=world).table
    fill = LegsFromPoses(scenario, est, world, seed=5)
    legs = fill.on_demand()
    n, m = eager.start_leg.shape
    requests = [(i, None, j) for i in range(n) for j in range(m)]
    requests += [(i, a, b) for i in range(n) for a in range(m) for b in range(m) if a != b]
    got = legs.get(requests[::2]).tolist() + legs.get(requests[1::2]).tolist()
    order = requests[::2] + requests[1::2]
    for (i, o, j), length in zip(order, got, strict=True):
        expected = eager.start_leg[i, j] if o is None else eager.leg[i, o, j]
        assert length == expected
    from_table = sum(a.status == "free-space-table" for a in fill.cache.values())
    assert (from_table > 0) == freespace
    # Cached: asking again estimates nothing.
    before = fill.seconds
    legs.get(requests)
    assert fill.seconds == before
    # Every answer is at least its lower bound.
    assert np.all(legs.table().start_leg >= legs.start_bound)
    assert all(length >= legs.leg_bound[o, j] for (i, o, j), length in legs.known.items()
               if o is not None)


def test_an_arrival_heading_replaces_the_table_heading() -> None:
    scenario = load_scenario(MODELS / "paper_5_2.toml")
    world = World.from_scenario(scenario)
    est = get_estimator("ph-pso", population=12, iterations=8, freespace=False)
    arrivals: dict[tuple[int, int], float] = {}
    fill = LegsFromPoses(scenario, est, world, seed=5, arrivals=arrivals)
    table_leg = fill([(0, 0, 1)])[0]
    arrivals[(1, 0)] = math.pi + math.atan2(
        *np.subtract(scenario.targets[1].position, scenario.targets[0].position)[::-1])
    turned = fill([(1, 0, 1)])[0]
    assert turned > table_leg  # leaving target 0 facing away from target 1 costs a turn


def test_limits_count_distinct_legs() -> None:
    assert distinct_legs(Size(6, 30)) == 6 * 30 + 30 * 29
    assert distinct_legs(Size(6, 30, radii=2)) == 6 * 30 + 2 * 30 * 29
    scenario = load_scenario(MODELS / "paper_5_1.toml")
    check_size(scenario, "negotiation", "ph-pso", "cpso")


@pytest.mark.parametrize("model", ["paper_5_1", "paper_5_2", "forest_fire", "paper_5_1_dynamic"])
def test_shipped_models_give_the_same_coalitions_with_fast_legs_on_and_off(model: str) -> None:
    from missionopt.pipeline import plan

    scenario = load_scenario(MODELS / f"{model}.toml")
    fast, eager = plan(scenario, fast_legs=True), plan(scenario, fast_legs=False)
    assert fast.legs_estimated is not None and eager.legs_estimated is None
    assert fast.allocation.coalitions == eager.allocation.coalitions
    assert fast.allocation.sequences == eager.allocation.sequences
    # Not lower by more than the 0.5%, nor much higher.
    assert fast.planned.utility >= eager.planned.utility - 0.005 * abs(eager.planned.utility)
    assert fast.planned.utility <= eager.planned.utility + 0.02 * abs(eager.planned.utility)


@pytest.mark.parametrize("tight", [False, True])
def test_within_range_skips_the_chains_only_when_every_direct_leg_is_within(tight: bool) -> None:
    from missionopt.allocation.problem import RANGE_TOLERANCE, shortest_chain_lengths, within_range

    for seed in range(4):
        problem = random_problem(seed, 5, 8, tight_range=tight)
        chains = shortest_chain_lengths(problem)
        assert np.all(chains <= problem.start_leg + 1e-9)
        expected = chains <= problem.max_range[:, None] * (1 + RANGE_TOLERANCE)
        np.testing.assert_array_equal(within_range(problem), expected)
