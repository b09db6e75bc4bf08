"""The exact allocators under the model's rules: brute force = milp = milp-cg on tiny instances
with time windows, service times, precedences and assignment rules, each kind alone and mixed;
bounds certified; rules of a user's own class honoured (or refused without an exact form)."""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pyomo.environ as pyo
import pytest

from missionopt.allocation import AllocationProblem, allocate, evaluate
from missionopt.allocation.constraints import (
    Constraint,
    Forbid,
    MaxCoalition,
    MaxTargets,
    PlanView,
    Precedence,
    Require,
    UnsupportedModel,
)
from missionopt.allocation.milp import AllocationMILP
from missionopt.allocation.routes import route_bound
from missionopt.results import SolutionStatus, Termination

KINDS = ("earliest", "latest", "service", "precedence", "forbid", "require", "max_coalition",
         "max_targets")
RTOL = 1e-6


def constrained(seed: int, n: int, m: int, kinds: Iterable[str],
                serve_all: bool = False) -> AllocationProblem:
    """A random instance (straight legs in a 2 km square) with the given kinds drawn at
    random: windows within a few minutes, services up to 30 s, one precedence, forbids, a
    require, a max_coalition and a max_targets."""
    kinds = set(kinds)
    rng = np.random.default_rng(seed)
    uav = rng.uniform(0, 2000, (n, 2))
    tgt = rng.uniform(0, 2000, (m, 2))
    start_leg = np.linalg.norm(uav[:, None] - tgt[None], axis=-1)
    leg = np.broadcast_to(np.linalg.norm(tgt[:, None] - tgt[None], axis=-1), (n, m, m)).copy()
    resources = rng.integers(1, 3, (n, 2))
    requirement = rng.integers(0, 3, (m, 2))
    requirement[~requirement.any(axis=1), 0] = 1
    earliest = latest = service = None
    rules: list[Constraint] = []
    if "earliest" in kinds:
        earliest = rng.uniform(0, 150, m) * (rng.random(m) < 0.7)
    if "latest" in kinds:
        base = np.zeros(m) if earliest is None else earliest
        latest = base + rng.uniform(60, 250, m)
        latest[rng.random(m) < 0.3] = math.inf
    if "service" in kinds:
        service = rng.uniform(0, 30, m)
    if "precedence" in kinds:
        a, b = rng.choice(m, 2, replace=False)
        rules.append(Precedence(int(a), int(b), float(rng.choice([0.0, rng.uniform(0, 40)]))))
    if "forbid" in kinds:
        rules.append(Forbid(int(rng.integers(n)), int(rng.integers(m))))
        if rng.random() < 0.3:
            rules.append(Forbid(int(rng.integers(n)), None))
    if "require" in kinds:
        i, j = int(rng.integers(n)), int(rng.integers(m))
        if not any(isinstance(r, Forbid) and r.uav == i and r.target in (None, j)
                   for r in rules):
            rules.append(Require(i, j))
    if "max_coalition" in kinds:
        rules.append(MaxCoalition(1 + int(rng.integers(2)),
                                  None if rng.random() < 0.5 else int(rng.integers(m))))
    if "max_targets" in kinds:
        rules.append(MaxTargets(1 + int(rng.integers(2)),
                                None if rng.random() < 0.5 else int(rng.integers(n))))
    return AllocationProblem(
        uav_ids=tuple(f"U{i + 1}" for i in range(n)),
        target_ids=tuple(f"T{j + 1}" for j in range(m)),
        resources=resources.astype(np.int64), requirement=requirement.astype(np.int64),
        value=rng.uniform(10, 30, m), speed=rng.uniform(15, 40, n),
        max_range=np.full(n, 40000.0), start_leg=start_leg, leg=leg,
        beta=float(rng.uniform(0.005, 0.02)), serve_all=serve_all,
        earliest=earliest, latest=latest, service=service, constraints=tuple(rules),
        name=f"c{seed}-{n}x{m}-{'+'.join(sorted(kinds))}")


def paper_model(problem: AllocationProblem) -> AllocationProblem:
    return replace(problem, earliest=None, latest=None, service=None, constraints=())


def close(a: float, b: float) -> bool:
    return abs(a - b) <= RTOL * max(1.0, abs(a), abs(b))


def check_exact(problem: AllocationProblem) -> float | None:
    """brute (pruned and plain) = milp = milp-cg; their bounds and milp-cg's route bound at
    least the optimum; every plan feasible. The optimum (None when infeasible)."""
    brute = allocate(problem, "brute")
    plain = allocate(problem, "brute", prune=False)
    # Small shares for milp-cg's lns and route bound: tiny instances need little of either.
    results = {"milp": allocate(problem, "milp", seed=0),
               "milp-cg": allocate(problem, "milp-cg", seed=0, time_limit=20, lns_share=0.02,
                                   bound_share=0.05, plan_share=0.02)}
    if plain.termination is Termination.INFEASIBLE:
        assert brute.termination is Termination.INFEASIBLE
        for name, result in results.items():
            assert result.termination is Termination.INFEASIBLE, (name, result.termination,
                                                                  result.message)
        return None
    best = evaluate(problem, plain.allocation)
    assert plain.solution_status is brute.solution_status is SolutionStatus.OPTIMAL
    assert best.feasible
    assert close(evaluate(problem, brute.allocation).utility, best.utility)
    for name, result in results.items():
        verdict = evaluate(problem, result.allocation)
        assert result.solution_status is SolutionStatus.OPTIMAL, (name, result.termination,
                                                                  result.message)
        assert verdict.feasible, (name, verdict.violations)
        assert close(verdict.utility, best.utility), (name, verdict.utility, best.utility)
        assert result.bound >= best.utility - RTOL * max(1.0, abs(best.utility)), name
    relaxed = route_bound(problem, bound_time=1.0).bound
    assert relaxed is None or relaxed >= best.utility - RTOL * max(1.0, abs(best.utility))
    return best.utility


# (seed, UAVs, targets, kinds, serve_all): each rule binds (the paper's model of the same
# instance has another optimum).
CASES = [
    (3, 3, 2, ("earliest",), False),
    (37, 3, 3, ("latest",), False),
    (5, 3, 4, ("service",), False),
    (2, 2, 4, ("precedence",), False),
    (4, 4, 2, ("forbid",), False),
    (0, 2, 3, ("require",), False),
    (25, 3, 3, ("max_coalition",), False),
    (26, 2, 4, ("max_targets",), False),
    (1, 3, 3, KINDS, True),
    (2, 2, 4, KINDS, False),
    (0, 2, 3, ("earliest", "service", "precedence", "require"), False),
    (1, 3, 3, ("latest", "forbid", "max_targets", "max_coalition"), True),
]


@pytest.mark.parametrize(("seed", "n", "m", "kinds", "serve_all"), CASES,
                         ids=[f"{c[0]}-{c[1]}x{c[2]}-{'+'.join(c[3])}" for c in CASES])
def test_brute_milp_and_milp_cg_agree_under_rules(seed: int, n: int, m: int,
                                                  kinds: tuple[str, ...],
                                                  serve_all: bool) -> None:
    problem = constrained(seed, n, m, kinds, serve_all)
    optimum = check_exact(problem)
    assert optimum is not None
    free = allocate(paper_model(problem), "brute")
    assert not close(evaluate(paper_model(problem), free.allocation).utility, optimum)


def test_a_required_member_that_gives_nothing_joins_and_its_target_is_served() -> None:
    # U2 carries nothing T1 needs and T1 is worth less than the flight: without the rule
    # nobody flies.
    problem = AllocationProblem(
        uav_ids=("U1", "U2"), target_ids=("T1",),
        resources=np.array([[1, 0], [0, 1]]), requirement=np.array([[1, 0]]),
        value=np.array([0.01]), speed=np.array([20.0, 30.0]), max_range=np.full(2, 1e5),
        start_leg=np.array([[500.0], [800.0]]), leg=np.zeros((2, 1, 1)), serve_all=False,
        constraints=(Require(1, 0),))
    assert check_exact(problem) is not None
    for name in ("brute", "milp"):
        plan = allocate(problem, name).allocation
        assert sorted(plan.coalitions[0]) == [0, 1], name


def test_interchangeable_uavs_told_apart_by_a_rule_keep_the_optimum() -> None:
    # Identical UAVs, one each on T1 and T2 is optimal; require U1 at T1: symmetry breaking
    # that ordered U1's targets first would leave only worse plans.
    rng = np.random.default_rng(3)
    tgt = rng.uniform(0, 2000, (2, 2))
    start = np.linalg.norm(tgt - np.array([1000.0, 0.0]), axis=1)
    leg = np.linalg.norm(tgt[:, None] - tgt[None], axis=-1)
    base = AllocationProblem(
        uav_ids=("U1", "U2"), target_ids=("T1", "T2"), resources=np.ones((2, 1), int),
        requirement=np.ones((2, 1), int), value=np.array([20.0, 25.0]),
        speed=np.full(2, 25.0), max_range=np.full(2, 1e5), start_leg=np.tile(start, (2, 1)),
        leg=np.tile(leg, (2, 1, 1)), serve_all=True)
    for rule in (Require(0, 0), Require(1, 1), Forbid(0, 1)):
        assert check_exact(replace(base, constraints=(rule,))) is not None


@dataclass(frozen=True)
class Apart(Constraint):
    """UAVs ``a`` and ``b`` never serve the same target (a user's own rule)."""

    a: int
    b: int

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Iterable[str]:
        for j, members in sorted(plan.members.items()):
            if self.a in members and self.b in members:
                yield f"apart: {problem.target_ids[j]} has both"

    def allows_coalition(self, problem: AllocationProblem, j: int,
                         members: Collection[int]) -> bool:
        return not (self.a in members and self.b in members)

    def milp_rows(self, milp: Any, block: Any) -> None:
        md = block.model()
        block.rows = pyo.Constraint(range(milp.problem.n_targets), rule=lambda _, j: md.x[
            self.a, j] + md.x[self.b, j] <= 1)


@dataclass(frozen=True)
class ApartInexact(Apart):
    """The same rule without an exact form."""

    milp_rows = None


def test_a_users_rule_is_honoured_by_milp_and_brute_and_refused_without_exact_form() -> None:
    base = constrained(8, 2, 3, ("service",))
    problem = replace(base, constraints=(Apart(0, 1),))
    optimum = check_exact(problem)
    assert optimum is not None
    free = allocate(base, "brute").allocation
    assert any(len(members) == 2 for members in free.coalitions.values())  # the rule binds
    assert not close(evaluate(base, free).utility, optimum)

    inexact = replace(base, constraints=(ApartInexact(0, 1),))
    for name in ("milp", "milp-cg"):
        with pytest.raises(UnsupportedModel, match="no exact form"):
            allocate(inexact, name)
    honoured = allocate(inexact, "brute")
    assert honoured.solution_status is SolutionStatus.OPTIMAL
    assert close(evaluate(inexact, honoured.allocation).utility, optimum)


def test_the_written_model_holds_the_rules_rows(tmp_path: Any) -> None:
    problem = constrained(5, 3, 4, KINDS)
    milp = AllocationMILP(problem)
    path = tmp_path / "model.lp"
    milp.write(path)
    text = path.read_text()
    for n, rule in enumerate(problem.constraints):
        if rule.kind != "forbid":  # a forbidden pair is no candidate: no row left
            assert f"rule{n}_{rule.kind}" in text, rule


def test_a_zero_gap_precedence_against_a_zero_length_leg_is_no_cycle_for_the_milp() -> None:
    # T1 and T2 coincide; T2 before T1 with no gap. Flying T1 -> T2 meets the time rows at
    # equal times but waits in a cycle: the MILP must order the two as the precedence says.
    problem = AllocationProblem(
        uav_ids=("U1",), target_ids=("T1", "T2"), resources=np.full((1, 1), 2),
        requirement=np.ones((2, 1), int), value=np.array([30.0, 10.0]),
        speed=np.array([20.0]), max_range=np.array([1e5]),
        start_leg=np.array([[400.0, 400.0]]), leg=np.zeros((1, 2, 2)), serve_all=True,
        constraints=(Precedence(1, 0, 0.0),))
    result = allocate(problem, "milp")
    assert result.solution_status is SolutionStatus.OPTIMAL
    assert result.allocation.sequences == ((1, 0),)
    assert evaluate(problem, result.allocation).feasible
