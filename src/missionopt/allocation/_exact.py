"""Instance analysis the exact allocators (``brute``, ``milp``) share, bounds included.

Travel times, shortest chains, who can possibly serve what, and valid bounds on the arrival
times.

Every reduction here keeps at least one optimal plan of the evaluator's model; the reasons are
given next to each one.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .constraints import Precedence
from .problem import RANGE_TOLERANCE, AllocationProblem, shortest_chain_lengths, within_range
from .timing import LATEST_TOLERANCE

# Longest-chain bounds are enumerated exactly over target subsets up to this many targets.
_EXACT_CHAIN_TARGETS = 12


def travel_times(problem: AllocationProblem) -> tuple[np.ndarray, np.ndarray]:
    """Flight times in seconds: ``start[i, j]`` from UAV i's start to j, ``legs[i, m, j]``
    from m to j (diagonal zero)."""
    speed = problem.speed.astype(float)
    start = problem.start_leg / speed[:, None]
    legs = problem.leg / speed[:, None, None]
    legs = legs.copy()
    idx = np.arange(problem.n_targets)
    legs[:, idx, idx] = 0.0
    return start, legs


def satisfies_triangle(problem: AllocationProblem) -> np.ndarray:
    """Per UAV: does its leg table obey the triangle inequality (direct never longer than via a
    target)? Straight-line tables do; path-planner tables may not. Once per problem."""
    return problem.derived("satisfies_triangle", lambda: _satisfies_triangle(problem))


def _satisfies_triangle(problem: AllocationProblem) -> np.ndarray:
    legs = problem.leg.astype(float).copy()
    idx = np.arange(problem.n_targets)
    legs[:, idx, idx] = 0.0
    slack = 1e-9 * max(1.0, float(np.max(legs, initial=0.0)), float(np.max(problem.start_leg)))
    start = problem.start_leg.astype(float)
    return np.array([_triangle(start[i], legs[i], slack) for i in range(problem.n_uavs)],
                    dtype=bool)


@numba.njit(cache=True)
def _triangle(start: np.ndarray, legs: np.ndarray, slack: float) -> bool:
    """One UAV's table obeys the triangle inequality within ``slack``: start -> j never longer
    than start -> m -> j, a -> c never longer than a -> b -> c (one pass, no N x M^3 array)."""
    m_count = legs.shape[0]
    for m in range(m_count):
        for j in range(m_count):
            if start[j] > start[m] + legs[m, j] + slack:
                return False
    for a in range(m_count):
        for b in range(m_count):
            for c in range(m_count):
                if legs[a, c] > legs[a, b] + legs[b, c] + slack:
                    return False
    return True


def useful_resources(problem: AllocationProblem) -> np.ndarray:
    """``useful[i, j]``: UAV i carries some resource type target j requires."""
    needed = problem.requirement > 0
    return ((problem.resources[:, None, :] > 0) & needed[None, :, :]).any(axis=2)


def candidate_members(problem: AllocationProblem, prune: bool = True) -> np.ndarray:
    """``cand[i, j]``: UAV i may be a member of target j in some optimal plan.

    Always excluded: i cannot reach j within its range even by its shortest chain.
    With ``prune``: when i's leg table obeys the triangle inequality, i joins a target that
    requires something only if it carries some required type. Dropping a member that gives
    nothing keeps coverage and capacity, lowers no one's availability (direct legs are no
    longer than via j, services included), can only lower t_j, and removes its cost term; so
    it never hurts (the objective is non-increasing in every t_j because w1 * Value >= 0 and
    w2 >= 0), and no built-in rule is broken by it (a required member is kept). A target
    requiring nothing keeps every reachable UAV as a candidate (someone must visit).

    Beyond the paper's model, with ``prune``: pairs a rule forbids go (``allows_member``),
    and so do pairs i cannot serve in time (:func:`timely_members`); with a rule of a
    user's own class the giving-nothing reduction is off (its rule may need that member).
    """
    reach = within_range(problem)
    if not prune:
        return reach
    metric = satisfies_triangle(problem)[:, None]
    requires = problem.requirement.any(axis=1)[None, :]
    keep = useful_resources(problem) | ~requires | ~metric
    if problem.plain:
        return reach & keep
    if not all(rule.builtin for rule in problem.constraints):
        keep = np.ones_like(keep)
    n, m = problem.n_uavs, problem.n_targets
    allowed = reach & np.array([[problem.allows_member(i, j) for j in range(m)]
                                for i in range(n)], dtype=bool).reshape(n, m)
    allowed = timely_members(problem, allowed)
    return allowed & (keep | required_members(problem))


def required_members(problem: AllocationProblem) -> np.ndarray:
    """``req[i, j]``: every feasible plan has UAV i as a member of target j (the rules'
    ``required`` pairs)."""
    req = np.zeros((problem.n_uavs, problem.n_targets), dtype=bool)
    for i, j in problem.required_pairs:
        req[i, j] = True
    return req


def timely_members(problem: AllocationProblem, cand: np.ndarray) -> np.ndarray:
    """``cand`` without the pairs no feasible plan has for reasons of time: i serves j only
    if max(its shortest chain to j / V_i, earliest_j) + service_j is within its endurance
    (range binds at t_last + service_last >= t_j + service_j); j is served only if its
    earliest possible arrival (:func:`earliest_arrivals`) is by latest_j, and, for a
    precedence before -> j, only if ``before`` can be served."""
    if not problem.timed and not (problem.latest < math.inf).any():
        return cand
    chain = shortest_chain_lengths(problem) / problem.speed[:, None]
    endurance = problem.max_range * (1 + RANGE_TOLERANCE) / problem.speed
    # Lenient by 1e-9: a kept pair that cannot serve costs time, a dropped one that can
    # would cost the optimum.
    own = np.maximum(chain, problem.earliest[None, :]) + problem.service[None, :]
    cand = cand & (own <= endurance[:, None] * (1 + 1e-9))
    for _ in range(problem.n_targets + 1):
        lo = earliest_arrivals(problem, cand)
        latest = problem.latest + LATEST_TOLERANCE * np.maximum(1.0, problem.latest)
        late = cand.any(axis=0) & (lo > latest * (1 + 1e-9))
        servable = cand.any(axis=0) & ~late
        orphan = np.zeros_like(servable)
        for rule in problem.constraints:
            if isinstance(rule, Precedence) and servable[rule.after] \
                    and not servable[rule.before]:
                orphan[rule.after] = True
        if not (late | orphan).any():
            break
        cand = cand & ~(late | orphan)[None, :]
    return cand


def earliest_arrivals(problem: AllocationProblem, cand: np.ndarray) -> np.ndarray:
    """A lower bound on t_j in every plan serving j with members among ``cand``: the
    fastest candidate's shortest chain, at least earliest_j, and for each precedence
    a -> j at least a's bound plus the gap (serving j serves a); inf without candidates."""
    chain = shortest_chain_lengths(problem) / problem.speed[:, None]
    lo = np.where(cand, chain, np.inf).min(axis=0)
    if not problem.timed:
        return lo
    lo = np.maximum(lo, problem.earliest)
    precedences = [r for r in problem.constraints if isinstance(r, Precedence)]
    # Precedences form a DAG (checked on load): M passes settle the longest paths.
    for _ in range(problem.n_targets if precedences else 0):
        changed = False
        for rule in precedences:
            after = lo[rule.before] + rule.gap
            # A ``before`` nobody can serve leaves ``after`` unservable: no bound from it.
            if math.isfinite(after) and after > lo[rule.after]:
                lo[rule.after], changed = after, True
        if not changed:
            break
    return lo


def check_objective_signs(problem: AllocationProblem) -> None:
    """The exact allocators rely on the objective falling as arrival times grow."""
    if problem.w1 < 0 or problem.w2 < 0 or np.any(problem.value < 0) or problem.beta < 0:
        raise ValueError("exact allocators need w1 >= 0, w2 >= 0, beta >= 0 and values >= 0")


def arrival_time_bounds(problem: AllocationProblem, cand: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Valid bounds ``lo[j] <= t_j <= hi[j]`` for every feasible plan serving j with
    candidate members.

    ``lo``: :func:`earliest_arrivals`. ``hi``: t_j is the end of a critical chain of distinct
    targets, each step flown by a member of both ends (the previous target's service, then
    the leg) or a wait (a precedence gap), starting from a UAV's start or from an earliest
    time; so it is at most the longest such chain with per-step worst times (enumerated over
    target subsets for small M), each target's time also capped by its latest time and by its
    candidates' endurance L_max / V less its service (range binds at t_last + service_last).
    Targets without candidates get ``lo = hi = 0``.
    """
    m = problem.n_targets
    start, legs = travel_times(problem)
    lo = earliest_arrivals(problem, cand)
    endurance = problem.max_range * (1 + RANGE_TOLERANCE) / problem.speed
    cap = np.where(cand, endurance[:, None], -np.inf).max(axis=0)
    first = np.where(cand, start, -np.inf).max(axis=0)
    both = cand[:, :, None] & cand[:, None, :]
    step = np.where(both, legs, -np.inf).max(axis=0)  # step[m, j], -inf when no common member
    np.fill_diagonal(step, -np.inf)
    if not problem.plain:
        cap = np.minimum(cap - problem.service,
                         problem.latest + LATEST_TOLERANCE * np.maximum(1.0, problem.latest))
        first = np.where(cand.any(axis=0), np.maximum(first, problem.earliest), -np.inf)
        step = step + problem.service[:, None]
        for before, after, gap in problem.waits:
            step[before, after] = max(step[before, after], gap)
    if m <= _EXACT_CHAIN_TARGETS:
        hi = _longest_capped_chains(first, step, cap)
    else:
        finite_steps = np.where(np.isfinite(step), step, 0.0)
        hi = np.minimum(cap, np.max(first[np.isfinite(first)], initial=0.0)
                        + (m - 1) * float(finite_steps.max(initial=0.0)))
    servable = cand.any(axis=0)
    lo = np.where(servable, lo, 0.0)
    hi = np.where(servable, np.maximum(hi, lo), 0.0)
    return lo, hi


def _longest_capped_chains(first: np.ndarray, step: np.ndarray, cap: np.ndarray) -> np.ndarray:
    """Longest chain ending at each target over simple chains, capped at every target."""
    m = len(first)
    best = np.full((1 << m, m), -np.inf)
    for j in range(m):
        best[1 << j, j] = min(first[j], cap[j])
    for mask in range(1, 1 << m):
        row = best[mask]
        if not np.any(np.isfinite(row)):
            continue
        for j in range(m):
            if mask & (1 << j):
                continue
            reach = np.max(row + step[:, j])
            if math.isfinite(reach):
                nxt = mask | (1 << j)
                best[nxt, j] = max(best[nxt, j], min(reach, cap[j]))
    return best.max(axis=0)
