"""The exact MILP: equal to the brute-force optimum, a valid bound, honest statuses, extensible."""

from __future__ import annotations

import math
from itertools import pairwise

import pyomo.environ as pyo
import pytest
from instances import identical_uavs_problem, random_problem

from missionopt.allocation import allocate, evaluate
from missionopt.allocation.milp import AllocationMILP
from missionopt.budget import Budget
from missionopt.results import SolutionStatus, Termination

KINDS = {
    "plain": {},
    "coalitions": {"force_coalitions": True},
    "coalitions-optional": {"force_coalitions": True, "serve_all": False},
    "scarce-optional": {"scarce": True, "serve_all": False},
    "scarce-all": {"scarce": True},
    "range-detours": {"tight_range": True, "detours": True, "serve_all": False},
    "coincident": {"coincident": True, "force_coalitions": True},
    # Three types: several knapsack covers and entry levels per target.
    "coalitions-3types": {"n_types": 3, "force_coalitions": True},
}
SEEDS_PER_KIND = 30  # 7 kinds x 30 + 15 = 225 instances
SEEDS = {"coalitions-3types": 15}  # brute force is slower with three types
SHAPES = [(2, 1), (2, 2), (3, 2), (3, 3), (4, 2), (2, 3), (4, 3), (3, 1)]


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-6 * max(1.0, abs(a), abs(b))


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_milp_optimum_equals_brute_force(kind: str) -> None:
    for seed in range(SEEDS.get(kind, SEEDS_PER_KIND)):
        n, m = SHAPES[seed % len(SHAPES)]
        problem = random_problem(1000 * len(kind) + seed, n, m, **KINDS[kind])
        oracle = allocate(problem, "brute")
        result = allocate(problem, "milp", seed=0)
        name = f"{kind}/{problem.name}"
        assert (result.termination, result.solution_status) == (
            oracle.termination, oracle.solution_status), name
        if oracle.solution_status is not SolutionStatus.OPTIMAL:
            continue
        evaluation = evaluate(problem, result.allocation)
        assert evaluation.feasible, (name, evaluation.violations)
        assert _close(evaluation.utility, oracle.bound), (name, evaluation.utility, oracle.bound)
        assert result.info["utility"] == pytest.approx(evaluation.utility, rel=1e-12, abs=1e-12)
        assert result.bound >= evaluation.utility, name
        assert result.info["gap"] <= 1e-6, name


def _fix_plan(milp: AllocationMILP, sequences: tuple[tuple[int, ...], ...]) -> None:
    """Fix memberships, service and every UAV's route to these sequences."""
    model = milp.model
    member = {(i, j) for i, seq in enumerate(sequences) for j in seq}
    for (i, j), var in model.x.items():
        if not var.fixed:
            var.fix(int((i, j) in member))
    for j, var in model.y.items():
        if not var.fixed:
            var.fix(int(any(j in seq for seq in sequences)))
    for i, j in model.P:
        seq = sequences[i]
        model.start[i, j].fix(int(bool(seq) and seq[0] == j))
        model.end[i, j].fix(int(bool(seq) and seq[-1] == j))
    arcs = {(i, a, b) for i, seq in enumerate(sequences) for a, b in pairwise(seq)}
    for key in model.A:
        model.arc[key].fix(int(key in arcs))


@pytest.mark.parametrize("kind", ["coalitions", "coalitions-3types", "coalitions-optional",
                                  "range-detours"])
def test_the_optimal_plan_satisfies_every_cut(kind: str) -> None:
    """The brute-force optimum, fixed in the model, stays feasible under all valid
    inequalities (entry levels, knapsack covers, reward cuts) and scores exactly."""
    checked = 0
    for seed in range(12):
        n, m = [(3, 2), (3, 3), (4, 2), (4, 3)][seed % 4]
        problem = random_problem(500 + seed, n, m, **KINDS[kind])
        oracle = allocate(problem, "brute")
        if oracle.solution_status is not SolutionStatus.OPTIMAL:
            continue
        milp = AllocationMILP(problem, symmetry_breaking=False)
        _fix_plan(milp, tuple(tuple(s) for s in oracle.allocation.sequences))
        result = milp.solve(seed=0)
        assert result.solution_status is SolutionStatus.OPTIMAL, (
            kind, seed, result.termination, result.message)
        assert _close(result.info["utility"], oracle.bound), (kind, seed)
        assert result.bound >= oracle.bound - 1e-6 * max(1.0, abs(oracle.bound))
        checked += 1
    assert checked >= 6


def test_result_reports_gap_status_nodes_and_timings() -> None:
    problem = random_problem(7, 3, 2, force_coalitions=True)
    result = allocate(problem, "milp", seed=3)
    assert result.solution_status is SolutionStatus.OPTIMAL and result.solver == "milp"
    assert set(result.timings) == {"build", "solve"}
    assert result.info["termination"] == "convergenceCriteriaSatisfied"
    assert result.info["nodes"] >= 0 and result.info["iterations"] >= 1
    assert result.bound >= result.info["utility"]
    assert math.isclose(result.bound, result.info["utility"], rel_tol=1e-6, abs_tol=1e-6)


def test_no_time_for_highs_still_returns_the_empty_plan_and_the_trivial_bound() -> None:
    # Without extra objective terms the empty plan (serve_all off) is the first incumbent and
    # every target's reward at its earliest time a bound, even before HiGHS runs once.
    problem = random_problem(4, 8, 6, 3, force_coalitions=True, serve_all=False)
    result = allocate(problem, "milp", time_limit=0.0, seed=0)
    assert result.termination is Termination.TIME_LIMIT and result.info["utility"] == 0.0
    assert result.bound is not None and math.isfinite(result.bound) and result.bound > 0
    assert evaluate(problem, result.allocation).feasible


def test_infeasible_when_resources_run_out_and_all_must_be_served() -> None:
    problem = random_problem(11, 3, 3, scarce=True, serve_all=True)
    result = allocate(problem, "milp")
    assert result.termination is Termination.INFEASIBLE
    assert result.bound is None and "short" in result.message


def test_time_limited_solve_is_honest() -> None:
    problem = random_problem(4, 8, 6, 3, force_coalitions=True, serve_all=False)
    result = allocate(problem, "milp", time_limit=1.0, seed=0)
    assert (result.termination is Termination.TIME_LIMIT
            or result.solution_status is SolutionStatus.OPTIMAL)
    evaluation = evaluate(problem, result.allocation)
    assert evaluation.feasible  # serve_all is off, so even the empty plan is a valid incumbent
    assert result.bound is not None and result.bound >= evaluation.utility
    if result.termination is Termination.TIME_LIMIT:
        assert result.info["gap"] is None or result.info["gap"] > 1e-6
    else:
        assert result.info["gap"] <= 1e-6


def test_extension_constraint_is_respected() -> None:
    problem = random_problem(21, 3, 2, force_coalitions=True, serve_all=False)
    base = AllocationMILP(problem).solve()
    served = {j: members for j, members in base.allocation.coalitions.items() if members}
    assert served, "instance should serve something"
    j, members = next(iter(sorted(served.items())))
    i = members[0]
    milp = AllocationMILP(problem)
    milp.model.forbid = pyo.Constraint(expr=milp.model.x[i, j] == 0)
    restricted = milp.solve(Budget.seconds(30))
    assert restricted.solution_status is SolutionStatus.OPTIMAL
    assert i not in restricted.allocation.coalitions.get(j, ())
    assert restricted.info["utility"] <= base.info["utility"] + 1e-9
    assert restricted.bound >= restricted.info["utility"]


def test_extension_objective_term_changes_the_plan() -> None:
    problem = random_problem(21, 3, 2, force_coalitions=True, serve_all=False)
    milp = AllocationMILP(problem)
    milp.add_objective_term(-1000.0 * sum(milp.model.y[j] for j in milp.model.J))
    result = milp.solve()
    assert result.solution_status is SolutionStatus.OPTIMAL
    assert result.allocation.coalitions == {}
    assert result.bound == pytest.approx(0.0, abs=1e-6)


def test_interchangeable_uavs_with_symmetry_breaking_keep_the_optimum() -> None:
    for seed in range(4):
        problem = identical_uavs_problem(seed, n_copies=3, n_targets=2)
        oracle = allocate(problem, "brute")
        for symmetry in (True, False):
            result = allocate(problem, "milp", symmetry_breaking=symmetry)
            assert (result.termination, result.solution_status) == (oracle.termination,
                                                                    oracle.solution_status)
            if oracle.solution_status is SolutionStatus.OPTIMAL:
                assert _close(result.info["utility"], oracle.bound)


def test_integer_consumption_reads_the_plan_from_the_model() -> None:
    problem = random_problem(8, 3, 2, force_coalitions=True)
    oracle = allocate(problem, "brute")
    result = AllocationMILP(problem, integer_consumption=True).solve()
    assert result.solution_status is SolutionStatus.OPTIMAL
    assert evaluate(problem, result.allocation).feasible
    assert _close(result.info["utility"], oracle.bound)


def test_rejects_objectives_that_reward_lateness() -> None:
    problem = random_problem(1, 2, 1)
    bad = type(problem)(**{**problem.__dict__, "w2": -0.1})
    with pytest.raises(ValueError, match="w2 >= 0"):
        AllocationMILP(bad)


def test_start_plan_is_the_first_incumbent() -> None:
    """A plan handed to solve() as a start is the incumbent of a solve that stops after one
    chord MILP, and a full solve from it still proves the optimum."""
    for seed in range(4):
        problem = random_problem(700 + seed, 4, 3, 3, force_coalitions=True)
        oracle = allocate(problem, "brute")
        assert oracle.solution_status is SolutionStatus.OPTIMAL
        milp = AllocationMILP(problem, symmetry_breaking=False)
        result = milp.solve(seed=0, start=oracle.allocation, max_iterations=1)
        assert result.info["utility"] == pytest.approx(oracle.bound, rel=1e-6)
        assert result.bound >= oracle.bound - 1e-6 * max(1.0, oracle.bound)
        full = allocate(problem, "milp", seed=0, start=oracle.allocation)
        assert full.solution_status is SolutionStatus.OPTIMAL
        assert _close(full.info["utility"], oracle.bound)


def test_named_blocks_can_be_left_out_switched_off_or_replaced() -> None:
    from missionopt.allocation.milp import BLOCKS, resources_block

    problem = random_problem(7, 4, 3, force_coalitions=True)
    full = AllocationMILP(problem)
    assert all(full.model.find_component(name) is not None for name in BLOCKS)
    reference = full.solve(seed=0)
    bare = AllocationMILP(problem, blocks={"cuts": None})
    assert bare.model.find_component("cuts") is None
    bare.model.lateness.deactivate()
    result = bare.solve(seed=0)
    assert reference.solution_status is result.solution_status is SolutionStatus.OPTIMAL
    assert math.isclose(result.info["utility"], reference.info["utility"], rel_tol=1e-6)
    built = []

    def resources(milp, block):
        built.append(block.local_name)
        resources_block(milp, block)

    AllocationMILP(problem, blocks={"resources": resources})
    assert built == ["resources"]
    with pytest.raises(ValueError, match="unknown MILP blocks nope"):
        AllocationMILP(problem, blocks={"nope": None})


class _Clock:
    """A budget's clock, moved on by hand (no timed tests)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_build_out_of_time_stops_between_blocks_and_returns_the_start_plan():
    """A build past its time limit leaves the later blocks out and the solve returns the start
    plan at once with status time_limit (HiGHS not run), never a half model to HiGHS."""
    from missionopt.allocation import milp as milp_module

    clock = _Clock()
    problem = random_problem(700, 4, 3, 3, force_coalitions=True)
    plan = allocate(problem, "brute").allocation

    def slow_timing(milp, block):  # the timing block "takes" 20 s of a 10 s budget
        milp_module.timing_block(milp, block)
        clock.now += 20.0

    milp = AllocationMILP(problem, budget=Budget.seconds(10.0, clock=clock),
                          blocks={"timing": slow_timing})
    assert milp.interrupted == "the lateness block"
    assert milp.model.find_component("timing") is not None
    assert milp.model.find_component("lateness") is None
    result = milp.solve(start=plan)
    assert result.termination is Termination.TIME_LIMIT and result.info["termination"] == "not run"
    assert result.allocation == plan and "while building the model" in result.message
    assert result.bound >= evaluate(problem, plan).utility


def test_loading_the_model_into_highs_stops_between_chunks(monkeypatch):
    """The hand-over to HiGHS checks the clock between chunks of rows: out of time it keeps
    nothing (the next solve loads again) and the solve returns with status time_limit."""
    from missionopt.allocation import milp as milp_module

    clock = _Clock()
    monkeypatch.setattr(milp_module, "_LOAD_CHUNK", 5)
    problem = random_problem(11, 4, 4, 3, force_coalitions=True, serve_all=False)
    milp = AllocationMILP(problem)
    added: list[int] = []
    real_factory = milp_module.SolverFactory

    def counting_solver(*args, **kwargs):
        solver = real_factory(*args, **kwargs)
        original = solver.add_constraints

        def add_constraints(rows):
            added.append(len(rows))
            clock.now += 1.0  # each chunk "takes" a second
            return original(rows)

        solver.add_constraints = add_constraints
        return solver

    monkeypatch.setattr(milp_module, "SolverFactory", counting_solver)
    result = milp.solve(Budget.seconds(3.5, clock=clock), seed=0)
    assert len(added) == 4 and milp._solver is None  # 4 chunks started before 3.5 s passed
    assert result.termination is Termination.TIME_LIMIT and result.info["termination"] == "not run"
    assert "handing the model to HiGHS" in result.message
    assert milp.solve(seed=0).solution_status is SolutionStatus.OPTIMAL


@pytest.mark.parametrize("fallback", ["negotiation", "welfare"])
def test_no_false_infeasible_at_extreme_valid_time_scales(tmp_path, monkeypatch,
                                                           fallback: str) -> None:
    """A UAV at 1e-3 m/s (arrival times near 1e10 s, within the documented bounds) made HiGHS
    call the model infeasible; the plan of milp's registered fallback proves it is not."""
    import dataclasses

    from missionopt.pipeline import SolveOptions
    from missionopt.pipeline.stages import estimated_problem
    from missionopt.registry import ALLOCATORS
    from missionopt.scenario import load_scenario

    path = tmp_path / "slow.toml"
    path.write_text("""name = "slow"
[region]
bounds = [-1e7, -1e7, 1e7, 1e7]
[[uavs]]
id = "U1"
position = [-9e6, -9e6]
heading = 0.0
resources = [1]
speed = 1e-3
min_turn_radius = 1.0
max_range = 1e12
[[uavs]]
id = "U2"
position = [9e6, 9e6]
heading = 0.0
resources = [1]
speed = 50.0
min_turn_radius = 1.0
max_range = 1e12
[[targets]]
id = "T1"
position = [0.0, 0.0]
requirement = [1]
value = 50.0
[[targets]]
id = "T2"
position = [5e6, -5e6]
requirement = [1]
value = 50.0
""")
    problem = estimated_problem(load_scenario(path), SolveOptions(
        estimator="straight", allocator="milp", planner="none"), 0, None)
    monkeypatch.setitem(ALLOCATORS.entries, "milp",
                        dataclasses.replace(ALLOCATORS.get("milp"), fallback=fallback))
    result = allocate(problem, "milp", seed=0)
    assert result.termination is not Termination.INFEASIBLE
    assert result.info.get("witness") == fallback
    verdict = evaluate(problem, result.allocation)
    assert verdict.feasible
    assert result.bound is not None and result.bound >= verdict.utility
