"""Brute-force oracle: the exact optimum of tiny instances by exhaustive enumeration.

A joint plan gives every UAV an ordered subset of the targets (its task sequence). The search
runs in two layers:

1. memberships (which UAV serves which target, ignoring order), all enumerated at once with
   numpy; coverage and capacity are decided exactly by Gale's supply-demand condition per
   resource type (for every set S of served targets, the demand of S is at most the resources
   of the UAVs serving some target in S), which is the max-flow feasibility condition of
   :func:`assign_consumption` in closed form;
2. for each covering membership, every ordering of every UAV's targets, scored by the
   synchronised-arrival objective (deadlock, range and serve_all checked per plan).

With ``prune=True`` (default) two exact reductions apply: :func:`candidate_members` (a UAV never
joins a target it can give nothing to, when its legs obey the triangle inequality; so a UAV
holding nothing useful never flies; nor one a rule forbids, or one that cannot be there in
time), and branch and bound over memberships: a membership's utility is at most its value
with every t_j at its members' shortest-chain lower bound (and at least earliest_j), so
memberships are visited best bound first and the search stops once no bound beats the best
plan. ``prune=False`` is the plain exhaustive search, kept to check the pruned one.

Every plan is scored by the evaluator's recursion and rule checks (:meth:`Scorer.sequences`);
with ``prune`` memberships also hold every required pair, no coalition a rule refuses
(``allows_coalition``) and no UAV beyond its ``max_targets``.

Size limit: the instance is refused when the number of joint plans, the product over UAVs of
the number of ordered subsets of its candidate targets, exceeds ``max_plans`` (default 2e6).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..limits import SizeLimit, SizeLimitError, targets, uavs
from ..registry import ALL_FEATURES, OptionValueError
from ..results import SolutionStatus, Termination
from ._exact import (
    candidate_members,
    check_objective_signs,
    required_members,
    shortest_chain_lengths,
)
from .constraints import MaxTargets, Precedence
from .evaluate import evaluate
from .problem import Allocation, AllocationProblem, AllocatorResult, register_allocator
from .scoring import Scorer, batch_terms

DEFAULT_MAX_PLANS = 2_000_000
_CLOCK_EVERY = 2048  # plans scored between looks at the budget


def count_ordered_subsets(n: int, most: int | None = None) -> int:
    """Ordered subsets (sequences without repetition, the empty one included) of n items, of
    at most ``most`` items (None: any)."""
    return sum(math.perm(n, k) for k in range(min(n, n if most is None else most) + 1))


def count_joint_plans(problem: AllocationProblem, prune: bool = True) -> int:
    """The number of joint plans the oracle would enumerate, before any bounding."""
    cand = candidate_members(problem, prune)
    most = most_targets(problem) if prune else [None] * problem.n_uavs
    return math.prod(count_ordered_subsets(int(c), k)
                     for c, k in zip(cand.sum(axis=1), most, strict=True))


def most_targets(problem: AllocationProblem) -> list[int]:
    """Per UAV the most targets a plan gives it: its max_targets rules' least count (such a
    rule's ``allows_sequence`` refuses longer sequences in any order)."""
    most = [problem.n_targets] * problem.n_uavs
    for rule in problem.constraints:
        if isinstance(rule, MaxTargets):
            for i in range(problem.n_uavs):
                if rule.uav is None or rule.uav == i:
                    most[i] = min(most[i], rule.count)
    return most


def _check_brute_options(options: Mapping[str, Any]) -> None:
    if options.get("max_plans", 1) < 1:
        raise OptionValueError(f"brute needs max_plans >= 1, got {options['max_plans']}")


@register_allocator("brute", doc="exact enumeration of every joint plan (tiny instances: the "
                    "oracle)", honours=ALL_FEATURES, fallback="negotiation",
                    validate=_check_brute_options, options={
    "max_plans": "joint plans enumerated at most; more is refused as a size limit",
    "prune": "drop memberships and sequences that cannot be optimal before enumerating "
             "(needs w1, w2, beta and values >= 0)"}, limits=(
    SizeLimit("UAVs", uavs, 8, "use --allocator milp"),
    SizeLimit("targets", targets, 6, "use --allocator milp")))
def brute_allocator(problem: AllocationProblem, *, seed: int | None = None,
                    budget: Budget = UNLIMITED,
                    max_plans: int = DEFAULT_MAX_PLANS, prune: bool = True) -> AllocatorResult:
    """Exact optimum by enumeration. Raises ValueError beyond ``max_plans`` joint plans.

    ``status`` is ``optimal`` (``bound`` = its utility), ``infeasible`` (no plan meets the
    constraints), or ``time_limit`` when ``budget`` expired first (best plan so far, no
    bound). ``seed`` is accepted for the common allocator signature and unused: the search
    is deterministic and sees only the leg table.
    """
    _check_brute_options({"max_plans": max_plans})
    started = time.perf_counter()
    if prune:
        check_objective_signs(problem)
    n_plans = count_joint_plans(problem, prune)
    if n_plans > max_plans:
        raise SizeLimitError(
            f"brute force refuses {problem.name!r}: {n_plans:,} joint plans "
            f"({problem.n_uavs} UAVs, {problem.n_targets} targets) exceed the limit of "
            f"{max_plans:,}; use the milp allocator or raise max_plans")
    search = _Search(problem, prune, budget)
    best_sequences, stopped = search.run()
    info: dict[str, Any] = {"joint_plans": n_plans, **search.counts}
    timings = {"solve": time.perf_counter() - started}
    if best_sequences is None:
        message = ("time limit reached before any feasible plan" if stopped
                   else "no plan meets coverage, capacity, range and serve_all"
                   + ("" if problem.plain else ", the time windows and the rules"))
        return AllocatorResult(
            Allocation.empty(problem), "brute",
            termination=Termination.TIME_LIMIT if stopped else Termination.INFEASIBLE,
            solution_status=SolutionStatus.NONE, seed=seed, timings=timings, info=info,
            message=message)
    allocation = Allocation.from_sequences(problem, best_sequences)
    evaluation = evaluate(problem, allocation)
    if not evaluation.feasible or evaluation.utility is None:
        raise RuntimeError("brute force chose a plan the evaluator rejects: "
                           + "; ".join(evaluation.violations))
    info["search_utility"] = search.best
    if stopped:
        return AllocatorResult(allocation, "brute", termination=Termination.TIME_LIMIT,
                               solution_status=SolutionStatus.FEASIBLE, seed=seed,
                               timings=timings, info=info,
                               message="time limit reached: best plan so far, not proven")
    return AllocatorResult(allocation, "brute", termination=Termination.OPTIMAL,
                           solution_status=SolutionStatus.OPTIMAL, bound=evaluation.utility,
                           seed=seed, timings=timings, info=info)


class _Search:
    """The two-layer enumeration; ``best`` and ``counts`` describe what it did."""

    def __init__(self, problem: AllocationProblem, prune: bool, budget: Budget):
        self.problem = problem
        self.prune = prune
        self.budget = budget
        self.scorer = Scorer(problem)
        self.best = -math.inf
        self.counts = {"memberships": 0, "covering_memberships": 0, "plans_scored": 0}

    def run(self) -> tuple[tuple[tuple[int, ...], ...] | None, bool]:
        """The best joint plan found (None if none is feasible) and whether time ran out."""
        p = self.problem
        cand = candidate_members(p, self.prune)
        required = required_members(p)
        if (p.serve_all and not cand.any(axis=0).all()) or (required & ~cand).any():
            return None, False
        member = self._memberships(cand)
        self.counts["memberships"] = len(member)
        member = member[self._covering(member)]
        self.counts["covering_memberships"] = len(member)
        if len(member) == 0:
            return None, False
        if self.prune:
            order = np.argsort(-self._optimistic_utility(member), kind="stable")
            bounds = self._optimistic_utility(member)[order]
            member = member[order]
        best_sequences = None
        scored = 0
        for row, matrix in enumerate(member):
            if self.prune and bounds[row] <= self.best:
                break
            per_uav = [list(itertools.permutations(np.flatnonzero(matrix[i]).tolist()))
                       for i in range(p.n_uavs)]
            for sequences in itertools.product(*per_uav):
                scored += 1
                if scored % _CLOCK_EVERY == 0 and self.budget.expired():
                    self.counts["plans_scored"] = scored
                    return best_sequences, True
                value = self.scorer.sequences(sequences)
                if value is not None and value > self.best:
                    self.best = value
                    best_sequences = sequences
        self.counts["plans_scored"] = scored
        return best_sequences, False

    def _memberships(self, cand: np.ndarray) -> np.ndarray:
        """Every membership matrix (plans, N, M) with members among the candidates; with
        serve_all only those serving every target; beyond the paper's model only those
        holding every required pair, whose coalitions the rules allow, and (pruned) no UAV
        serving more than its max_targets."""
        p = self.problem
        required = required_members(p) if self.prune else np.zeros_like(cand)
        most = most_targets(p) if self.prune else [p.n_targets] * p.n_uavs
        per_uav = []
        for i in range(p.n_uavs):
            allowed = np.flatnonzero(cand[i])
            need = sum(1 << int(j) for j in np.flatnonzero(required[i]))
            masks = [mask for k in range(min(len(allowed), most[i]) + 1)
                     for subset in itertools.combinations(allowed, k)
                     if (mask := sum(1 << int(j) for j in subset)) & need == need]
            per_uav.append(np.array(masks, dtype=np.int64))
        grid = np.stack(np.meshgrid(*per_uav, indexing="ij"), axis=-1).reshape(-1, p.n_uavs)
        bits = 1 << np.arange(p.n_targets, dtype=np.int64)
        member = (grid[:, :, None] & bits[None, None, :]) > 0
        if p.serve_all:
            member = member[member.any(axis=1).all(axis=1)]
        if self.prune and p.constraints and len(member):
            member = member[self._coalitions_allowed(member)]
        return member

    def _coalitions_allowed(self, member: np.ndarray) -> np.ndarray:
        """Rows whose every coalition the rules allow (``allows_coalition``, looked up per
        target and set of members: at most 2^N of them)."""
        p = self.problem
        codes = member.astype(np.int64).transpose(0, 2, 1) @ (
            1 << np.arange(p.n_uavs, dtype=np.int64))  # (rows, M): member set per target
        keep = np.ones(len(member), dtype=bool)
        for j in range(p.n_targets):
            column = codes[:, j]
            seen = np.unique(column)
            ok = {int(c): p.allows_coalition(j, [i for i in range(p.n_uavs) if c >> i & 1])
                  for c in seen.tolist() if c}
            refused = [c for c, good in ok.items() if not good]
            if refused:
                keep &= ~np.isin(column, refused)
        return keep

    def _covering(self, member: np.ndarray) -> np.ndarray:
        """Rows whose coalitions can meet every served target's requirement within the UAVs'
        resources (Gale's condition per resource type; singletons first as a cheap filter)."""
        p = self.problem
        served = member.any(axis=1)
        keep = np.ones(len(member), dtype=bool)
        subsets = sorted(range(1, 1 << p.n_targets), key=lambda s: (s.bit_count(), s))
        for s in subsets:
            in_s = np.array([(s >> j) & 1 for j in range(p.n_targets)], dtype=bool)
            neighbours = member[:, :, in_s].any(axis=2)  # (rows, N)
            demand = (served[:, in_s].astype(np.int64)) @ p.requirement[in_s]  # (rows, K)
            supply = neighbours.astype(np.int64) @ p.resources  # (rows, K)
            keep &= np.all(demand <= supply, axis=1)
        return keep

    def _optimistic_utility(self, member: np.ndarray) -> np.ndarray:
        """Utility of each membership with every t_j at its members' shortest-chain bound
        (services left out: they only delay), no earlier than earliest_j nor than a served
        precedence's ``before`` bound plus its gap."""
        p = self.problem
        earliest = shortest_chain_lengths(p) / p.speed[:, None]  # (N, M)
        served = member.any(axis=1)
        tau = np.where(member, earliest[None], 0.0).max(axis=1)  # (rows, M)
        if p.timed:
            tau = np.maximum(tau, p.earliest[None, :])
            precedences = [r for r in p.constraints if isinstance(r, Precedence)]
            for _ in range(p.n_targets if precedences else 0):  # longest paths of a DAG
                for rule in precedences:
                    tau[:, rule.after] = np.maximum(tau[:, rule.after],
                                                    tau[:, rule.before] + rule.gap)
        speed_sum = np.einsum("rij,i->rj", member.astype(float), p.speed)
        terms = batch_terms(p, tau, speed_sum)
        return np.where(served, terms, 0.0).sum(axis=1)
