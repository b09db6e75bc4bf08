"""The route bound (column generation) and the milp-cg allocator: a valid bound on every plan,
the brute-force optimum on tiny instances, the MILP's optimum on benchmarks/small."""

from __future__ import annotations

import math
import time
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from instances import random_problem

from missionopt.allocation import AllocationProblem, allocate, evaluate, straight_legs
from missionopt.allocation.routes import excluded, route_bound
from missionopt.budget import Budget
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import load_scenario

SMALL = Path(__file__).resolve().parents[1] / "benchmarks" / "small"
KINDS = {
    "plain": {},
    "coalitions": {"force_coalitions": True},
    "coalitions-optional": {"force_coalitions": True, "serve_all": False},
    "scarce-optional": {"scarce": True, "serve_all": False},
    "range-detours": {"tight_range": True, "detours": True, "serve_all": False},
    "detours": {"detours": True},
}
SHAPES = [(2, 2), (3, 2), (3, 3), (4, 3), (2, 3)]
FAST = {"lns_share": 0.0}  # the negotiation plan as the incumbent: keeps the tests short


def _tiny(kind: str, count: int = 10) -> list[AllocationProblem]:
    return [random_problem(7000 + 100 * len(kind) + seed, *SHAPES[seed % len(SHAPES)],
                           **KINDS[kind]) for seed in range(count)]


def _members(plan) -> tuple[set, set, set]:
    visits = {(i, j) for i, seq in enumerate(plan.sequences) for j in seq}
    arcs = {(i, a, b) for i, seq in enumerate(plan.sequences) for a, b in pairwise(seq)}
    starts = {(i, seq[0]) for i, seq in enumerate(plan.sequences) if seq}
    return visits, arcs, starts


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_route_bound_is_above_the_optimum_and_keeps_its_elements(kind: str) -> None:
    """Every bound the relaxation returns is at least the brute-force optimum, and fixing
    against a threshold just below the optimum never excludes a part of the optimal plan."""
    for problem in _tiny(kind):
        oracle = allocate(problem, "brute")
        if oracle.solution_status is not SolutionStatus.OPTIMAL:
            continue
        routes = route_bound(problem, plans=[oracle.allocation])
        assert routes.bound is not None, (problem.name, routes.reason)
        assert routes.converged, problem.name
        opt = oracle.bound
        assert routes.bound >= opt - 1e-9 * max(1.0, abs(opt)), (problem.name, routes.bound, opt)
        for history_bound in (b for _, b in routes.history):
            assert history_bound >= routes.bound
        visits, arcs, starts = excluded(routes, opt - 1e-6 * max(1.0, abs(opt)))
        used_visits, used_arcs, used_starts = _members(oracle.allocation)
        assert not visits & used_visits, problem.name
        assert not arcs & used_arcs, problem.name
        assert not starts & used_starts, problem.name


def _relaxed_routes(relax, i: int, prices, cap: int = 200_000) -> list[tuple[float, list[int]]]:
    """Every route of UAV i in the relaxation (revisits allowed, no immediate returns), valued
    in the pricing's arithmetic: each arrival rounded down to the grid; OverflowError past
    ``cap`` routes."""
    grid, p = relax.grid, relax.problem
    legs, latest, charge, bonus = relax.legs[i], relax.latest[i], prices.charge, prices.bonus(i)
    allowed = [int(m) for m in np.flatnonzero(relax.cand[i])]
    found: list[tuple[float, list[int]]] = []

    def extend(path: list[int], b: int, value: float) -> None:
        found.append((value, path))
        if len(found) > cap:
            raise OverflowError
        k = path[-1]
        for m in allowed:
            a = grid[b] + legs[k, m]
            if m == k or (len(path) > 1 and path[-2] == m) or a > latest[m]:
                continue
            step = (max(relax.reward[m] * math.exp(-p.beta * grid[b])
                        * math.exp(-p.beta * legs[k, m]) - charge[m], 0.0)
                    + bonus[m] - relax.cost[i] * a)
            extend([*path, m], int(np.searchsorted(grid, a, side="right")) - 1, value + step)

    for m in allowed:
        a = relax.start[i, m]
        if a <= latest[m]:
            gain = (max(relax.reward[m] * math.exp(-p.beta * a) - charge[m], 0.0) + bonus[m]
                    - relax.cost[i] * a)
            extend([m], int(np.searchsorted(grid, a, side="right")) - 1, gain)
    return found


def test_fixing_values_are_the_best_routes_through_each_element() -> None:
    """What fixing reads (the best relaxed route through a target, through an arc) is exactly
    the best over every route of the relaxation, enumerated: an overstated value fixes
    nothing (a join allowing a -> k -> a put every visit of a 6 x 20 instance 1.6 or more
    above its best route, so not one membership was fixed at a gap of 1.5e-5)."""
    checked = 0
    for seed in range(12):
        problem = random_problem(9100 + seed, *SHAPES[seed % len(SHAPES)])
        routes = route_bound(problem)
        relax, prices = routes.relaxation, routes.multipliers
        if relax is None or prices is None:
            continue
        for i in range(problem.n_uavs):
            priced = relax.price(i, prices)
            visit, arc = relax.through(i, prices, priced)
            try:
                enumerated = _relaxed_routes(relax, i, prices)
            except OverflowError:
                continue
            m_count = problem.n_targets
            want_visit, want_arc = np.full(m_count, -np.inf), np.full((m_count, m_count), -np.inf)
            for value, path in enumerated:
                for k in path:
                    want_visit[k] = max(want_visit[k], value)
                for a, b in pairwise(path):
                    want_arc[a, b] = max(want_arc[a, b], value)
            np.testing.assert_allclose(visit, want_visit, rtol=0, atol=1e-9)
            np.testing.assert_allclose(arc, want_arc, rtol=0, atol=1e-9)
            best = max((value for value, _ in enumerated), default=-np.inf)
            np.testing.assert_allclose(np.max(priced[4], initial=-np.inf), best, atol=1e-9)
            checked += 1
    assert checked >= 20


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_milp_cg_reaches_the_brute_force_optimum(kind: str) -> None:
    for problem in _tiny(kind, 6):
        oracle = allocate(problem, "brute")
        result = allocate(problem, "milp-cg", seed=0, time_limit=60, **FAST)
        assert (result.termination, result.solution_status) == (
            oracle.termination, oracle.solution_status), problem.name
        if oracle.solution_status is not SolutionStatus.OPTIMAL:
            continue
        verdict = evaluate(problem, result.allocation)
        assert verdict.feasible, problem.name
        assert verdict.utility == pytest.approx(oracle.bound, rel=1e-6, abs=1e-6)
        assert result.bound >= verdict.utility
        assert result.bound >= oracle.bound - 1e-9 * max(1.0, abs(oracle.bound))


def test_milp_cg_matches_the_milp_on_the_small_suite() -> None:
    """On one instance of each size of benchmarks/small (the -002 ones, which the MILP proves
    within a second or two), milp-cg proves the MILP's optimum, and its bound and the route
    bound are at or above every allocator's plan."""
    paths = sorted(SMALL.glob("cf-*-002.toml"))
    assert len(paths) == 12
    for path in paths:
        scenario = load_scenario(path)
        problem = AllocationProblem.from_scenario(scenario, straight_legs(scenario))
        milp = allocate(problem, "milp", seed=0, time_limit=30)
        ours = allocate(problem, "milp-cg", seed=0, time_limit=30, **FAST)
        routes = ours.info["route_bound"]["bound"]
        plans = [allocate(problem, name, seed=0, time_limit=0.5).allocation
                 for name in ("negotiation", "welfare", "lns")]
        plans += [milp.allocation, ours.allocation]
        values = [evaluate(problem, plan).utility for plan in plans
                  if evaluate(problem, plan).feasible]
        for value in values:
            assert ours.bound >= value - 1e-9 * max(1.0, abs(value)), path.name
            if routes is not None:
                assert routes >= value - 1e-9 * max(1.0, abs(value)), path.name
        if milp.solution_status is SolutionStatus.OPTIMAL:
            assert ours.solution_status is SolutionStatus.OPTIMAL, path.name
            assert ours.info["utility"] == pytest.approx(milp.info["utility"], rel=1e-6)


def test_route_bound_declines_zero_length_legs() -> None:
    problem = random_problem(5, 3, 3, coincident=True)
    routes = route_bound(problem)
    assert routes.bound is None and "leg" in routes.reason
    result = allocate(problem, "milp-cg", seed=0, time_limit=60, **FAST)
    oracle = allocate(problem, "brute")
    assert (result.termination, result.solution_status) == (oracle.termination,
                                                            oracle.solution_status)
    if oracle.solution_status is SolutionStatus.OPTIMAL:
        assert result.info["utility"] == pytest.approx(oracle.bound, rel=1e-6, abs=1e-6)


def test_milp_cg_rejects_bad_shares() -> None:
    problem = _tiny("plain", 1)[0]
    with pytest.raises(ValueError, match="lns_share"):
        allocate(problem, "milp-cg", lns_share=1.5)


def test_resource_multipliers_tighten_the_bound_and_stay_valid() -> None:
    """Relaxing coverage and load by multipliers (the default) never loosens the converged
    bound, keeps it above the optimum, and tightens it where resources run short."""
    tighter = 0
    for problem in _tiny("scarce-optional"):
        oracle = allocate(problem, "brute")
        plain = route_bound(problem, resources=False)
        ours = route_bound(problem)
        assert plain.converged and ours.converged, problem.name
        opt = oracle.bound
        assert ours.bound >= opt - 1e-9 * max(1.0, abs(opt)), (problem.name, ours.bound, opt)
        assert ours.bound <= plain.bound + 1e-6 * max(1.0, abs(plain.bound)), problem.name
        tighter += ours.bound < plain.bound - 1e-3 * max(1.0, abs(plain.bound))
    assert tighter >= 5


def test_route_bound_may_run_past_its_limit_until_it_converges() -> None:
    problem = random_problem(11, 4, 6)
    assert not route_bound(problem, bound_time=0.0).converged
    routes = route_bound(problem, bound_time=0.0, converge_time=600.0)
    assert routes.converged and routes.bound is not None


def test_milp_cg_searches_with_lns_when_the_bound_is_far_from_the_plan() -> None:
    """With more arcs left free by fixing than ``milp_max_arcs``, the rest of the time goes to lns
    from further seeds instead of the MILP; the plan and bound stay valid."""
    for problem in _tiny("scarce-optional", 4):
        oracle = allocate(problem, "brute")
        result = allocate(problem, "milp-cg", seed=0, time_limit=4, milp_max_arcs=0, **FAST)
        verdict = evaluate(problem, result.allocation)
        assert verdict.feasible and "milp" not in result.info, problem.name
        if result.solution_status is not SolutionStatus.OPTIMAL:
            assert result.info["restarts"], problem.name
            assert result.termination is Termination.TIME_LIMIT, problem.name
        assert result.bound >= oracle.bound - 1e-9 * max(1.0, abs(oracle.bound))
        assert verdict.utility <= oracle.bound + 1e-9 * max(1.0, abs(oracle.bound))


@pytest.mark.parametrize("kind", ["plain", "detours", "scarce-optional", "range-detours"])
def test_sparse_threaded_bound_and_the_scale_method_are_above_the_optimum(kind: str) -> None:
    """The swarm-scale configuration forced onto tiny instances: the route bound priced
    sparsely on two threads, warm-started at the optimum's own terms, is at or above the
    brute-force optimum (the ``detours`` tables break the triangle inequality: there only the
    horizon over all targets applies), and milp-cg's scale method returns a feasible plan at
    or below its bound."""
    for problem in _tiny(kind, 4):
        oracle = allocate(problem, "brute")
        if oracle.solution_status is not SolutionStatus.OPTIMAL:
            continue
        opt = oracle.bound
        for plans in ([], [oracle.allocation]):
            routes = route_bound(problem, plans=plans, sparse=True, workers=2)
            assert routes.bound is not None, (problem.name, routes.reason)
            assert routes.bound >= opt - 1e-9 * max(1.0, abs(opt)), (problem.name, routes.bound)
            # Its routes leave out worthless visits, not the plans making them: no fixing.
            assert excluded(routes, math.inf) == (set(), set(), set())
        result = allocate(problem, "milp-cg", seed=0, time_limit=0.5, scale=True)
        assert result.info.get("scale") is True
        verdict = evaluate(problem, result.allocation)
        assert verdict.feasible, problem.name
        assert result.bound is not None and result.bound >= verdict.utility
        assert result.bound >= opt - 1e-9 * max(1.0, abs(opt)), (problem.name, result.bound)


@pytest.mark.parametrize("sparse", [False, True])
def test_a_bound_stopped_by_its_budget_part_way_through_a_pass_is_valid(
        monkeypatch: pytest.MonkeyPatch, sparse: bool) -> None:
    """The deadline passing after the k-th UAV's pricing (a budget whose clock jumps past its
    deadline then) leaves a bound with the UAVs not priced bounded by their route caps: still
    at or above the optimum, whichever pass and UAV the budget stops."""
    from missionopt.allocation import routes as module

    real_price = module._Relaxation.price
    for problem in _tiny("scarce-optional", 4) + _tiny("plain", 4):
        oracle = allocate(problem, "brute")
        if oracle.solution_status is not SolutionStatus.OPTIMAL:
            continue
        opt = oracle.bound
        stopped = route_bound(problem, budget=Budget.seconds(0.0), sparse=sparse)  # no pricing
        assert stopped.bound is not None and stopped.bound >= opt - 1e-9 * max(1.0, abs(opt))
        for calls in (1, 2, 5, 11):
            count = {"priced": 0}

            def price(self, i, prices, count=count):
                count["priced"] += 1
                return real_price(self, i, prices)

            def clock(count=count, calls=calls):
                return time.monotonic() + (1e6 if count["priced"] >= calls else 0.0)

            monkeypatch.setattr(module._Relaxation, "price", price)
            routes = route_bound(problem, budget=Budget.seconds(60.0, clock=clock),
                                 sparse=sparse)
            monkeypatch.undo()
            assert routes.bound is not None, problem.name
            assert routes.bound >= opt - 1e-9 * max(1.0, abs(opt)), (problem.name, calls,
                                                                     routes.bound, opt)


def test_scale_bound_is_above_every_plan_on_small_and_paper_mc() -> None:
    """On three of benchmarks/small's -000 instances and paper-mc's 6x10-000, the bound of the
    scale method (sparse pricing, a short budget, so often stopped unconverged) is at or above
    every plan negotiation, cbba, lns and milp-cg find."""
    paths = [SMALL / f"cf-{n}x{m}-s{n}{m}-000.toml" for n, m in ((4, 3), (5, 4), (6, 4))]
    paths.append(SMALL.parent / "paper-mc" / "mc-6x10-s10-000.toml")
    for path in paths:
        scenario = load_scenario(path)
        problem = AllocationProblem.from_scenario(scenario, straight_legs(scenario))
        ours = allocate(problem, "milp-cg", seed=0, time_limit=1.5, scale=True)
        assert ours.bound is not None, path.name
        plans = [allocate(problem, name, seed=0, time_limit=1.0).allocation
                 for name in ("negotiation", "cbba", "lns")]
        plans += [ours.allocation, allocate(problem, "milp-cg", seed=0, time_limit=1.5,
                                            **FAST).allocation]
        for plan in plans:
            verdict = evaluate(problem, plan)
            if verdict.feasible:
                value = verdict.utility
                assert ours.bound >= value - 1e-9 * max(1.0, abs(value)), (path.name, value)
