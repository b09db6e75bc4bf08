"""Modified resource-welfare allocation, the paper's second baseline (Section 5.3).

Algorithm 1's rounds with lines 9 and 11 replaced: the shared loop
:func:`~missionopt.allocation.rounds.run_rounds` (rewards and ETAs, Eqs. 14-15; pre-allocation
and manager, Eqs. 16-17; applicants; dropping a target no candidate can serve; the planner hook
of line 12) with :class:`WelfareFormation` as the coalition formation:

* Line 11, the consumption: the *balanced split* of :func:`balanced_splits` — per required type
  the members give exactly the requirement so that the fractions f_ik = (r_ik - x_ik) / C_ik of
  their initial stock C_ik they keep (r_ik remaining now, x_ik given) are leximin-optimal: the
  least kept fraction as high as possible, then the next. A convex QP in cvxpy gives the
  continuous water-filling split; an exact integer repair rounds it.
* Line 9, the coalition: the candidate of highest *resource welfare*, the least remaining
  fraction f_ik after its balanced split over its members and the target's required types
  (members carrying none of a type at the start are left out of that type); ties go to the
  higher utility (the target's term of Eq. 6 at the latest member's ETA), then to the
  lexicographically smaller sorted member indices.

Candidates (the bound): the applicants in ascending ETA order (ties by index), the first
``max_applicants`` of them (more only while these cannot cover the requirement); every subset
of this pool whose remaining resources cover the requirement and whose members all stay within
range at the synchronised arrival time, of the least such size s and of sizes up to
s + ``extra_members``. At most sum_{k=s}^{s+extra} C(pool, k) splits per round, solved in one
batched convex program. With ``serve_all = false`` candidates of negative utility are left out.

:class:`WelfareFormation` is an ordinary
:class:`~missionopt.allocation.rounds.CoalitionFormation`: its pieces (:func:`candidate_coalitions`,
:func:`balanced_splits`, :func:`resource_welfare`) can be recombined with the negotiation's in
another strategy for :func:`~missionopt.allocation.rounds.run_rounds`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix

from ..budget import UNLIMITED, Budget
from ..legs import LegsOnDemand
from ..limits import SizeLimit, targets, uavs
from ..registry import ALL_FEATURES, OptionValueError, RoundHook
from .problem import (
    RANGE_TOLERANCE,
    AllocationProblem,
    AllocatorResult,
    RoundFeedback,
    register_allocator,
)
from .rounds import FormedCoalition, TargetRules, run_rounds, target_rules
from .scoring import term_utility

# The QP solution is trusted to this accuracy when seeding the exact integer repair.
_SOLVER_SLACK = 1e-6


def candidate_coalitions(problem: AllocationProblem, target: int, eta: np.ndarray,
                         remaining: np.ndarray, applicants: Sequence[int], *,
                         max_applicants: int = 10, extra_members: int = 1,
                         rules: TargetRules | None = None) -> list[tuple[int, ...]]:
    """Covering, in-range coalitions for ``target`` (see the module docstring for the bound),
    each ordered by ascending ETA then index, in a fixed enumeration order. With ``rules``
    (a model beyond the paper's) only coalitions holding the forced members, of at most the
    allowed size, arriving by latest, in range through the service and passing
    ``problem.allows_coalition``; the forced members are always in the pool."""
    order = sorted(applicants, key=lambda i: (float(eta[i]), i))
    if rules is not None:
        if not set(rules.forced) <= set(order):
            return []
        order = sorted(rules.forced, key=lambda i: (float(eta[i]), i)) + [
            i for i in order if i not in rules.forced]
    need = problem.requirement[target]
    pool_size = min(max_applicants, len(order))
    while pool_size < len(order) and np.any(remaining[order[:pool_size]].sum(axis=0) < need):
        pool_size += 1
    if rules is not None:
        pool_size = max(pool_size, len(rules.forced))
        order = sorted(order[:pool_size], key=lambda i: (float(eta[i]), i)) + order[pool_size:]
    pool = np.array(order[:pool_size], dtype=np.int64)
    found: list[tuple[int, ...]] = []
    smallest: int | None = None
    for size in range(1, pool_size + 1):
        if smallest is not None and size > smallest + extra_members:
            break
        picks = pool[np.array(list(combinations(range(pool_size), size)), dtype=np.int64)]
        covers = np.all(remaining[picks].sum(axis=1) >= need, axis=1)
        arrival = eta[picks].max(axis=1)
        in_range = np.all(problem.speed[picks] * arrival[:, None]
                          <= problem.max_range[picks] * (1 + RANGE_TOLERANCE), axis=1)
        chosen = picks[covers & in_range]
        if rules is not None:
            chosen = np.array([row for row in chosen if _allowed(problem, target, eta, row, rules)],
                              dtype=np.int64).reshape(-1, size)
        if len(chosen) and smallest is None:
            smallest = size
        found.extend(tuple(int(i) for i in row) for row in chosen)
    return found


def _allowed(problem: AllocationProblem, target: int, eta: np.ndarray, members: np.ndarray,
             rules: TargetRules) -> bool:
    arrival = float(eta[members].max())
    return (set(rules.forced) <= set(members.tolist())
            and (rules.max_size is None or len(members) <= rules.max_size)
            and arrival <= rules.latest
            and all(rules.in_range(problem, int(i), arrival) for i in members)
            and problem.allows_coalition(target, [int(i) for i in members]))


def balanced_splits(problem: AllocationProblem, target: int,
                    coalitions: Sequence[Sequence[int]], remaining: np.ndarray
                    ) -> list[np.ndarray]:
    """The balanced integer consumption (members x types) of every covering coalition:
    per required type, the split giving exactly the requirement whose kept fractions
    f_i = (r_i - x_i) / C_i are leximin-optimal (the least as high as possible, then the next).

    One convex QP over all coalitions and required types (cvxpy, Clarabel) gives the continuous
    split minimising sum C_i f_i^2; its optimum is water-filling (equal kept fractions for the
    members that give, the rest keep all), the continuous leximin split x^c. Integer repair,
    exact: a member giving fewer than floor(x^c_i) units would keep more than the water level
    while a giver below it could hand it a unit back and raise the pair's minimum, so the
    integer leximin split is >= floor(x^c). From there the missing units go one at a time to
    the member keeping the highest fraction after giving it (ties: the lower fraction now, then
    the earlier member), which is optimal for separable leximin (a limit of separable convex
    objectives) from a lower bound of the optimum.
    """
    import cvxpy as cp

    need = problem.requirement[target]
    needed = np.flatnonzero(need > 0)
    splits = [np.zeros((len(members), problem.n_types), dtype=np.int64) for members in coalitions]
    # One entry per (coalition, member position, type) that can give something.
    entries = [(c, a, int(k)) for c, members in enumerate(coalitions)
               for a, i in enumerate(members) for k in needed if remaining[i, k] > 0]
    if not entries:
        return splits
    coal, pos, kind = (np.array(col, dtype=np.int64) for col in zip(*entries, strict=True))
    uav = np.array([coalitions[c][a] for c, a, _ in entries], dtype=np.int64)
    stock = remaining[uav, kind].astype(float)
    initial = problem.resources[uav, kind].astype(float)
    keys, group = np.unique(coal * problem.n_types + kind, return_inverse=True)
    demand = need[keys % problem.n_types].astype(float)
    incidence = csr_matrix((np.ones(len(entries)), (group, np.arange(len(entries)))),
                           shape=(len(keys), len(entries)))

    x = cp.Variable(len(entries))
    qp = cp.Problem(cp.Minimize(cp.sum_squares(cp.multiply(1 / np.sqrt(initial), stock - x))),
                    [x >= 0, x <= stock, incidence @ x == demand])
    qp.solve(solver=cp.CLARABEL)
    continuous = x.value if x.value is not None else np.zeros(len(entries))
    given = np.clip(np.floor(continuous - _SOLVER_SLACK), 0, stock).astype(np.int64)

    stock_int = remaining[uav, kind].astype(np.int64)
    for g in range(len(keys)):
        members = np.flatnonzero(group == g)
        if given[members].sum() > demand[g]:  # a wrong QP answer: restart this group from 0
            given[members] = 0
        for _ in range(int(demand[g]) - int(given[members].sum())):
            left = stock_int[members] - given[members]
            after = np.where(left > 0, (left - 1) / initial[members], -np.inf)
            # Highest fraction kept after giving the unit, then the lower fraction now, then
            # the earlier member: the leximin-optimal next unit.
            best = np.lexsort((np.arange(len(members)), left / initial[members], -after))[0]
            given[members[best]] += 1
    for n in range(len(entries)):
        splits[coal[n]][pos[n], kind[n]] = given[n]
    return splits


def resource_welfare(problem: AllocationProblem, target: int, members: Sequence[int],
                     remaining: np.ndarray, split: np.ndarray) -> float:
    """Least fraction of initial stock any member keeps, over the target's required types
    (1.0 when the target needs nothing)."""
    needed = problem.requirement[target] > 0
    rows = np.asarray(members, dtype=np.int64)
    initial = problem.resources[rows][:, needed]
    kept = (remaining[rows][:, needed] - split[:, needed]) / np.where(initial > 0, initial, 1)
    carried = initial > 0
    return float(kept[carried].min()) if carried.any() else 1.0


@dataclass(frozen=True)
class WelfareFormation:
    """The replaced lines 9 and 11 (module docstring) as a
    :class:`~missionopt.allocation.rounds.CoalitionFormation`: the candidate of highest resource
    welfare after its balanced split; the round record gains its ``welfare``."""

    max_applicants: int = 10
    extra_members: int = 1

    def form(self, problem: AllocationProblem, target: int, eta: np.ndarray,
             remaining: np.ndarray, applicants: Sequence[int]) -> FormedCoalition | None:
        rules = None if problem.plain else target_rules(problem, target)
        found = candidate_coalitions(problem, target, eta, remaining, applicants,
                                     max_applicants=self.max_applicants,
                                     extra_members=self.extra_members,
                                     rules=rules)
        scored = []
        for members in found:
            arrival = float(max(eta[i] for i in members))
            utility = term_utility(problem, target, arrival, members)
            # A target with required members is served whatever its utility.
            if problem.serve_all or utility >= 0 or (rules is not None and rules.forced):
                scored.append((members, arrival, utility))
        if not scored:
            return None
        splits = balanced_splits(problem, target, [s[0] for s in scored], remaining)
        welfare = [resource_welfare(problem, target, s[0], remaining, split)
                   for s, split in zip(scored, splits, strict=True)]
        best = min(range(len(scored)),
                   key=lambda c: (-welfare[c], -scored[c][2], sorted(scored[c][0])))
        members, arrival, utility = scored[best]
        return FormedCoalition(
            members=members,
            consumption={i: tuple(int(a) for a in splits[best][row])
                         for row, i in enumerate(members)},
            utility=utility, arrival_time=arrival, candidates=len(scored),
            record={"welfare": welfare[best]})


def _check_welfare_options(options: Mapping[str, Any]) -> None:
    if options.get("max_applicants", 1) < 1 or options.get("extra_members", 0) < 0:
        raise OptionValueError("welfare needs max_applicants >= 1 and extra_members >= 0")


@register_allocator("welfare", doc="the resource-welfare baseline: balanced split, highest "
                    "welfare, in Algorithm 1's rounds", fallback="negotiation",
                    hook=RoundHook(legs_on_demand=True),
                    validate=_check_welfare_options, honours=ALL_FEATURES, options={
    "max_applicants": "applicants nearest by ETA a coalition is chosen from",
    "extra_members": "members beyond the fewest that cover the requirement, at most"},
                    limits=(
    SizeLimit("targets", targets, 1_000, "use --allocator negotiation"),
    SizeLimit("UAVs", uavs, 100, "use --allocator negotiation")))
def welfare_allocate(problem: AllocationProblem, *, seed: int | None = None,
                     budget: Budget = UNLIMITED, feedback: RoundFeedback | None = None,
                     max_applicants: int = 10, extra_members: int = 1,
                     legs: LegsOnDemand | None = None) -> AllocatorResult:
    """The modified resource-welfare allocation (module docstring). Deterministic; ``seed`` is
    only recorded. ``budget`` stops it between rounds with status ``time_limit``.
    ``feedback(target, coalition, previous)`` returns the members' planned leg lengths into the
    target, added to their real flown length (L_before of later rounds). ``legs`` supplies the
    leg lengths on demand instead of the problem's table (``run_rounds``)."""
    _check_welfare_options({"max_applicants": max_applicants, "extra_members": extra_members})
    return run_rounds(problem, WelfareFormation(max_applicants, extra_members), solver="welfare",
                      seed=seed, budget=budget, feedback=feedback,
                      no_coalition_reason="no candidate coalition can serve it",
                      info={"max_applicants": max_applicants, "extra_members": extra_members},
                      legs=legs)
