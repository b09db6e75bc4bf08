"""A certified upper bound on J by column generation over relaxed UAV routes.

The relaxation (valid for every plan of the evaluator's model, ``docs/milp.md``): each target j
is *credited* to one member (any one), which earns j's reward at its own arrival time; the
other members only pay their flight-time cost there; nobody waits for a coalition (departing at
its own arrival can only make everything earlier), capacity and deadlock are dropped. Every term
of J falls as arrival times grow (``check_objective_signs``), so the relaxed value of the real
plan's routes is at least J.

Lagrangian: with a multiplier lambda_j on "j credited exactly once" (at most once without
``serve_all``; then lambda >= 0), ``L(lambda) = sum_j lambda_j + sum_i P_i(lambda)`` where
``P_i`` is UAV i's best route value with every credited visit of j charged lambda_j (0 for not
flying). Routes may revisit targets (q-routes; immediate returns excluded), a further
relaxation, and are priced by a backward dynamic programme over a time grid that rounds every
arrival *down* to a grid point: the value to go from a target is non-increasing in time, so the
grid values are upper bounds of the true ones. ``L(lambda)`` is an upper bound on the optimum
for *any* lambda; a restricted master LP (set partitioning over the routes priced so far,
HiGHS) supplies good multipliers, and the best ``L`` over its iterations is returned.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any

import highspy
import numba
import numpy as np
from pyomo.common.tee import capture_output

from ..budget import UNLIMITED, Budget
from ..interrupts import check as check_interrupt
from ._exact import (
    arrival_time_bounds,
    candidate_members,
    check_objective_signs,
    satisfies_triangle,
    travel_times,
)
from .evaluate import evaluate
from .problem import (
    RANGE_TOLERANCE,
    Allocation,
    AllocationProblem,
)

# Grid resolution: points evenly spaced in exp(-beta t) by this fraction of exp(0) = 1, so a
# rounding step overstates a reward by at most w1 Value_j times it; no wider than the shortest
# leg (every move then lands on a later grid point) nor than _MAX_STEP seconds.
REWARD_STEP = 1e-4
# Column generation starts on a grid this much coarser (4x fewer points at 6 x 30, so 4x
# cheaper pricing while the multipliers are still far off; its bounds are valid too).
COARSE_FACTOR = 10
# Column generation converges on that grid first, then goes on over grids this much finer
# each time (the rounding, most of what separates the bound from the optimum at 6 x 10-15,
# shrinks with the step), while the grid holds at most _FINE_CELLS targets x points.
FINE_FACTOR = 5
_FINE_PHASES = 2
_FINE_CELLS = 5_000_000
_MAX_STEP = 1.0
_MAX_POINTS = 400_000
# Legs shorter than this (seconds) would need a finer grid than _MAX_POINTS allows.
_MIN_LEG_TIME = 1e-3


@dataclass
class RouteBound:
    """The best Lagrangian bound found (``bound``, None when the relaxation does not apply:
    ``reason`` says why), the master LP's value at the end, iterations, columns, seconds."""

    bound: float | None
    reason: str = ""
    master: float | None = None
    iterations: int = 0
    columns: int = 0
    seconds: float = 0.0
    grid_points: int = 0
    converged: bool = False  # on the grid of REWARD_STEP
    history: list[tuple[float, float]] = field(default_factory=list)
    # The multipliers of ``bound`` and the relaxation they price.
    multipliers: _Prices | None = field(default=None, repr=False)
    relaxation: _Relaxation | None = field(default=None, repr=False)
    # The restricted master's integer solution as a plan, when asked for and feasible.
    plan: Allocation | None = field(default=None, repr=False)
    plan_value: float | None = None

    def info(self) -> dict[str, Any]:
        return {"bound": self.bound, "reason": self.reason, "master": self.master,
                "iterations": self.iterations, "columns": self.columns,
                "seconds": self.seconds, "grid_points": self.grid_points,
                "converged": self.converged, "plan_value": self.plan_value}


@numba.njit(cache=True, nogil=True)
def _price(grid: np.ndarray, decay: np.ndarray, first: np.ndarray, legs: np.ndarray,
           leg_decay: np.ndarray, reward: np.ndarray, lam: np.ndarray, bonus: np.ndarray,
           cost: float, beta: float, latest: np.ndarray, allowed: np.ndarray,
           earliest: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Backward DP for one UAV over the time grid. ``value[k, b]``: the best relaxed value to
    go from target k at time grid[b] (0: stop); ``move[k, b]``: its next target (+ M when
    passed through without credit, -1 to stop); ``value2``/``move2``: the best whose next
    target differs (read when the best would return straight to the predecessor).
    ``start_value[m]``: the best route value with first target m (-inf if none). A credited
    visit of m is charged ``lam[m]``; every visit of m earns ``bonus[m]``. ``legs[k, m]``:
    k's service and the flight to m; a visit of m is no earlier than ``earliest[m]`` and no
    later than ``latest[m]``. The arrays end at the last grid point by the latest allowed
    visit (nothing is reached later), and each target's moves are tried nearest first up to
    that time; ties go to the lower target index, so the result does not depend on that
    order."""
    m_count = legs.shape[0]
    horizon = -np.inf
    for m in range(m_count):
        if allowed[m] and latest[m] > horizon:
            horizon = latest[m]
    points = max(1, min(grid.shape[0], int(np.searchsorted(grid, horizon, side="right"))))
    value = np.zeros((m_count, points))
    move = np.full((m_count, points), -1, dtype=np.int32)
    value2 = np.zeros((m_count, points))
    move2 = np.full((m_count, points), -1, dtype=np.int32)
    pointer = np.full((m_count, m_count), points - 1, dtype=np.int64)
    order = np.empty((m_count, m_count), dtype=np.int64)
    reach = np.zeros(m_count, dtype=np.int64)
    # Past last[k] no move from k arrives in time: k's value to go is 0 there.
    last = np.full(m_count, -np.inf)
    for k in range(m_count):
        ranked = np.argsort(legs[k])
        n = 0
        for m in ranked:
            if m != k and allowed[m]:
                order[k, n] = m
                n += 1
                if latest[m] >= earliest[m] and latest[m] - legs[k, m] > last[k]:
                    last[k] = latest[m] - legs[k, m]
        reach[k] = n
    index, opening = _first_visits(grid[:points], first, reward, lam, bonus, cost, beta,
                                   latest, allowed, earliest)
    # Each target's first grid point any route reaches: no state before it is ever read.
    low = _first_reached(grid[:points], legs, latest, allowed, earliest, index)
    for b in range(points - 1, -1, -1):
        t = grid[b]
        for k in range(m_count):
            if not allowed[k] or b < low[k] or t > last[k]:
                continue
            b1, m1, b2, m2 = 0.0, -1, 0.0, -1
            for r in range(reach[k]):
                m = order[k, r]
                a = t + legs[k, m]
                if a > horizon:
                    break
                earned = reward[m] * decay[b] * leg_decay[k, m]
                if a < earliest[m]:
                    a, earned = earliest[m], reward[m] * math.exp(-beta * earliest[m])
                if a > latest[m]:
                    continue
                p = pointer[k, m]
                while grid[p] > a:
                    p -= 1
                pointer[k, m] = p
                nxt = move[m, p]
                after = value2[m, p] if nxt >= 0 and nxt % m_count == k else value[m, p]
                gain = earned - lam[m]
                code = m
                if gain < 0.0:
                    gain, code = 0.0, m + m_count
                total = gain + bonus[m] - cost * a + after
                if total > b1 or (total == b1 and m1 >= 0 and m < m1 % m_count):
                    b2, m2 = b1, m1
                    b1, m1 = total, code
                elif total > b2 or (total == b2 and m2 >= 0 and m < m2 % m_count):
                    b2, m2 = total, code
            value[k, b], move[k, b], value2[k, b], move2[k, b] = b1, m1, b2, m2
    start_value = np.full(m_count, -np.inf)
    for m in range(m_count):
        if index[m] >= 0:
            start_value[m] = opening[m] + value[m, index[m]]
    return value, move, value2, move2, start_value


@numba.njit(cache=True, nogil=True)
def _first_reached(grid: np.ndarray, legs: np.ndarray, latest: np.ndarray,
                   allowed: np.ndarray, earliest: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per target the least grid point the DP's routes reach it at (first visits at
    ``index``, then moves rounded down as the DP rounds them; points.size when none):
    Dijkstra over the targets, a move's rounded arrival being non-decreasing in its start."""
    m_count, points = legs.shape[0], grid.shape[0]
    low = np.full(m_count, points, dtype=np.int64)
    done = np.zeros(m_count, dtype=np.bool_)
    for m in range(m_count):
        if index[m] >= 0:
            low[m] = index[m]
    for _ in range(m_count):
        k, here = -1, points
        for m in range(m_count):
            if not done[m] and low[m] < here:
                k, here = m, low[m]
        if k < 0:
            break
        done[k] = True
        for m in range(m_count):
            if m == k or done[m] or not allowed[m]:
                continue
            a = max(grid[here] + legs[k, m], earliest[m])
            if a > latest[m]:
                continue
            p = int(np.searchsorted(grid, a, side="right")) - 1
            if p < low[m]:
                low[m] = p
    return low


@numba.njit(cache=True, nogil=True)
def _first_visits(grid: np.ndarray, first: np.ndarray, reward: np.ndarray, lam: np.ndarray,
                  bonus: np.ndarray, cost: float, beta: float, latest: np.ndarray,
                  allowed: np.ndarray, earliest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per first target m straight from the start: the grid point its arrival rounds down to
    (-1 if m cannot be first) and the visit's value (credited or passed, cost charged)."""
    m_count, points = first.shape[0], grid.shape[0]
    index = np.full(m_count, -1, dtype=np.int64)
    gain = np.full(m_count, -np.inf)
    for m in range(m_count):
        a = max(first[m], earliest[m])
        if not allowed[m] or a > latest[m]:
            continue
        p = points - 1
        while grid[p] > a:
            p -= 1
        index[m] = p
        gain[m] = max(reward[m] * math.exp(-beta * a) - lam[m], 0.0) + bonus[m] - cost * a
    return index, gain


@numba.njit(cache=True)
def _keep_two(best: np.ndarray, pred: np.ndarray, second: np.ndarray, m: int, p: int,
              val: float, k: int) -> None:
    """Offer prefix value ``val`` arriving at (m, p) from k: the best, its predecessor, and
    the best from any other predecessor are kept (what a prefix that must not come from
    ``pred`` is worth; only ``pred`` is ever excluded, so the second's own is not needed)."""
    if k == pred[m, p]:
        if val > best[m, p]:
            best[m, p] = val
    elif val > best[m, p]:
        second[m, p] = best[m, p]
        best[m, p], pred[m, p] = val, k
    elif val > second[m, p]:
        second[m, p] = val


@numba.njit(cache=True)
def _through(grid: np.ndarray, decay: np.ndarray, first: np.ndarray, legs: np.ndarray,
             leg_decay: np.ndarray, reward: np.ndarray, lam: np.ndarray, bonus: np.ndarray,
             cost: float, beta: float, latest: np.ndarray, allowed: np.ndarray,
             earliest: np.ndarray, value: np.ndarray, move: np.ndarray, value2: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """For one UAV, the best relaxed route value (multipliers charged) among routes that visit
    target k (``visit[k]``) or fly k -> m (``arc[k, m]``); -inf where none. A forward DP of
    prefixes joined to the backward DP (``_price``'s ``value``, ``move``, ``value2``), both
    without immediate returns, as the pricing's routes: a join that allowed one (a -> k -> a)
    overstated every visit by a second reward of a, and nothing could be fixed."""
    m_count, points = legs.shape[0], value.shape[1]  # the pricing's grid points
    best = np.full((m_count, points), -np.inf)
    second = np.full((m_count, points), -np.inf)
    pred = np.full((m_count, points), -2, dtype=np.int32)  # -1: from the start
    index, gain = _first_visits(grid[:points], first, reward, lam, bonus, cost, beta, latest,
                                allowed, earliest)
    for m in range(m_count):
        if index[m] >= 0:
            _keep_two(best, pred, second, m, index[m], gain[m], -1)
    arc = np.full((m_count, m_count), -np.inf)
    pointer = np.zeros((m_count, m_count), dtype=np.int64)
    for b in range(points):
        t = grid[b]
        for k in range(m_count):
            if best[k, b] == -np.inf:
                continue
            for m in range(m_count):
                if m == k or not allowed[m]:
                    continue
                a = t + legs[k, m]
                earned = reward[m] * decay[b] * leg_decay[k, m]
                if a < earliest[m]:
                    a, earned = earliest[m], reward[m] * math.exp(-beta * earliest[m])
                if a > latest[m]:
                    continue
                p = pointer[k, m]
                while p + 1 < points and grid[p + 1] <= a:
                    p += 1
                pointer[k, m] = p
                here = best[k, b] if pred[k, b] != m else second[k, b]
                if here == -np.inf:
                    continue
                step = max(earned - lam[m], 0.0) + bonus[m] - cost * a
                _keep_two(best, pred, second, m, p, here + step, k)
                nxt = move[m, p]
                after = value2[m, p] if nxt >= 0 and nxt % m_count == k else value[m, p]
                if here + step + after > arc[k, m]:
                    arc[k, m] = here + step + after
    visit = np.full(m_count, -np.inf)
    for k in range(m_count):
        for b in range(points):
            if best[k, b] == -np.inf:
                continue
            nxt = move[k, b]
            if nxt >= 0 and nxt % m_count == pred[k, b]:
                total = max(best[k, b] + value2[k, b], second[k, b] + value[k, b])
            else:
                total = best[k, b] + value[k, b]
            if total > visit[k]:
                visit[k] = total
    return visit, arc


class _Prices:
    """Multipliers of the relaxation: ``lam`` on "j credited once", ``nu[j, k]`` >= 0 on "j's
    members supply its requirement of type k", ``rho[i, k]`` >= 0 on "i supplies at most what
    it carries". Pricing charges a credited visit of j ``lam_j + sum_k nu_jk Req_jk``
    (``charge``); every visit of j by i earns ``sum_k max(0, nu_jk - rho_ik) min(Req_jk,
    R_ik)`` (the best supply there, which no plan's member exceeds); L adds
    ``sum_j lam_j + sum_ik rho_ik R_ik`` (``constant``). nu = rho = 0 is the relaxation
    without resources."""

    def __init__(self, problem: AllocationProblem, lam: np.ndarray, nu: np.ndarray,
                 rho: np.ndarray) -> None:
        self.lam, self.nu, self.rho = lam, nu, rho
        req = problem.requirement.astype(float)
        self.charge = lam + (nu * req).sum(axis=1)
        self._supply = np.minimum(req[None, :, :], problem.resources[:, None, :].astype(float))
        self.constant = float(lam.sum() + (rho * problem.resources).sum())

    def bonus(self, i: int) -> np.ndarray:
        return (np.maximum(self.nu - self.rho[i][None, :], 0.0) * self._supply[i]).sum(axis=1)


class _Relaxation:
    """The instance data the pricing reads: per UAV its allowed targets, flight times and
    latest allowed arrivals; the grid. ``like``: a relaxation of the same problem whose
    analysis (everything but the grid) is reused.

    ``sparse`` prices each UAV only up to the times where a visit can still be worth
    something: past the time at which no target's visit has a positive value under the
    multipliers (:meth:`horizons`), every value to go is 0 (the same DP values, fewer grid
    points); when the UAV's legs obey the triangle inequality, each target is priced only up
    to its own such time (a visit worth at most 0 can be left out of any elementary route:
    flying past it makes every later visit no later)."""

    def __init__(self, problem: AllocationProblem, step: float = REWARD_STEP, *,
                 sparse: bool = False, like: _Relaxation | None = None) -> None:
        p = self.problem = problem
        self.step, self.sparse = step, sparse
        if like is not None:
            self.cand, self.servable, self.start = like.cand, like.servable, like.start
            self.legs, self.hops, self.earliest = like.legs, like.hops, like.earliest
            self.lo, self.latest, self.metric = like.lo, like.latest, like.metric
            self.reward, self.cost = like.reward, like.cost
        else:
            check_objective_signs(p)
            self.cand = candidate_members(p)
            self.servable = self.cand.any(axis=0)
            self.start, self.legs = travel_times(p)
            # A move k -> m takes k's service and the leg (the member leaves k no earlier).
            self.hops = self.legs + p.service[None, :, None] if p.timed else self.legs
            self.earliest = p.earliest.astype(float)
            self.lo, hi = arrival_time_bounds(p, self.cand)
            endurance = p.max_range * (1 + RANGE_TOLERANCE) / p.speed
            # A member's relaxed arrival is at most its real one: at most t_j <= hi_j and
            # within its endurance (less j's service, range binding at t_last + service_last).
            self.latest = np.minimum(hi[None, :], endurance[:, None] - p.service[None, :])
            self.reward = p.w1 * p.value.astype(float)
            self.cost = p.w2 * p.speed.astype(float) / p.length_unit
            self.metric = satisfies_triangle(p) if sparse else np.zeros(p.n_uavs, dtype=bool)
        self.reason = ""
        if p.serve_all and not self.servable.all():
            self.reason = "a target no UAV can serve (the problem is infeasible)"
        self.grid = np.zeros(1)
        if not self.reason:
            self.grid = self._grid()

    def visit_bound(self, i: int, prices: _Prices, at: np.ndarray) -> np.ndarray:
        """Per target m, an upper bound on the priced value of UAV i's visit of m at any time
        from ``at[m]`` on: its reward there less the charge if positive, its supply bonus,
        less its cost (every term is non-increasing in time)."""
        p = self.problem
        reward = np.maximum(self.reward * np.exp(-p.beta * at) - prices.charge, 0.0)
        return reward + prices.bonus(i) - self.cost[i] * at

    def route_cap(self, i: int, prices: _Prices) -> float:
        """An upper bound on UAV i's best elementary route under ``prices`` without pricing
        it: each allowed target's visit at best at its earliest possible arrival ``lo``."""
        values = self.visit_bound(i, prices, self.lo)
        return float(np.sum(np.maximum(values[self.cand[i]], 0.0)))

    def horizons(self, i: int, prices: _Prices) -> np.ndarray:
        """UAV i's latest arrivals for :meth:`price`: ``latest``, and with ``sparse`` no later
        than the time after which a visit's value (:meth:`visit_bound`) is below zero by a
        margin, per target when the legs obey the triangle inequality, else the latest such
        time over the targets (-inf: a target never worth visiting)."""
        latest = self.latest[i]
        if not self.sparse or self.cost[i] <= 0.0:
            return latest
        # The DP's arithmetic differs from this one in the last bits: a margin keeps every
        # time cut off strictly worthless there too.
        margin = 1e-9 * (1.0 + self.reward + np.abs(prices.charge) + prices.bonus(i))
        low = np.maximum(self.lo, self.earliest)
        high = latest.copy()
        worth = self.visit_bound(i, prices, high) > -margin
        never = self.visit_bound(i, prices, low) <= -margin
        for _ in range(60):  # bisection: high is always a time past which nothing is worth
            mid = 0.5 * (low + high)
            below = self.visit_bound(i, prices, mid) <= -margin
            high = np.where(below, mid, high)
            low = np.where(below, low, mid)
        cut = np.where(worth, latest, np.where(never, -np.inf, high))
        if not self.metric[i]:
            horizon = float(np.max(np.where(self.cand[i], cut, -np.inf), initial=-np.inf))
            return np.minimum(latest, horizon)
        return np.minimum(latest, cut)

    def _grid(self) -> np.ndarray:
        p = self.problem
        shortest = math.inf
        for i in range(p.n_uavs):
            allowed = np.flatnonzero(self.cand[i])
            if len(allowed) > 1:
                sub = self.legs[i][np.ix_(allowed, allowed)]
                off = sub[~np.eye(len(allowed), dtype=bool)]
                shortest = min(shortest, float(off.min()))
        if shortest < _MIN_LEG_TIME:
            self.reason = (f"a leg of {shortest:.3g} s (the grid needs every leg of at "
                           f"least {_MIN_LEG_TIME} s)")
            return np.zeros(1)
        widest = min(_MAX_STEP, shortest)
        horizon = float(np.max(np.where(self.cand, self.latest, 0.0), initial=0.0))
        points, t, step = [], 0.0, 0.0
        while t <= horizon:
            points.append(t)
            # The step grows with t: once it reaches ``widest`` it stays (exp would overflow).
            if step < widest:
                step = widest if p.beta <= 0 else min(widest, self.step * math.exp(
                    p.beta * t) / p.beta)
            t += step
            if len(points) > _MAX_POINTS:
                self.reason = (f"the time grid would need more than {_MAX_POINTS} points "
                               f"(horizon {horizon:.0f} s, shortest leg {shortest:.3g} s)")
                return np.zeros(1)
        return np.array(points)

    def price(self, i: int, prices: _Prices) -> tuple[Any, ...]:
        p, grid = self.problem, self.grid
        return _price(grid, np.exp(-p.beta * grid), self.start[i], self.hops[i],
                      np.exp(-p.beta * self.hops[i]), self.reward, prices.charge,
                      prices.bonus(i), float(self.cost[i]), float(p.beta),
                      self.horizons(i, prices), self.cand[i], self.earliest)

    def through(self, i: int, prices: _Prices, priced: tuple[Any, ...]
                ) -> tuple[np.ndarray, np.ndarray]:
        p, grid = self.problem, self.grid
        value, move, value2 = priced[:3]
        return _through(grid, np.exp(-p.beta * grid), self.start[i], self.hops[i],
                        np.exp(-p.beta * self.hops[i]), self.reward, prices.charge,
                        prices.bonus(i), float(self.cost[i]), float(p.beta), self.latest[i],
                        self.cand[i], self.earliest, value, move, value2)

    def route(self, i: int, first: int, prices: _Prices, priced: tuple[Any, ...]
              ) -> tuple[list[tuple[int, bool]], float]:
        """The route with this first target along the DP's moves: (target, credited) visits
        and its value before multipliers (:func:`_route_value`)."""
        _, move, _, move2, _ = priced
        p, grid, m_count = self.problem, self.grid, self.problem.n_targets
        lam = prices.charge
        a = max(float(self.start[i, first]), float(self.earliest[first]))
        visits = [(first, self.reward[first] * math.exp(-p.beta * a) >= lam[first])]
        k, prev = first, -1
        b = int(np.searchsorted(grid, a, side="right")) - 1
        while True:
            code = int(move[k, b])
            if code >= 0 and code % m_count == prev:
                code = int(move2[k, b])
            if code < 0:
                break
            m = code % m_count
            visits.append((m, code < m_count))
            a = max(float(grid[b] + self.hops[i, k, m]), float(self.earliest[m]))
            prev, k = k, m
            b = int(np.searchsorted(grid, a, side="right")) - 1
        return visits, _route_value(self, i, visits)


def route_bound(problem: AllocationProblem, *, budget: Budget = UNLIMITED,
                bound_time: float | None = None,
                plans: list[Allocation] | tuple[Allocation, ...] = (),
                columns_per_uav: int = 4, smoothing: float = 0.7,
                tolerance: float = 1e-7, plan_time: float = 0.0,
                resources: bool = True, converge_time: float | None = None,
                sparse: bool = False, workers: int = 1) -> RouteBound:
    """The best Lagrangian bound of the route relaxation (module docstring) within
    ``budget`` and ``bound_time`` seconds (None: the budget alone), or until it converges on
    the grid of :data:`REWARD_STEP` when that takes longer but at most ``converge_time``
    seconds; ``plans`` (feasible plans, e.g. a heuristic's) seed the master with their routes.
    The bound is valid whenever it is returned, converged or not: a pricing pass the budget
    stops part-way bounds the UAVs it has not priced by :meth:`_Relaxation.route_cap`.

    Multipliers are smoothed (Wentges): routes are priced at ``smoothing`` times the best
    multipliers so far plus the rest times the master's duals; when that finds no route worth
    adding for the master, the master's own duals are priced, and no route there means the
    master LP is optimal (its value is then the bound, up to the grid's rounding). It starts on
    a grid :data:`COARSE_FACTOR` times coarser; converged on the grid of :data:`REWARD_STEP`,
    it goes on over grids :data:`FINE_FACTOR` times finer each
    (two more at most, while small enough: the master's routes re-valued on each) while time
    remains; ``relaxation`` is the grid of the best bound. With ``plan_time`` > 0
    the master is then solved in integers over the routes found (at most that many seconds,
    within ``budget``) and, when its routes make a feasible plan, ``plan`` and
    ``plan_value`` (J) hold it.
    ``resources``: also relax each target's coverage and each UAV's load by multipliers
    (:class:`_Prices`), which the capacity-bound instances at 25-30 targets need.
    ``sparse``: price each UAV only up to the times a visit can be worth something
    (:class:`_Relaxation`); ``workers``: UAVs priced at once (threads; the pricing releases
    the GIL)."""
    started = time.perf_counter()
    pricing = budget if bound_time is None else budget.capped(bound_time)
    converging = pricing if converge_time is None or bound_time is None else budget.capped(
        max(bound_time, converge_time))
    if problem.n_uavs == 0 or problem.n_targets == 0:
        return RouteBound(None, "no UAVs or no targets")
    base = _Relaxation(problem, sparse=sparse)
    if base.reason:
        return RouteBound(None, base.reason, seconds=time.perf_counter() - started)
    with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        return _generate(problem, base, started, budget, pricing, converging, pool, plans,
                         columns_per_uav, smoothing, tolerance, plan_time, resources)


def _pricing_pass(relax: _Relaxation, prices: _Prices, stop: Budget, columns_per_uav: int,
                  pool: ThreadPoolExecutor | None, compile_fixing: bool = False
                  ) -> tuple[float, list[tuple[int, list[tuple[int, bool]], float]], bool]:
    """One pass over the UAVs: L at ``prices`` (the UAVs left unpriced at ``stop`` bounded by
    :meth:`_Relaxation.route_cap`), each UAV's best routes (up to ``columns_per_uav``, one per
    first target, of positive priced value), and whether every UAV was priced.
    ``compile_fixing``: also run the fixing pass's kernel on the first UAV (below)."""

    def one(i: int) -> tuple[float, list[tuple[int, list[tuple[int, bool]], float]]] | None:
        # One UAV's pricing takes 0.2 s at 6 x 30 targets: the budget is checked between.
        if stop.expired():
            return None
        priced = relax.price(i, prices)
        if compile_fixing and i == 0:
            # The fixing pass (``excluded``) comes last, with little time left: its kernel
            # compiles now (seconds on a machine's first run, which no deadline can cut
            # short), on the bound's long share.
            relax.through(i, prices, priced)
        start_value = priced[4]
        found = []
        for first in np.argsort(-start_value)[:columns_per_uav]:
            if not math.isfinite(start_value[first]) or start_value[first] <= 0:
                break
            found.append((i, *relax.route(i, int(first), prices, priced)))
        return max(0.0, float(np.max(start_value, initial=-np.inf))), found

    uavs = range(relax.problem.n_uavs)
    answers = list(pool.map(one, uavs) if pool is not None else map(one, uavs))
    total, found, complete = prices.constant, [], True
    for i, answer in zip(uavs, answers, strict=True):
        if answer is None:
            total += relax.route_cap(i, prices)
            complete = False
        else:
            total += answer[0]
            found.extend(answer[1])
    return total, found, complete


def _generate(problem: AllocationProblem, base: _Relaxation, started: float, budget: Budget,
              pricing: Budget, converging: Budget, pool: ThreadPoolExecutor | None,
              plans: list[Allocation] | tuple[Allocation, ...], columns_per_uav: int,
              smoothing: float, tolerance: float, plan_time: float, resources: bool
              ) -> RouteBound:
    """:func:`route_bound`'s column generation from the relaxation ``base``."""
    relax = _Relaxation(problem, REWARD_STEP * COARSE_FACTOR, sparse=base.sparse, like=base)
    p = problem
    m_count = p.n_targets
    targets = [j for j in range(m_count) if relax.servable[j]]
    master = _Master(p, targets, 10.0 * (float(relax.reward.sum()) + 1.0), resources)
    for i, j in zip(*np.nonzero(relax.cand), strict=True):
        master.add(int(i), _route_value(relax, int(i), [(int(j), True)]), [(int(j), True)])
    for plan in plans:
        for i, visits in _plan_routes(p, plan):
            master.add(i, _route_value(relax, i, visits), visits)
    result = RouteBound(None, grid_points=len(relax.grid), relaxation=relax)
    best, center, scale = math.inf, None, tolerance
    cut_short = False  # the budget ran out while pricing: that pass's bound is the last
    warm = _plan_point(p, plans, master) if base.sparse else None
    if warm is not None:
        # The master's first duals put every route's value on its UAV's row (lambda = 0) and
        # price routes through every target: at 50 x 150 such a pass costs 15 s and bounds
        # 8x the plan. Each target's own term of J in the plan prices its routes at about 0.
        prices = master.prices(warm)
        best, found, complete = _pricing_pass(relax, prices, converging, columns_per_uav, pool)
        result.multipliers, cut_short = prices, not complete
        if complete:
            center = warm
            result.iterations += 1
            result.history.append((time.perf_counter() - started, best))
            for i, visits, value in found:
                master.add(i, value, visits)
    # Phase 0 on the coarse grid, 1 on REWARD_STEP's (both may run until ``converging``),
    # then the finer ones while time remains.
    for phase in range(2 + _FINE_PHASES):
        if cut_short:
            break
        stop = converging if phase <= 1 else pricing
        if phase:
            if stop.expired():
                break
            step = REWARD_STEP / FINE_FACTOR ** (phase - 1)
            if phase > 1 and m_count * len(relax.grid) * FINE_FACTOR > _FINE_CELLS:
                break
            relax = base if phase == 1 else _Relaxation(problem, step, sparse=base.sparse,
                                                        like=base)
            if relax.reason:
                break
            result.grid_points = len(relax.grid)
            coarse, master = master, _Master(p, targets, master.big, resources)
            for i, visits in coarse.routes:
                master.add(i, _route_value(relax, i, visits), visits)
        converged = False
        while True:
            objective, duals, mu = master.solve()
            # L needs nu, rho >= 0, and lambda >= 0 on "at most once" rows.
            low = 0 if not p.serve_all else len(targets)
            duals[low:] = np.maximum(duals[low:], 0.0)
            own = master.prices(duals)
            result.master = objective
            scale = tolerance * max(1.0, abs(objective))
            alpha = smoothing if center is not None else 0.0
            while True:
                point = duals if center is None else alpha * center + (1 - alpha) * duals
                prices = master.prices(point)
                total, found, complete = _pricing_pass(
                    relax, prices, stop, columns_per_uav, pool,
                    compile_fixing=phase == 0 and result.iterations == 0 and not relax.sparse)
                if total < best:
                    best, result.relaxation, result.multipliers = total, relax, prices
                    if complete:
                        center = point.copy()
                if not complete:
                    cut_short = True
                    break
                result.iterations += 1
                result.history.append((time.perf_counter() - started, best))
                added = 0
                for i, visits, value in found:
                    if _reduced(own, i, visits, value) - mu[i] > scale:
                        master.add(i, value, visits)
                        added += 1
                if added or alpha == 0.0 or stop.expired():
                    break
                alpha = 0.0  # mispricing: price the master's duals themselves
            if cut_short:
                break
            if added == 0 and alpha == 0.0:
                converged = True
                break
            if best - objective <= scale or stop.expired():
                converged = best - objective <= scale
                break
        # Converged on REWARD_STEP's grid; the finer grids only refine that.
        result.converged = result.converged or (converged and phase >= 1)
    result.bound = best if math.isfinite(best) else None
    if plan_time > 0:
        routes = master.integer_routes(p, budget.capped(plan_time))
        if routes is not None:
            plan = Allocation.from_sequences(p, routes)
            verdict = evaluate(p, plan)
            if verdict.feasible and verdict.utility is not None:
                result.plan, result.plan_value = plan, float(verdict.utility)
    result.columns = master.columns
    result.seconds = time.perf_counter() - started
    return result


def excluded(routes: RouteBound, threshold: float, budget: Budget = UNLIMITED
             ) -> tuple[set[tuple[int, int]], set[tuple[int, int, int]], set[tuple[int, int]]]:
    """Memberships (i, j), arcs (i, a, b) and first targets (i, j) that no plan worth more than
    ``threshold`` uses: the route bound with that element forced in (the other UAVs at their
    best routes, this one at its best route through the element) is at most ``threshold``.
    ``budget`` (pricing and the paths through take 0.5 s a UAV at 6 x 30) is checked
    between UAVs: what it leaves out stays unfixed (any subset is as valid to fix).
    Nothing is fixed from a sparse bound (``route_bound(..., sparse=True)``)."""

    relax, lam = routes.relaxation, routes.multipliers
    visits: set[tuple[int, int]] = set()
    arcs: set[tuple[int, int, int]] = set()
    starts: set[tuple[int, int]] = set()
    if relax is None or lam is None or relax.sparse:
        # A sparse relaxation leaves out visits worth at most 0, not plans that make them:
        # a route without a visit is no bound on the plans through it.
        return visits, arcs, starts
    p = relax.problem
    priced = []
    for i in range(p.n_uavs):
        if budget.expired():
            return visits, arcs, starts
        priced.append(relax.price(i, lam))
    best = [max(0.0, float(np.max(pr[4], initial=-np.inf))) for pr in priced]
    base = lam.constant + sum(best)
    for i, pr in enumerate(priced):
        if budget.expired():
            break
        others = base - best[i]
        visit, arc = relax.through(i, lam, pr)
        for j in np.flatnonzero(relax.cand[i]):
            if others + visit[j] <= threshold:
                visits.add((i, int(j)))
            if others + pr[4][j] <= threshold:
                starts.add((i, int(j)))
        for a, b in zip(*np.nonzero(others + arc <= threshold), strict=True):
            if relax.cand[i, a] and relax.cand[i, b] and a != b:
                arcs.add((i, int(a), int(b)))
    return visits, arcs, starts


def _reduced(prices: _Prices, i: int, visits: list[tuple[int, bool]], value: float) -> float:
    """A route's value under the multipliers (before mu): what pricing maximises."""
    bonus = prices.bonus(i)
    return value + sum(float(bonus[j]) - (float(prices.charge[j]) if credited else 0.0)
                       for j, credited in visits)


def _route_value(relax: _Relaxation, i: int, visits: list[tuple[int, bool]]) -> float:
    """A route's value in the pricing's arithmetic (the grid's rounding), before multipliers."""
    p, grid = relax.problem, relax.grid
    value, b, k = 0.0, -1, -1
    for m, credited in visits:
        if k < 0:
            a = max(float(relax.start[i, m]), float(relax.earliest[m]))
            factor = math.exp(-p.beta * a)
        else:
            a = float(grid[b] + relax.hops[i, k, m])
            factor = math.exp(-p.beta * grid[b]) * math.exp(-p.beta * relax.hops[i, k, m])
            if a < relax.earliest[m]:
                a = float(relax.earliest[m])
                factor = math.exp(-p.beta * a)
        if credited:
            value += relax.reward[m] * factor
        value -= relax.cost[i] * a
        b = int(np.searchsorted(grid, a, side="right")) - 1
        k = m
    return value


def _plan_point(problem: AllocationProblem, plans: list[Allocation] | tuple[Allocation, ...],
                master: _Master) -> np.ndarray | None:
    """A point of the master's dual space from the first feasible plan: lambda_j is target
    j's term of J in it (0 unserved, at least 0 without serve_all), nu = rho = 0; None
    without a feasible plan."""
    for plan in plans:
        verdict = evaluate(problem, plan)
        if not verdict.feasible:
            continue
        p = problem
        lam = np.zeros(p.n_targets)
        for j, t in verdict.arrival_times.items():
            members = plan.coalitions.get(j, ())
            lam[j] = p.w1 * p.value[j] * math.exp(-p.beta * t) - p.w2 * sum(
                float(p.speed[i]) for i in members) * t / p.length_unit
        if not p.serve_all:
            lam = np.maximum(lam, 0.0)
        point = np.zeros(master.dimension)
        point[:master.rows] = lam[master.targets]
        return point
    return None


def _plan_routes(problem: AllocationProblem, plan: Allocation
                 ) -> list[tuple[int, list[tuple[int, bool]]]]:
    """A plan's routes with each served target credited to its first listed member."""
    if not evaluate(problem, plan).feasible:
        return []
    lead = {j: members[0] for j, members in plan.coalitions.items() if members}
    return [(i, [(j, lead.get(j) == i) for j in seq])
            for i, seq in enumerate(plan.sequences) if seq]


class _Master:
    """The restricted master LP: maximise the routes' values, each target credited once (at
    most once without serve_all), each UAV at most one route; with ``resources``, also supply
    variables ``s[i, j, k]`` (at most min(Req_jk, R_ik) per visit of i to j) covering every
    credited target's requirement within each UAV's load. HiGHS, as a minimisation. Row
    order: targets, UAVs, then coverage (target, type), capacity (UAV, type), supply links."""

    def __init__(self, problem: AllocationProblem, targets: list[int], big: float,
                 resources: bool) -> None:
        self.problem, self.targets, self.big, self.resources = problem, targets, big, resources
        self.row_of = {j: r for r, j in enumerate(targets)}
        with capture_output(capture_fd=True):  # HiGHS prints a banner when constructed
            self.highs = highspy.Highs()
        self.highs.setOptionValue("output_flag", False)
        # One thread, as the MILP's HiGHS runs: HiGHS's thread scheduler is process-wide and
        # refuses a later threads=1 once started with more.
        self.highs.setOptionValue("threads", 1)
        p, rows, uavs, types = problem, len(targets), problem.n_uavs, problem.n_types
        self.rows, self.uavs = rows, uavs
        inf = highspy.kHighsInf
        none = (0, np.array([], dtype=np.int32), np.array([]))
        for _ in range(rows):
            self.highs.addRow(1.0 if p.serve_all else -inf, 1.0, *none)
        for _ in range(uavs):
            self.highs.addRow(-inf, 1.0, *none)
        self.columns = 0
        self.routes: list[tuple[int, list[tuple[int, bool]]]] = []
        self.slacks = rows if p.serve_all else 0
        if p.serve_all:
            # Coverage slacks at a prohibitive price keep the master feasible before routes
            # cover every target (they never enter the bound: L is computed from lambda).
            for r in range(rows):
                self.highs.addCol(big, 0.0, inf, 1, np.array([r], dtype=np.int32),
                                  np.array([1.0]))
        self.req = p.requirement[targets].astype(float) if targets else np.zeros((0, types))
        self.link: dict[tuple[int, int], list[tuple[int, float]]] = {}
        if resources:
            cover = rows + uavs                  # row of (r, k): cover + r * types + k
            capacity = cover + rows * types      # row of (i, k): capacity + i * types + k
            for _ in range(rows * types):
                self.highs.addRow(-inf, 0.0, *none)
            for i in range(uavs):
                for k in range(types):
                    self.highs.addRow(-inf, float(p.resources[i, k]), *none)
            link = capacity + uavs * types
            for i in range(uavs):
                for r, j in enumerate(targets):
                    for k in range(types):
                        supply = float(min(p.requirement[j, k], p.resources[i, k]))
                        if supply <= 0:
                            continue
                        self.highs.addRow(-inf, 0.0, *none)
                        self.link.setdefault((i, r), []).append((link, supply))
                        self.highs.addCol(0.0, 0.0, inf, 3, np.array(
                            [cover + r * types + k, capacity + i * types + k, link],
                            dtype=np.int32), np.array([-1.0, 1.0, 1.0]))
                        link += 1
            self.cover = cover
        self.first = self.highs.getNumCol()  # the first route's column
        # The dual space's dimension (``solve``'s point): lambda, then nu and rho.
        self.dimension = rows + ((rows + uavs) * types if resources else 0)

    def add(self, i: int, value: float, visits: list[tuple[int, bool]]) -> None:
        self.routes.append((i, visits))
        coef: dict[int, float] = {self.rows + i: 1.0}
        types = self.problem.n_types
        for j, credited in visits:
            r = self.row_of[j]
            if credited:
                coef[r] = coef.get(r, 0.0) + 1.0
                if self.resources:
                    for k in range(types):
                        row = self.cover + r * types + k
                        coef[row] = coef.get(row, 0.0) + float(self.req[r, k])
            for row, supply in self.link.get((i, r), ()):
                coef[row] = coef.get(row, 0.0) - supply
        self.highs.addCol(-value, 0.0, highspy.kHighsInf, len(coef),
                          np.array(list(coef), dtype=np.int32), np.array(list(coef.values())))
        self.columns += 1

    def prices(self, point: np.ndarray) -> _Prices:
        """The multipliers of a point in the master's dual space (``solve``'s order)."""
        p, rows, types = self.problem, self.rows, self.problem.n_types
        lam = np.zeros(p.n_targets)
        nu = np.zeros((p.n_targets, types))
        rho = np.zeros((p.n_uavs, types))
        lam[self.targets] = point[:rows]
        if self.resources:
            nu[self.targets] = point[rows:rows + rows * types].reshape(rows, types)
            rho[:] = point[rows + rows * types:].reshape(p.n_uavs, types)
        return _Prices(p, lam, nu, rho)

    def integer_routes(self, problem: AllocationProblem, budget: Budget
                       ) -> list[tuple[int, ...]] | None:
        """Per UAV its route's targets in the master's integer optimum over the elementary
        routes found (coverage slacks off, each UAV holding what its credited targets need;
        each target on one route, or if that is infeasible on at least one: a coalition in
        the plan), or None (none found within ``budget``)."""
        h, count = self.highs, len(self.routes)
        if count == 0:
            return None
        columns = np.arange(self.first, self.first + count, dtype=np.int32)
        h.changeColsIntegrality(count, columns, np.full(count, highspy.HighsVarType.kInteger))
        for c, (_, visits) in enumerate(self.routes):
            if len({j for j, _ in visits}) != len(visits):  # revisits: no plan's route
                h.changeColBounds(self.first + c, 0.0, 0.0)
        if self.slacks:
            zeros = np.zeros(self.slacks)
            h.changeColsBounds(self.slacks, np.arange(self.slacks, dtype=np.int32), zeros, zeros)
        for i in range(problem.n_uavs):
            mine = [c for c, (owner, _) in enumerate(self.routes) if owner == i]
            for k in range(problem.n_types):
                need = [float(sum(problem.requirement[j, k] for j, credited
                                  in self.routes[c][1] if credited)) for c in mine]
                h.addRow(-highspy.kHighsInf, float(problem.resources[i, k]), len(mine),
                         np.array([self.first + c for c in mine], dtype=np.int32),
                         np.array(need))
        for covering in (False, True) if self.slacks else (False,):
            if covering:
                rows = np.arange(self.rows, dtype=np.int32)
                h.changeRowsBounds(self.rows, rows, np.ones(self.rows),
                                   np.full(self.rows, highspy.kHighsInf))
            if budget.expired():
                return None
            left = budget.remaining()
            h.setOptionValue("time_limit", highspy.kHighsInf if left is None
                             else left / (1 if covering or not self.slacks else 2))
            h.run()
            check_interrupt()  # HiGHS's callbacks catch Ctrl-C and carry on
            if h.getInfo().primal_solution_status == 2:  # a feasible solution
                values = np.asarray(h.getSolution().col_value)[self.first:]
                chosen: list[tuple[int, ...]] = [() for _ in range(problem.n_uavs)]
                for (i, visits), z in zip(self.routes, values, strict=True):
                    if z > 0.5:
                        chosen[i] = tuple(j for j, _ in visits)
                return chosen
        return None

    def solve(self) -> tuple[float, np.ndarray, np.ndarray]:
        """The master's value, its duals as multipliers (lambda per target row, then nu per
        (target, type) and rho per (UAV, type) with ``resources``) and mu per UAV."""
        self.highs.run()
        check_interrupt()
        dual = -np.asarray(self.highs.getSolution().row_dual)
        objective = -float(self.highs.getInfo().objective_function_value)
        rows, uavs = self.rows, self.uavs
        point = dual[:rows]
        if self.resources:
            types = self.problem.n_types
            point = np.concatenate([point, dual[rows + uavs:rows + uavs + (rows + uavs) * types]])
        return objective, point, dual[rows:rows + uavs]
