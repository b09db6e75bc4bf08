"""milp-cg: the exact method at the paper's sizes, a meta-solver over three stages.

lns finds the incumbent, the route relaxation (:mod:`missionopt.allocation.routes`) bounds
it, reduced-cost fixing removes the memberships and arcs no plan better than the incumbent
uses, and the MILP (:mod:`missionopt.allocation.milp`) on what is left proves the optimum
(``docs/milp.md``).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..parallel import usable_threads
from ..registry import ALL_FEATURES, OptionValueError
from ..results import SolutionStatus, Termination, relative_gap
from ._exact import check_objective_signs, required_members
from .constraints import UnsupportedModel
from .evaluate import evaluate
from .lns import LnsOptions, lns
from .milp import GAP_TOLERANCE, AllocationMILP, refuse_inexact
from .negotiation import negotiation
from .problem import Allocation, AllocationProblem, AllocatorResult, register_allocator
from .routes import excluded, route_bound

# milp-cg's lns runs from further seeds: this many without a time limit; none shorter than
# _MIN_RESTART_TIME seconds (lns would only return the negotiation plan).
_RESTARTS = 10
_MIN_RESTART_TIME = 1.0
# With less than this share of the limit left the exact MILP is not started: at 6 x 25-30 its
# build and HiGHS's load alone take 3-4 s under load (an overrun that proves nothing).
_MIN_MILP_SHARE = 0.1


def _check_shares(options: Mapping[str, Any]) -> None:
    """milp-cg's shares, each in [0, 1] (the registration's ``validate``)."""
    for name in ("lns_share", "bound_share", "plan_share"):
        share = options.get(name, 0.0)
        if not 0.0 <= share <= 1.0:
            raise OptionValueError(f"milp-cg: {name} must be in [0, 1], got {share}")


@register_allocator("milp-cg", doc="the exact method at the paper's sizes: lns's plan, a "
                    "route bound by column generation, reduced-cost fixing, then the MILP",
                    honours=ALL_FEATURES, fallback="negotiation",
                    validate=_check_shares, options={
    "lns_share": "fraction of the time limit lns's starting plan may take at most",
    "bound_share": "fraction of the time limit the route bound may take (more if it needs "
                   "it to converge)",
    "plan_share": "fraction of the time limit for the integer master over the routes",
    "milp_max_cells": "largest model (UAVs x targets x targets) the milp refinement runs on",
    "milp_max_arcs": "most sequencing arcs left free by reduced-cost fixing for the milp "
                     "refinement (else lns from further seeds)",
    "gap_tolerance": "stop once the relative gap to the bound is at most this",
    "start": "a further plan to start from",
    "scale": "run the swarm-scale method (the sparse route bound, then lns); none: beyond "
             "milp_max_cells",
    "workers": "threads pricing the swarm-scale bound (none: the cores this process may "
               "use, one in a bench worker)"})
def milp_cg(problem: AllocationProblem, *, seed: int | None = None,
            budget: Budget = UNLIMITED, lns_share: float = 0.1,
            bound_share: float = 0.35, plan_share: float = 0.1,
            milp_max_cells: int = 20_000, milp_max_arcs: int = 1000,
            gap_tolerance: float = GAP_TOLERANCE, start: Allocation | None = None,
            scale: bool | None = None, workers: int | None = None) -> AllocatorResult:
    """The exact method at the paper's sizes (``docs/milp.md``): lns's plan as the incumbent
    (its default budget, at most ``lns_share`` of ``budget``'s time), the route bound by column
    generation seeded with it (up to ``bound_share``, or until it converges if that takes
    longer: all but ``plan_share`` of what is left) and the master solved in integers over
    its routes (up to ``plan_share``, 60 s without a limit: often a better plan than lns's at
    20 targets and more). Then, while the gap is open, every membership, arc and first target
    that the route bound shows cannot beat the incumbent is fixed to 0 (reduced-cost
    fixing); when that leaves at most ``milp_max_arcs`` sequencing arcs free (and the model
    has at most ``milp_max_cells`` UAVs x targets x targets), the ``milp`` refinement from
    that plan runs for the rest, otherwise lns from further seeds (10 runs without a limit).
    The bound is the lower of the two certified ones; the plan the best found. ``start``: a
    further plan to start from.

    ``scale`` (None: when the model has more than ``milp_max_cells`` UAVs x targets x
    targets, where the MILP is never built) runs the swarm-scale method instead
    (:func:`_at_scale`): the route bound priced sparsely on ``workers`` threads (None: the
    cores this process may use) for ``bound_share`` of the budget, then lns for the rest."""
    _check_shares({"lns_share": lns_share, "bound_share": bound_share,
                   "plan_share": plan_share})
    check_objective_signs(problem)
    refuse_inexact(problem, "milp-cg")
    if problem.n_uavs * problem.n_targets ** 2 > milp_max_cells if scale is None else scale:
        threads = usable_threads() if workers is None else max(1, workers)
        return _at_scale(problem, seed, budget, bound_share, gap_tolerance, start, threads)
    started = time.perf_counter()
    total = budget.remaining()  # the shares are of the time the call was given

    def seconds(share: float) -> float | None:
        left = budget.remaining()
        return None if left is None or total is None else min(left, share * total)

    def shared(share: float) -> Budget:
        return budget if total is None else budget.capped(share * total)

    timings: dict[str, float] = {}
    tick = time.perf_counter()
    # lns's own default budget (10 s + 10 x negotiation's time), capped by its share.
    heuristic = _lns(problem, seed=seed, budget=shared(lns_share))
    timings["lns"] = time.perf_counter() - tick
    best: tuple[float, Allocation] | None = None
    # Every plan is re-evaluated: only those feasible under the whole model count.
    for plan in (None if heuristic is None else heuristic.allocation, start):
        verdict = None if plan is None else evaluate(problem, plan)
        if verdict is not None and verdict.feasible and verdict.utility is not None and (
                best is None or verdict.utility > best[0]):
            best = (verdict.utility, plan)
    info: dict[str, Any] = {"lns_utility": None if best is None else best[0]}
    tick = time.perf_counter()
    plan_time = seconds(plan_share)
    left = budget.remaining()
    # Unconverged, the bound is what is missing (6 x 30 under load): it gets the MILP's time.
    routes = route_bound(problem, budget=budget, bound_time=seconds(bound_share),
                         plans=[] if best is None else [best[1]],
                         plan_time=60.0 if plan_time is None else plan_time,
                         converge_time=None if left is None or plan_time is None
                         else left - plan_time)
    timings["bound"] = time.perf_counter() - tick
    info["route_bound"] = routes.info()
    if routes.plan is not None and routes.plan_value is not None and (
            best is None or routes.plan_value > best[0]):
        best = (routes.plan_value, routes.plan)
    upper = math.inf if routes.bound is None else routes.bound
    milp_result = None
    floor = -math.inf
    n_cells = problem.n_uavs * problem.n_targets ** 2
    searched = False
    gap_open = _open(upper, best, gap_tolerance)
    fixing, arcs = None, 0
    if gap_open and best is not None and routes.relaxation is not None:
        # Reduced-cost fixing: what cannot beat the incumbent is left out, so the MILP's
        # bound certifies the rest and the incumbent the part left out.
        fixing = excluded(routes, best[0], budget)
        # Every feasible plan holds a required membership: fixing it at 0 would leave none.
        required = required_members(problem)
        fixing = ({(i, j) for i, j in fixing[0] if not required[i, j]}, *fixing[1:])
        counts = routes.relaxation.cand.sum(axis=1)
        arcs = int(np.sum(counts * (counts - 1)))
    free = arcs - (0 if fixing is None else len(fixing[1]))
    if (fixing is not None and best is not None and free > milp_max_arcs
            and not budget.expired()):
        # The MILP proves nothing with this many arcs left free (6 x 15 with 934 free in
        # 170 s, 6 x 20-30: no better bound or plan); lns's local optima differ by seed (by
        # up to 2% at 6 x 30), so the rest goes to lns from further seeds.
        info["fixed"] = {"memberships": len(fixing[0]), "arcs": len(fixing[1]),
                         "starts": len(fixing[2]), "of_arcs": arcs}
        tick = time.perf_counter()
        found_by_seed = []
        for k in range(1, (1 + _RESTARTS) if total is None else sys.maxsize):
            left = budget.remaining()
            if left is not None and left < _MIN_RESTART_TIME:
                searched = True
                break
            again = _lns(problem, seed=None if seed is None else seed + k, budget=budget)
            if again is None:
                searched = True
                break
            verdict = evaluate(problem, again.allocation)
            if verdict.feasible and verdict.utility is not None:
                found_by_seed.append(verdict.utility)
                if verdict.utility > best[0]:
                    best = (verdict.utility, again.allocation)
        timings["restarts"] = time.perf_counter() - tick
        info["restarts"] = found_by_seed
    elif gap_open and n_cells <= milp_max_cells and (
            total is None or (budget.remaining() or 0.0) >= _MIN_MILP_SHARE * total):
        tick = time.perf_counter()
        exact = AllocationMILP(problem, budget=budget)
        if fixing is not None and best is not None and exact.interrupted is None:
            info["fixed"] = _fix(exact, *fixing)
            floor = best[0]
        # What the build left of the budget is the solve's.
        milp_result = exact.solve(budget, seed=seed, gap_tolerance=gap_tolerance,
                                  start=None if best is None else best[1])
        timings["milp"] = time.perf_counter() - tick
        info["milp"] = {k: milp_result.info.get(k) for k in ("gap", "termination", "nodes",
                                                              "iterations")}
        info["milp"]["bound"] = milp_result.bound
        info["milp"]["solution_status"] = milp_result.solution_status
        proved_infeasible = milp_result.termination is Termination.INFEASIBLE
        if proved_infeasible and floor > -math.inf:
            # No plan beats the incumbent outside the fixed elements: it is optimal.
            upper = min(upper, floor)
        elif proved_infeasible:
            return AllocatorResult(Allocation.empty(problem), "milp-cg",
                                   termination=Termination.INFEASIBLE,
                                   solution_status=SolutionStatus.NONE, seed=seed,
                                   timings=timings, info=info, message=milp_result.message)
        if milp_result.bound is not None:
            upper = min(upper, max(milp_result.bound, floor))
        found = milp_result.info.get("utility")
        if found is not None and (best is None or found > best[0]):
            best = (float(found), milp_result.allocation)
    timings["allocate"] = time.perf_counter() - started
    if best is None:
        late = total is not None and budget.expired()
        return AllocatorResult(Allocation.empty(problem), "milp-cg",
                               termination=Termination.TIME_LIMIT if late
                               else Termination.INFEASIBLE,
                               solution_status=SolutionStatus.NONE,
                               bound=None if math.isinf(upper) else upper, seed=seed,
                               timings=timings, info=info,
                               message=(heuristic.message if heuristic is not None else "")
                               or "no feasible plan found")
    timed_out = total is not None and (searched or (budget.remaining() or 0.0) <= 1e-3)
    return _finished(best, upper, timed_out, gap_tolerance, seed, timings, info)


def _at_scale(problem: AllocationProblem, seed: int | None, budget: Budget,
              bound_share: float, gap_tolerance: float, start: Allocation | None,
              workers: int) -> AllocatorResult:
    """milp-cg beyond the MILP's sizes: negotiation's plan (or ``start``, when better) seeds
    the route bound (:func:`route_bound` with sparse pricing on ``workers`` threads, at most
    ``bound_share`` of the budget; without a deadline until it converges), then lns searches
    from the best plan for the rest of the budget (its default budget without a deadline). No
    reduced-cost fixing and no MILP: the MILP is beyond its size limit there. With a deadline
    lns does not stop when it stalls: the bound can be done in a fraction of the time (at
    20 x 60 bound and lns together took 32 s of 600 when lns still stopped there), and the
    rest is lns's."""
    started = time.perf_counter()
    total = budget.remaining()
    timings: dict[str, float] = {}
    opening = negotiation(problem)
    timings["negotiation"] = time.perf_counter() - started
    best: tuple[float, Allocation] | None = None
    for plan in (opening.allocation, start):
        verdict = None if plan is None else evaluate(problem, plan)
        if verdict is not None and verdict.feasible and verdict.utility is not None and (
                best is None or verdict.utility > best[0]):
            best = (verdict.utility, plan)
    info: dict[str, Any] = {"scale": True, "start_utility": None if best is None else best[0],
                            "workers": workers}
    tick = time.perf_counter()
    routes = route_bound(problem, budget=budget,
                         bound_time=None if total is None else bound_share * total,
                         plans=[] if best is None else [best[1]], sparse=True,
                         workers=workers, resources=False)
    timings["bound"] = time.perf_counter() - tick
    info["route_bound"] = routes.info()
    tick = time.perf_counter()
    if best is not None and not budget.expired():
        search = _lns(problem, seed=seed, budget=budget, start=best[1],
                      max_stall=None if total is not None else LnsOptions.max_stall)
        if search is not None:
            verdict = evaluate(problem, search.allocation)
            if verdict.feasible and verdict.utility is not None and verdict.utility > best[0]:
                best = (verdict.utility, search.allocation)
            info["lns"] = {k: search.info.get(k) for k in ("iterations", "improvements",
                                                            "stopped")}
    timings["lns"] = time.perf_counter() - tick
    timings["allocate"] = time.perf_counter() - started
    upper = math.inf if routes.bound is None else routes.bound
    if best is None:
        return AllocatorResult(Allocation.empty(problem), "milp-cg",
                               termination=Termination.TIME_LIMIT if budget.expired()
                               else Termination.INFEASIBLE,
                               solution_status=SolutionStatus.NONE,
                               bound=None if math.isinf(upper) else upper, seed=seed,
                               timings=timings, info=info,
                               message=opening.message or "no feasible plan found")
    return _finished(best, upper, total is not None, gap_tolerance, seed, timings, info)


def _finished(best: tuple[float, Allocation], upper: float, timed_out: bool,
              gap_tolerance: float, seed: int | None, timings: dict[str, float],
              info: dict[str, Any]) -> AllocatorResult:
    """The result of the best plan ``best`` (utility, plan) under the bound ``upper`` (inf:
    none): proven within ``gap_tolerance``, else stopped by the time limit when
    ``timed_out``, else done with a gap left."""
    upper = max(upper, best[0])  # float noise must not put the bound below the plan
    gap = relative_gap(upper if math.isfinite(upper) else None, best[0])
    info["gap"], info["utility"] = gap, best[0]
    stop, solution = Termination.OPTIMAL, SolutionStatus.FEASIBLE
    if gap is not None and gap <= gap_tolerance:
        solution, message = SolutionStatus.OPTIMAL, ""
    elif timed_out:
        stop, message = Termination.TIME_LIMIT, "time limit reached before the gap closed"
    else:
        message = f"gap {gap:.3g} left" if gap is not None else "no bound"
    return AllocatorResult(best[1], "milp-cg", termination=stop, solution_status=solution,
                           bound=upper if math.isfinite(upper) else None, seed=seed,
                           timings=timings, info=info, message=message)


def _lns(problem: AllocationProblem, *, seed: int | None, budget: Budget,
         start: Allocation | None = None, max_stall: int | None = LnsOptions.max_stall
         ) -> AllocatorResult | None:
    """lns with its default budget (capped by ``budget``), or None when it cannot honour the
    model; from ``start`` for all of ``budget`` (its default budget without a deadline)."""
    try:
        if start is not None:
            return lns(problem, seed=seed, budget=budget, start=start,
                       default_budget=not budget.limited, max_stall=max_stall)
        return lns(problem, seed=seed, budget=budget, default_budget=True)
    except UnsupportedModel:
        return None


def _fix(milp: AllocationMILP, visits: set[tuple[int, int]], arcs: set[tuple[int, int, int]],
         starts: set[tuple[int, int]]) -> dict[str, int]:
    """Fix the MILP's variables of excluded elements to 0; the counts fixed."""
    md = milp.model
    count = {"memberships": 0, "arcs": 0, "starts": 0}
    for i, j in visits:
        if (i, j) in md.P and not md.x[i, j].fixed:
            md.x[i, j].fix(0)
            count["memberships"] += 1
    for key in arcs:
        if key in md.A and not md.arc[key].fixed:
            md.arc[key].fix(0)
            count["arcs"] += 1
    for key in starts:
        if key in md.P and not md.start[key].fixed:
            md.start[key].fix(0)
            count["starts"] += 1
    count["of_arcs"] = len(md.A)
    return count


def _open(upper: float, best: tuple[float, Allocation] | None, tolerance: float) -> bool:
    gap = relative_gap(upper if math.isfinite(upper) else None, None if best is None else best[0])
    return gap is None or gap > tolerance
