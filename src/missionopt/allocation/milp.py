"""Exact MILP allocator (Pyomo + HiGHS through highspy) with a certified upper bound.

The model is exact for the evaluator's problem (coalitions, per-UAV sequences, consumption,
range, synchronised arrival, deadlock-free waiting) except for the reward exp(-beta t_j), which
is replaced by its chords over breakpoints. Chords of a convex function lie above it, so the
MILP's dual bound is a valid upper bound on the true optimum; the MILP's plan re-scored by
:func:`evaluate` is a lower bound. Breakpoints are added at the plan's arrival times and the
MILP re-solved until the two meet. The formulation is written out in ``docs/milp.md``.

The constraints come in named blocks (:data:`BLOCKS`: routing, timing, lateness, resources,
cuts, reward, rules), each a Pyomo ``Block`` of the model that can be switched off or
replaced. Extend before solving::

    milp = AllocationMILP(problem, blocks={"cuts": None})    # built without the cuts
    milp.model.lateness.deactivate()                          # and without these
    milp.model.no_u1_t2 = Constraint(expr=milp.model.x[0, 1] == 0)
    milp.add_objective_term(-0.5 * milp.model.y[2])
    result = milp.solve(Budget.seconds(30))
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Mapping
from itertools import pairwise
from typing import Any

import highspy
import numpy as np
import pyomo.environ as pyo
from pyomo.common.tee import capture_output
from pyomo.contrib.solver.common.factory import SolverFactory
from pyomo.contrib.solver.common.results import SolutionStatus as PyomoSolutionStatus
from pyomo.contrib.solver.common.results import TerminationCondition
from pyomo.core.expr.numeric_expr import LinearExpression

from ..budget import UNLIMITED, Budget
from ..interrupts import check as check_interrupt
from ..limits import SizeLimit, cells
from ..outputs import atomic_path
from ..registry import ALL_FEATURES, ALLOCATORS, OptionValueError
from ..results import SolutionStatus, Termination, relative_gap
from ._exact import (
    RANGE_TOLERANCE,
    arrival_time_bounds,
    candidate_members,
    check_objective_signs,
    required_members,
    shortest_chain_lengths,
    timely_members,
    travel_times,
)
from .constraints import UnsupportedModel
from .evaluate import evaluate
from .problem import Allocation, AllocationProblem, AllocatorResult, register_allocator

GAP_TOLERANCE = 1e-6
EXPORT_FORMATS = ("lp", "mps")
# Initial chords overshoot exp(-beta t) by at most this fraction of exp(-beta lo_j).
CHORD_TOLERANCE = 3e-3
# HiGHS stops each chord MILP at a tenth of the target gap so refinement can reach the target.
_MIP_REL_GAP = 1e-7
_MIP_ABS_GAP = 1e-9
# HiGHS's default feasibility tolerance (1e-6) lets a solution's objective exceed its true
# chord value by about that much, which alone would keep the gap above 1e-6.
_FEASIBILITY_TOLERANCE = 1e-9
# Target pairs whose fastest leg is shorter than this (seconds) get explicit order variables:
# time constraints alone cannot exclude waiting cycles along (near) zero-length legs.
_SHORT_LEG_TIME = 1e-3
_MAX_SYMMETRY_TARGETS = 20
_MIN_HIGHS_TIME = 1e-3
# Entry-time levels per target (valid for any choice; more cut deeper but cost rows).
_MAX_LEVELS = 40
# Rows handed to HiGHS between two looks at the clock (about 0.2 s at 6 x 30).
_LOAD_CHUNK = 2000


class AllocationMILP:
    """The MILP of one allocation problem, extensible before :meth:`solve`.

    ``model`` is a Pyomo ``ConcreteModel`` with the components listed in ``docs/milp.md``
    (``x[i, j]``, ``y[j]``, ``t[j]``, ``start[i, j]``, ``arc[i, m, j]``, ``end[i, j]``,
    ``c[i, j, k]``, ``q[i, j]``, ``g[j]``, the expression ``utility`` and ``objective_extra``,
    the objective ``obj``, and the block ``exp_pw`` rebuilt at each refinement). Add constraints
    as new components of ``model``; add objective terms with :meth:`add_objective_term`.

    Options: ``initial_segments`` even chords per target before refinement, refined further
    until no initial chord overshoots exp(-beta t) by more than ``chord_tolerance`` times
    exp(-beta lo_j) (0 turns that off); ``blocks`` replaces named constraint blocks
    (:data:`BLOCKS`) by your own builders ``f(milp, block)`` or leaves them out (None); a
    built block can also be switched off, ``milp.model.cuts.deactivate()``; ``symmetry_breaking``
    orders interchangeable UAVs (those no rule names; turn off when your own raw Pyomo rows
    tell them apart);
    ``integer_consumption`` makes ``c`` integer and reads the plan's consumption from it
    (needed only when your constraints involve ``c``; otherwise ``c`` is continuous, which is
    exact by the integrality of flows, and the consumption is recomputed by max flow).

    ``budget`` (:class:`missionopt.budget.Budget`) bounds the build: it is checked before
    each block, and once it has passed the rest is left
    out, ``interrupted`` names the stage cut short, and :meth:`solve` returns at once with
    status ``time_limit`` (its ``start`` plan as the incumbent when feasible). Without a
    deadline the model is always built whole.
    """

    def __init__(self, problem: AllocationProblem, *, initial_segments: int = 2,
                 chord_tolerance: float = CHORD_TOLERANCE, symmetry_breaking: bool = True,
                 integer_consumption: bool = False,
                 blocks: Mapping[str, BlockBuilder | None] | None = None,
                 budget: Budget = UNLIMITED) -> None:
        unknown = sorted(set(blocks or {}) - set(BLOCKS))
        if unknown:
            raise ValueError(f"unknown MILP blocks {', '.join(unknown)} "
                             f"(known: {', '.join(BLOCKS)})")
        self._builders: dict[str, BlockBuilder | None] = dict(blocks or {})
        if initial_segments < 1:
            raise OptionValueError(f"initial_segments must be >= 1, got {initial_segments}")
        if not chord_tolerance >= 0:
            raise OptionValueError(f"chord_tolerance must be >= 0, got {chord_tolerance}")
        check_objective_signs(problem)
        refuse_inexact(problem, "milp")
        started = time.perf_counter()
        self._budget = budget
        self.interrupted: str | None = None
        self.initial_segments = initial_segments
        self.chord_tolerance = chord_tolerance
        self.symmetry_breaking = symmetry_breaking
        self.integer_consumption = integer_consumption
        self.model = self.build(problem)
        self.build_time = time.perf_counter() - started
        self._solver: Any = None

    # ------------------------------------------------------------------ model
    def build(self, problem: AllocationProblem) -> pyo.ConcreteModel:
        """A fresh model of ``problem`` (also sets the analysis this object solves with): the
        shared variables on the model, each named constraint block (:data:`BLOCKS`) as a Pyomo
        ``Block`` of it (``model.routing``, ...; replaced or left out as the constructor's
        ``blocks`` say), the objective and the chord block ``exp_pw``."""
        self.problem = problem
        self._entered: dict[tuple[int, int, int, bool, float], Any] = {}
        self._entry_vars: dict[tuple[int, int, int], list[tuple[Any, float]]] = {}
        self._analyse(problem)
        model = pyo.ConcreteModel(name=f"allocation[{problem.name}]")
        # The blocks' builders (and the rules' milp_rows) may read it as ``milp.model``.
        self.model = model
        self._solver = None
        if self._budget.expired():  # the variables take seconds at 6 x 25 under load
            self.interrupted = "the variables"
            return model
        self._variables(model)
        for name in BLOCKS:
            builder = self._builders.get(name, _DEFAULT_BLOCKS[name])
            if builder is not None:
                if self._budget.expired():
                    self.interrupted = f"the {name} block"
                    return model
                block = pyo.Block()
                model.add_component(name, block)
                builder(self, block)
        if self._budget.expired():
            self.interrupted = "the objective"
            return model
        self._objective(model)
        self._add_piecewise(model)
        return model

    def _analyse(self, p: AllocationProblem) -> None:
        """Candidates, time bounds, breakpoints, entry moves and lateness levels."""
        n, m, kk = p.n_uavs, p.n_targets, p.n_types
        self.start_time, self.leg_time = travel_times(p)
        cand = candidate_members(p)
        cand &= self._coverable(cand)[None, :]
        # Targets left uncoverable take their precedences' ``after`` targets along.
        cand = timely_members(p, cand)
        self.cand = cand
        self.earliest = shortest_chain_lengths(p) / p.speed[:, None]
        self.lo, self.hi = arrival_time_bounds(p, cand)
        self.lo = np.minimum(np.maximum(self.lo, self._coalition_earliest()), self.hi)
        self.breakpoints = {j: self._initial_breakpoints(j) for j in range(m)
                            if cand[:, j].any()}
        self.endurance = p.max_range * (1 + RANGE_TOLERANCE) / p.speed
        self.pairs = [(i, j) for i in range(n) for j in range(m) if cand[i, j]]
        self.arcs = [(i, a, b) for i in range(n) for a in range(m) for b in range(m)
                     if a != b and cand[i, a] and cand[i, b]]
        self.uses = [(i, j, k) for i, j in self.pairs for k in range(kk)
                     if p.requirement[j, k] > 0 and p.resources[i, k] > 0]
        self.into = {(i, j): [] for i, j in self.pairs}
        self.out_of = {(i, j): [] for i, j in self.pairs}
        for i, a, b in self.arcs:
            self.out_of[i, a].append(b)
            self.into[i, b].append(a)
        self.entries = self._entries(self.into)
        self.levels = self._lateness_levels(self.entries)
        self._level_times = {j: [tau for _, tau in steps] for j, steps in self.levels.items()}
        self.short_legs = sorted({(a, b) for i, a, b in self.arcs
                                  if self.leg_time[i, a, b] < _SHORT_LEG_TIME})
        self.covers = self._covers()
        self.fewest = self._fewest_members()
        # A required pair no plan can have (out of range or time): no feasible plan.
        self.hopeless = bool((required_members(p) & ~cand).any())

    def _variables(self, model: pyo.ConcreteModel) -> None:
        """Sets and the variables every block shares (``docs/milp.md``)."""
        p, cand, lo, hi = self.problem, self.cand, self.lo, self.hi
        n, m, kk = p.n_uavs, p.n_targets, p.n_types
        model.I = pyo.Set(initialize=range(n), ordered=True)
        model.J = pyo.Set(initialize=range(m), ordered=True)
        model.K = pyo.Set(initialize=range(kk), ordered=True)
        model.P = pyo.Set(initialize=self.pairs, dimen=2, ordered=True)
        model.A = pyo.Set(initialize=self.arcs, dimen=3, ordered=True)
        model.U = pyo.Set(initialize=self.uses, dimen=3, ordered=True)
        model.y = pyo.Var(model.J, domain=pyo.Binary)
        model.x = pyo.Var(model.I, model.J, domain=pyo.Binary)
        for i in range(n):
            for j in range(m):
                if not cand[i, j]:
                    model.x[i, j].fix(0)
        for j in range(m):
            if p.serve_all:
                model.y[j].fix(1)  # an unservable target then makes the model infeasible
            elif not cand[:, j].any():
                model.y[j].fix(0)
        model.start = pyo.Var(model.P, domain=pyo.Binary)
        model.end = pyo.Var(model.P, domain=pyo.Binary)
        model.arc = pyo.Var(model.A, domain=pyo.Binary)
        model.t = pyo.Var(model.J, bounds=lambda _, j: (lo[j], hi[j]))
        model.g = pyo.Var(model.J, bounds=(0.0, 1.0))
        model.q = pyo.Var(model.P, bounds=lambda _, i, j: (0.0, hi[j]))
        c_domain = pyo.NonNegativeIntegers if self.integer_consumption else pyo.NonNegativeReals
        model.c = pyo.Var(model.U, domain=c_domain,
                          bounds=lambda _, i, j, k: (0, min(p.resources[i, k],
                                                            p.requirement[j, k])))
        model.L = pyo.Set(initialize=[(j, s) for j, steps in self.levels.items()
                                      for s in range(len(steps))], dimen=2, ordered=True)
        model.late = pyo.Var(model.L, bounds=(0.0, 1.0))
        model.flow = pyo.Var(model.A, bounds=lambda _, i, a, b: (0.0, hi[a]))
        model.flow_end = pyo.Var(model.P, bounds=lambda _, i, j: (0.0, hi[j]))
        model.S = pyo.Set(initialize=self.short_legs, dimen=2, ordered=True)
        model.before = pyo.Var(model.S, domain=pyo.Binary)
        model.rank = pyo.Var(model.J, bounds=(0, max(m - 1, 0)))

    def entered(self, md: pyo.ConcreteModel, i: int, j: int, late: bool, level: float) -> Any:
        """The sum of UAV i's entry variables into j (``start[i, j]``, ``arc[i, a, j]``)
        arriving at or after ``level`` (``late``) or before it."""
        # One expression per key, built as a flat LinearExpression: the lateness rows reuse
        # each sum once per resource type and cover; rebuilt term by term with sum() they
        # took 2.3 s of a 6 x 30 build (now 0.3 s), and flat sums load into HiGHS faster.
        key = (id(md), i, j, late, level)
        found = self._entered.get(key)
        if found is None:
            moves = self._entry_vars.get((id(md), i, j))
            if moves is None:
                moves = self._entry_vars[id(md), i, j] = [
                    (md.start[i, j] if a is None else md.arc[i, a, j], tau)
                    for a, tau in self.entries[i, j]]
            found = self._entered[key] = LinearExpression(
                [var for var, tau in moves if (tau >= level) == late])
        return found

    def reward_at(self, j: int, t: float) -> float:
        """exp(-beta max(lo_j, t)): j's reward factor at a time the binaries force."""
        return math.exp(-self.problem.beta * max(float(self.lo[j]), t))

    def _objective(self, model: pyo.ConcreteModel) -> None:
        p = self.problem
        model.utility = pyo.Expression(expr=sum(
            p.w1 * float(p.value[j]) * model.g[j] for j in range(p.n_targets)) - sum(
            p.w2 * float(p.speed[i]) / p.length_unit * model.q[i, j] for i, j in self.pairs))
        model.objective_extra = pyo.Expression(expr=0.0)
        model.obj = pyo.Objective(expr=model.utility + model.objective_extra,
                                  sense=pyo.maximize)

    def time_big_m(self, before: int, after: int, gap: float) -> float:
        """A big-M for ``t_after >= t_before + gap - M (1 - y_after)``: with ``after`` not
        served the row must hold at any t within their bounds."""
        return max(0.0, float(self.hi[before]) + float(gap) - float(self.lo[after]))

    def add_objective_term(self, expr: Any) -> None:
        """Add a (linear) term to the maximised objective. Bounds and gaps then refer to
        J + extra, with the extra terms valued at the MILP's solution."""
        extra = self.model.objective_extra
        extra.set_value(extra.expr + expr)

    def _coverable(self, cand: np.ndarray) -> np.ndarray:
        """Targets whose candidates together could meet their requirement."""
        p = self.problem
        capped = np.minimum(p.resources[:, None, :], p.requirement[None, :, :])
        have = np.where(cand[:, :, None], capped, 0).sum(axis=0)
        return np.all(have >= p.requirement, axis=1)

    def _coalition_earliest(self) -> np.ndarray:
        """Per target, the earliest time any covering coalition can have all its members
        there: the least tau such that the candidates able to arrive by tau cover it."""
        p = self.problem
        earliest = np.zeros(p.n_targets)
        for j in range(p.n_targets):
            members = np.flatnonzero(self.cand[:, j])
            if len(members) == 0:
                continue
            capped = np.minimum(p.resources[members], p.requirement[j])
            order = np.argsort(self.earliest[members, j], kind="stable")
            covered = np.all(np.cumsum(capped[order], axis=0) >= p.requirement[j], axis=1)
            first = np.flatnonzero(covered)
            earliest[j] = self.earliest[members[order[first[0]]], j] if len(first) else 0.0
        return earliest

    def _entries(self, into: dict[tuple[int, int], list[int]]
                 ) -> dict[tuple[int, int], list[tuple[int | None, float]]]:
        """Per candidate pair (i, j), the moves by which i can enter j (None for its start, or
        the predecessor a) with the earliest arrival each allows: the direct flight time, or
        a's service and the leg after t_a >= max(lo_a, i's own earliest time at a)."""
        service = self.problem.service
        return {(i, j): [(None, float(self.start_time[i, j]))] + [
            (a, float(max(self.lo[a], self.earliest[i, a]) + service[a]
                      + self.leg_time[i, a, j]))
            for a in predecessors] for (i, j), predecessors in into.items()}

    def _lateness_levels(self, entries: dict[tuple[int, int], list[tuple[int | None, float]]]
                         ) -> dict[int, list[tuple[float, float]]]:
        """Per servable target, the distinct entry times above lo_j as steps (rise over the
        previous level, the level's time)."""
        times: dict[int, list[float]] = {j: [] for j in self.breakpoints}
        for (_, j), moves in entries.items():
            if j in times:
                times[j].extend(tau for _, tau in moves if tau > self.lo[j])
        levels: dict[int, list[tuple[float, float]]] = {}
        for j, values in times.items():
            distinct = _dedupe(sorted(values), float(self.hi[j])) if values else []
            if len(distinct) > _MAX_LEVELS:
                # Any set of levels is valid; keep evenly ranked ones (earliest included).
                ranks = np.linspace(0, len(distinct) - 1, _MAX_LEVELS).round().astype(int)
                distinct = [distinct[r] for r in sorted(set(ranks.tolist()))]
            previous = float(self.lo[j])
            steps = []
            for tau in distinct:
                if tau - previous > 1e-9 * max(1.0, float(self.hi[j])):
                    steps.append((tau - previous, tau))
                    previous = tau
            levels[j] = steps
        return levels

    def _covers(self) -> dict[tuple[int, int, int], tuple[list[int], int]]:
        """Knapsack covers per target j and type k: for each distinct capped holding alpha,
        the candidates holding at least alpha and the fewest r of them any covering coalition
        contains (the others together, plus r - 1 of the largest, fall short)."""
        p = self.problem
        covers: dict[tuple[int, int, int], tuple[list[int], int]] = {}
        for j in self.breakpoints:
            members = np.flatnonzero(self.cand[:, j])
            for k in np.flatnonzero(p.requirement[j] > 0):
                need = int(p.requirement[j, k])
                held = np.minimum(p.resources[members, k], need)
                for alpha in np.unique(held[held > 0]).tolist():
                    big = np.sort(held[held >= alpha])[::-1]
                    short = need - int(held[held < alpha].sum())
                    if short <= 0:
                        continue
                    reached = np.flatnonzero(np.cumsum(big) >= short)
                    if len(reached):
                        covers[int(j), int(k), int(alpha)] = (
                            members[held >= alpha].tolist(), int(reached[0]) + 1)
        return covers

    def _fewest_members(self) -> np.ndarray:
        """A lower bound on the coalition size of each target: per resource type, the fewest
        candidates whose (capped) holdings reach the requirement."""
        p = self.problem
        fewest = np.ones(p.n_targets, dtype=int)
        for j in range(p.n_targets):
            for k in np.flatnonzero(p.requirement[j] > 0):
                holdings = np.sort(np.minimum(p.resources[self.cand[:, j], k],
                                              p.requirement[j, k]))[::-1]
                reached = np.flatnonzero(np.cumsum(holdings) >= p.requirement[j, k])
                if len(reached):
                    fewest[j] = max(fewest[j], int(reached[0]) + 1)
        return fewest

    def _interchangeable_pairs(self) -> list[tuple[int, int]]:
        """Consecutive UAVs of each group of identical ones (same data in every table, named
        by no rule; none with a rule of a user's own class, which may tell any apart)."""
        p = self.problem
        if not all(rule.builtin for rule in p.constraints):
            return []
        named = {rule.uav for rule in p.constraints if getattr(rule, "uav", None) is not None}
        groups: dict[bytes, list[int]] = {}
        for i in range(p.n_uavs):
            if i in named:
                continue
            key = b"".join(np.ascontiguousarray(a).tobytes() for a in (
                p.resources[i], p.speed[i:i + 1], p.max_range[i:i + 1], p.start_leg[i],
                p.leg[i], self.cand[i]))
            groups.setdefault(key, []).append(i)
        return [(g[n], g[n + 1]) for g in groups.values() for n in range(len(g) - 1)]

    def _initial_breakpoints(self, j: int) -> list[float]:
        """Evenly spaced over [lo_j, hi_j], spaced so that no chord exceeds exp(-beta t) by more
        than ``chord_tolerance`` exp(-beta lo_j), plus every candidate's direct arrival time (a
        first target is often reached straight from the start, so those chords are exact)."""
        lo, hi = float(self.lo[j]), float(self.hi[j])
        points = set(np.linspace(lo, hi, self.initial_segments + 1).tolist())
        points.update(_bounded_error_points(self.problem.beta, lo, hi, self.chord_tolerance))
        direct = self.start_time[self.cand[:, j], j]
        points.update(float(t) for t in direct if lo < t < hi)
        return _dedupe(sorted(points), hi)

    def _add_piecewise(self, model: pyo.ConcreteModel) -> None:
        """``g_j <= chord interpolant of exp(-beta t) at t_j``, as a multiple-choice binary
        form: one segment is chosen, t_j lies in it, g_j is under that segment's chord."""
        if model.find_component("exp_pw") is not None:
            model.del_component("exp_pw")
        beta = self.problem.beta
        segments = [(j, s) for j, pts in self.breakpoints.items() for s in range(
            max(len(pts) - 1, 1))]
        spans = {}
        for j, s in segments:
            pts = self.breakpoints[j]
            left, right = (pts[s], pts[s + 1]) if len(pts) > 1 else (pts[0], pts[0])
            f_left, f_right = math.exp(-beta * left), math.exp(-beta * right)
            slope = (f_right - f_left) / (right - left) if right > left else 0.0
            spans[j, s] = (left, right, f_left, slope)
        # The points this block is built on (refinement may add more before the next one).
        self._block_breakpoints = {j: list(pts) for j, pts in self.breakpoints.items()}
        block = pyo.Block()
        model.exp_pw = block
        block.SEG = pyo.Set(initialize=segments, dimen=2, ordered=True)
        block.choose = pyo.Var(block.SEG, domain=pyo.Binary)
        block.offset = pyo.Var(block.SEG, bounds=lambda _, j, s: (0.0, spans[j, s][1]
                                                                   - spans[j, s][0]))
        by_target = {j: [s for jj, s in segments if jj == j] for j in self.breakpoints}
        block.one_segment = pyo.Constraint(list(by_target), rule=lambda b, j: sum(
            b.choose[j, s] for s in by_target[j]) == 1)
        block.in_segment = pyo.Constraint(block.SEG, rule=lambda b, j, s: b.offset[j, s] <= (
            spans[j, s][1] - spans[j, s][0]) * b.choose[j, s])
        block.position = pyo.Constraint(list(by_target), rule=lambda b, j: model.t[j] == sum(
            spans[j, s][0] * b.choose[j, s] + b.offset[j, s] for s in by_target[j]))
        block.chord = pyo.Constraint(list(by_target), rule=lambda b, j: model.g[j] <= sum(
            spans[j, s][2] * b.choose[j, s] + spans[j, s][3] * b.offset[j, s]
            for s in by_target[j]))
        for j in range(self.problem.n_targets):
            if j not in self.breakpoints:
                model.t[j].fix(0.0)
                model.g[j].fix(0.0)

    # ------------------------------------------------------------------ export
    def write(self, path: str | os.PathLike[str], fmt: str = "lp",
              budget: Budget = UNLIMITED) -> None:
        """Write the model as :meth:`solve` would solve it next, in ``fmt`` (``lp`` or
        ``mps``, :data:`EXPORT_FORMATS`) with symbolic names (``x[0,1]``, the blocks'
        constraint names): the chord block rebuilt on the current breakpoints, so after a
        solve the final ones. Fixed variables become constants (Pyomo's
        ``ONE_VAR_CONSTANT`` column carries any objective offset), so another solver's optimum
        of the file is this model's. Written beside ``path`` and renamed into place.

        ``budget``: the writing stops once it has expired, raising :class:`WriteTimeLimit`,
        and nothing is written (an MPS file is not started when the LP it is converted from
        took so long that its conversion would end past it)."""
        from pyomo.repn.plugins.lp_writer import LPWriter

        if fmt not in EXPORT_FORMATS:
            raise ValueError(f"unknown model format {fmt!r} (use {' or '.join(EXPORT_FORMATS)})")
        if self._block_breakpoints != self.breakpoints:
            self._add_piecewise(self.model)

        def write_lp(lp_path: os.PathLike[str]) -> None:
            with open(lp_path, "w", newline="") as handle:
                LPWriter().write(self.model, _StoppingStream(handle, budget),
                                 symbolic_solver_labels=True)

        with atomic_path(path, suffix=f".{fmt}") as tmp:
            if fmt == "lp":
                write_lp(tmp)
                return
            # Pyomo's MPS writer is several times slower than its LP writer (47 s for the
            # LP of a 10 x 40 coalition model): HiGHS converts the LP, names kept.
            lp_path = tmp.with_name(f"{tmp.name}.lp")
            try:
                started = time.monotonic()
                write_lp(lp_path)
                left = budget.remaining()
                if left is not None and _MPS_PER_LP * (time.monotonic() - started) > left:
                    raise WriteTimeLimit("the MPS conversion would end past the time limit")
                highs = highspy.Highs()
                highs.setOptionValue("output_flag", False)
                if (highs.readModel(str(lp_path)) == highspy.HighsStatus.kError
                        or highs.writeModel(str(tmp)) == highspy.HighsStatus.kError):
                    raise RuntimeError(f"HiGHS could not convert the model to MPS ({tmp})")
            finally:
                lp_path.unlink(missing_ok=True)

    # ------------------------------------------------------------------ solve
    def load(self, budget: Budget = UNLIMITED) -> bool:
        """Hand the model to HiGHS now (otherwise the first :meth:`solve` does), block by
        block in chunks of rows, checking ``budget`` between chunks; False, with nothing
        kept, when it expires first. The order of rows and
        columns is the one Pyomo's own ``set_instance`` gives."""
        if self._solver is not None:
            return True
        model = self.model
        # Fixed variables stay columns with equal bounds: fixing and unfixing (lns repairs)
        # then changes bounds instead of making Pyomo regenerate every constraint.
        solver = SolverFactory("highs", treat_fixed_vars_as_params=False)
        blocks = [b for b in model.component_objects(pyo.Block, descend_into=False)
                  if b.active]
        objectives = [o for o in model.component_objects(pyo.Objective, descend_into=True)
                      if o.active]
        # Pyomo loads a whole model in one call (3 s at 6 x 30 targets): the model's own rows
        # go first, each block's are then added as HiGHS would have got them.
        for component in (*blocks, *objectives):
            component.deactivate()
        try:
            solver.set_instance(model)
        finally:
            for component in (*blocks, *objectives):
                component.activate()
        # HiGHS prints notes (an empty Hessian) on the process's stdout; set_instance hides
        # them the same way.
        with capture_output(capture_fd=True):
            for block in blocks:
                rows = list(block.component_data_objects(pyo.Constraint, active=True,
                                                         descend_into=True))
                for first in range(0, len(rows), _LOAD_CHUNK):
                    if budget.expired():
                        return False
                    solver.add_constraints(rows[first:first + _LOAD_CHUNK])
            if objectives:
                solver.set_objective(objectives[0])
        self._solver = solver
        return True

    def solve(self, budget: Budget = UNLIMITED, *, seed: int | None = None,
              gap_tolerance: float = GAP_TOLERANCE, max_iterations: int = 30,
              tee: bool = False, start: Allocation | None = None) -> AllocatorResult:
        """Solve, refining the chords at each plan's arrival times until the certified
        relative gap (UB - LB) / |UB| (:func:`~missionopt.results.relative_gap`, as milp-cg) is
        at most ``gap_tolerance``.

        ``budget`` bounds the whole loop; when it expires the best
        plan so far and the best bound are returned with status ``time_limit``. ``start``: a
        feasible plan handed to HiGHS as its first incumbent (it prunes against it from the
        first node; a plan the model cannot represent, e.g. with a pruned membership, or one
        breaking added constraints, is ignored by HiGHS). It is not counted as a lower bound
        unless HiGHS returns it.
        """
        started = time.perf_counter()
        p, model = self.problem, self.model
        random_seed = 0 if seed is None else int(seed) % (2**31 - 1)
        if self.interrupted is not None:
            return self._interrupted_result(start, gap_tolerance, random_seed, started)
        has_extra = not _is_zero(model.objective_extra.expr)

        best: tuple[float, Allocation, float] | None = None  # (lower bound, plan, utility)
        if self._empty_feasible() and not has_extra:
            best = (0.0, Allocation.empty(p), 0.0)
        upper = math.inf if has_extra else self._trivial_bound()
        history: list[dict[str, Any]] = []
        nodes = 0
        termination = "not run"
        stopped = infeasible = False
        rejected: list[str] = []
        if self.hopeless:
            return self._result(None, upper, False, True, "trivial", 0, history, rejected,
                                gap_tolerance, random_seed, time.perf_counter() - started)
        if not self.breakpoints and not has_extra:
            # Nothing can be served: no model to solve (HiGHS would see an empty one).
            if (p.serve_all and p.n_targets) or not self._empty_feasible():
                infeasible = True
            else:
                best, upper, termination = (0.0, Allocation.empty(p), 0.0), 0.0, "trivial"
            return self._result(best, upper, False, infeasible, termination, 0, history,
                                rejected, gap_tolerance, random_seed,
                                time.perf_counter() - started)
        if not self.load(budget):
            result = self._result(best, upper, True, False, "not run", 0, history, rejected,
                                  gap_tolerance, random_seed, time.perf_counter() - started)
            if result.termination is Termination.TIME_LIMIT:
                result.message = ("time limit reached while handing the model to HiGHS; "
                                  "HiGHS not run")
            return result
        warm_start = start is not None and self._load_plan(start)
        for iteration in range(max_iterations):
            left = budget.remaining()
            if budget.expired():
                stopped = True
                break
            tick = time.perf_counter()
            results = self._solver.solve(
                model, tee=tee, threads=1,
                time_limit=None if left is None else max(left, _MIN_HIGHS_TIME),
                load_solutions=False, raise_exception_on_nonoptimal_result=False,
                # The model's integer values (the start or the previous solution) as HiGHS's
                # MIP start; HiGHS completes the continuous ones by an LP.
                warmstart_discrete_vars=warm_start,
                # output_flag: HiGHS's own warnings (tiny coefficients) bypass tee=False.
                solver_options={"random_seed": random_seed, "mip_rel_gap": _MIP_REL_GAP,
                                "output_flag": bool(tee), "mip_abs_gap": _MIP_ABS_GAP,
                                "mip_feasibility_tolerance": _FEASIBILITY_TOLERANCE,
                                "primal_feasibility_tolerance": _FEASIBILITY_TOLERANCE})
            check_interrupt()  # HiGHS's callbacks catch Ctrl-C and report an error instead
            condition = results.termination_condition
            termination = condition.name
            count = getattr(results.extra_info, "mip_node_count", None)
            nodes += max(int(count), 0) if count is not None else 0
            record: dict[str, Any] = {"iteration": iteration, "termination": termination,
                                      "seconds": time.perf_counter() - tick,
                                      "segments": sum(len(v) - 1 for v in
                                                      self.breakpoints.values())}
            if condition in (TerminationCondition.provenInfeasible,
                             TerminationCondition.infeasibleOrUnbounded):
                infeasible = best is None
                history.append(record)
                break
            bound = results.objective_bound
            if bound is not None and math.isfinite(bound):
                upper = min(upper, float(bound))
            added = warm_start = False
            if results.solution_status in (PyomoSolutionStatus.feasible,
                                           PyomoSolutionStatus.optimal):
                results.solution_loader.load_vars()
                plan, times, problem_note = self._read_plan()
                evaluation = evaluate(p, plan)
                if evaluation.feasible and evaluation.utility is not None:
                    extra = float(pyo.value(model.objective_extra)) if has_extra else 0.0
                    value = evaluation.utility + extra
                    record["plan_value"] = value
                    if best is None or value > best[0]:
                        best = (value, plan, evaluation.utility)
                    added = self._refine(evaluation.arrival_times)
                    added = self._refine(times) or added
                    warm_start = added
                else:
                    rejected.append("; ".join(evaluation.violations) or problem_note)
            record["upper"] = upper
            record["lower"] = None if best is None else best[0]
            history.append(record)
            if condition == TerminationCondition.maxTimeLimit:
                stopped = True
                break
            if condition != TerminationCondition.convergenceCriteriaSatisfied:
                break
            if _gap(upper, best) <= gap_tolerance or not added:
                break
            if iteration + 1 == max_iterations:
                break  # no rebuild for a solve that will not run (the points are kept)
            self._add_piecewise(model)
            if warm_start:
                self._place_on_chords()
        solve_time = time.perf_counter() - started
        return self._result(best, upper, stopped, infeasible, termination, nodes, history,
                            rejected, gap_tolerance, random_seed, solve_time,
                            capped=len(history) == max_iterations)

    def _interrupted_result(self, start: Allocation | None, gap_tolerance: float, seed: int,
                            started: float) -> AllocatorResult:
        """The time-limit result of a model whose build was cut short: the start plan (when
        feasible) or, without serve_all, the empty plan; every reward at its earliest time
        as the bound."""
        p = self.problem
        best = None
        verdict = None if start is None else evaluate(p, start)
        if verdict is not None and verdict.feasible and verdict.utility is not None:
            best = (verdict.utility, start, verdict.utility)
        elif self._empty_feasible():
            best = (0.0, Allocation.empty(p), 0.0)
        result = self._result(best, self._trivial_bound(), True, False, "not run", 0, [], [],
                              gap_tolerance, seed, time.perf_counter() - started)
        if result.termination is Termination.TIME_LIMIT:
            result.message = (f"time limit reached while building the model ({self.interrupted}"
                              " and the rest not built); HiGHS not run")
        return result

    def _empty_feasible(self) -> bool:
        """Serving nothing is a plan: no serve_all, and no rule needs a member."""
        p = self.problem
        return not p.serve_all and (p.plain or evaluate(p, Allocation.empty(p)).feasible)

    def _load_plan(self, plan: Allocation) -> bool:
        """Set every model variable to represent ``plan`` at its true arrival times and
        rewards (under the current chords, which over-estimate them); False if the model
        cannot hold it."""
        p, model = self.problem, self.model
        evaluation = evaluate(p, plan)
        if not evaluation.feasible:
            return False
        member = {(i, j) for i, seq in enumerate(plan.sequences) for j in seq}
        if any(not self.cand[i, j] for i, j in member):
            return False
        times = {j: float(t) for j, t in evaluation.arrival_times.items()}
        served = {j for _, j in member}
        arcs = {(i, a, b) for i, seq in enumerate(plan.sequences) for a, b in pairwise(seq)}
        for j in range(p.n_targets):
            if not model.y[j].fixed:
                model.y[j].set_value(int(j in served))
            t = times.get(j, float(self.lo[j]) if j in self.breakpoints else 0.0)
            if not model.t[j].fixed:
                model.t[j].set_value(min(max(t, float(self.lo[j])), float(self.hi[j])))
            if not model.g[j].fixed:
                model.g[j].set_value(math.exp(-p.beta * t) * (1 - 1e-12) if j in served else 0.0)
        for i, j in model.P:
            seq = plan.sequences[i]
            inside = (i, j) in member
            model.x[i, j].set_value(int(inside))
            model.start[i, j].set_value(int(inside and seq[0] == j))
            model.end[i, j].set_value(int(inside and seq[-1] == j))
            model.q[i, j].set_value(times[j] if inside else 0.0)
            model.flow_end[i, j].set_value(times[j] if inside and seq[-1] == j else 0.0)
        for i, a, b in model.A:
            model.arc[i, a, b].set_value(int((i, a, b) in arcs))
            model.flow[i, a, b].set_value(times[a] if (i, a, b) in arcs else 0.0)
        for i, j, k in model.U:
            model.c[i, j, k].set_value(plan.consumption.get(j, {}).get(i, (0,) * p.n_types)[k])
        for j, s in model.L:
            level = self._level_times[j][s]
            late = j in served and times[j] >= level - 1e-9 * max(1.0, float(self.hi[j]))
            model.late[j, s].set_value(int(late))
        # Ranks: the depth in the waiting graph (flown arcs, waits among served targets; a
        # DAG for a deadlock-free plan).
        edges = [(a, b) for _, a, b in arcs] + [(a, b) for a, b, _ in p.waits
                                                 if a in served and b in served]
        depth = dict.fromkeys(range(p.n_targets), 0)
        for _ in range(p.n_targets):
            for a, b in edges:
                depth[b] = max(depth[b], depth[a] + 1)
        for j in range(p.n_targets):
            model.rank[j].set_value(min(depth[j], max(p.n_targets - 1, 0)))
        flown = {(a, b) for _, a, b in arcs}
        for a, b in model.S:
            model.before[a, b].set_value(int((a, b) in flown))
        self._place_on_chords()
        return True

    def _place_on_chords(self) -> None:
        """Complete the loaded solution for a rebuilt ``exp_pw``: each t_j in its segment, g_j
        under the new chord (breakpoints were added at these t_j, so the chord is exact)."""
        model, block = self.model, self.model.exp_pw
        for j, pts in self._block_breakpoints.items():
            t = min(max(float(pyo.value(model.t[j])), pts[0]), pts[-1])
            s = max(0, min(int(np.searchsorted(pts, t, side="right")) - 1, len(pts) - 2))
            for seg in range(max(len(pts) - 1, 1)):
                block.choose[j, seg].set_value(int(seg == s))
                block.offset[j, seg].set_value(t - pts[s] if seg == s else 0.0)
            chord = math.exp(-self.problem.beta * pts[s])
            if len(pts) > 1:
                chord += (t - pts[s]) * (math.exp(-self.problem.beta * pts[s + 1]) - chord) / (
                    pts[s + 1] - pts[s])
            model.g[j].set_value(min(float(pyo.value(model.g[j])), chord))

    def _result(self, best: tuple[float, Allocation, float] | None, upper: float,
                stopped: bool, infeasible: bool, termination: str, nodes: int,
                history: list[dict[str, Any]], rejected: list[str], gap_tolerance: float,
                seed: int, solve_time: float, capped: bool = False) -> AllocatorResult:
        """``capped``: the refinement loop ran out of iterations (its bound stays certified)."""
        p = self.problem
        timings = {"build": self.build_time, "solve": solve_time}
        gap = _gap(upper, best)
        info: dict[str, Any] = {
            "gap": None if math.isinf(gap) else gap, "termination": termination,
            "nodes": nodes, "iterations": len(history), "history": history,
            "breakpoints": {p.target_ids[j]: len(v) for j, v in self.breakpoints.items()},
            "utility": None if best is None else best[2],
        }
        if rejected:
            info["rejected_plans"] = rejected
        if best is not None:
            upper = max(upper, best[0])  # float noise must not put the bound below a plan
        bound = upper if math.isfinite(upper) else None
        if infeasible:
            return AllocatorResult(Allocation.empty(p), "milp",
                                   termination=Termination.INFEASIBLE,
                                   solution_status=SolutionStatus.NONE, seed=seed,
                                   timings=timings, info=info, message=_infeasible_reason(p))
        allocation = Allocation.empty(p) if best is None else best[1]
        solution = SolutionStatus.NONE if best is None else SolutionStatus.FEASIBLE
        if gap <= gap_tolerance:
            stop, solution, message = Termination.OPTIMAL, SolutionStatus.OPTIMAL, ""
        elif stopped:
            stop, message = Termination.TIME_LIMIT, "time limit reached before the gap closed"
        elif best is None:
            stop, message = Termination.ERROR, f"HiGHS stopped ({termination}) without a plan"
        else:
            stop = _termination(termination, capped)
            message = f"stopped ({termination}) with gap {gap:.3g}"
        return AllocatorResult(allocation, "milp", termination=stop, solution_status=solution,
                               bound=bound, seed=seed, timings=timings, info=info,
                               message=message)

    def _trivial_bound(self) -> float:
        """Every served target's term is at most its reward at the earliest possible time."""
        p = self.problem
        return float(sum(p.w1 * p.value[j] * math.exp(-p.beta * self.lo[j])
                         for j in self.breakpoints))

    def _read_plan(self) -> tuple[Allocation, dict[int, float], str]:
        """The plan in the loaded solution: sequences followed along the arcs."""
        p, model = self.problem, self.model
        sequences = []
        for i in range(p.n_uavs):
            current = next((j for j in range(p.n_targets) if self.cand[i, j]
                            and pyo.value(model.start[i, j]) > 0.5), None)
            seq: list[int] = []
            while current is not None and current not in seq:
                seq.append(current)
                current = next((b for b in range(p.n_targets) if (i, current, b) in model.A
                                and pyo.value(model.arc[i, current, b]) > 0.5), None)
            sequences.append(tuple(seq))
        members = {(i, j) for i, seq in enumerate(sequences) for j in seq}
        chosen = {(i, j) for i, j in model.P if pyo.value(model.x[i, j]) > 0.5}
        note = "" if members == chosen else "sequences disagree with memberships"
        consumption = None
        if self.integer_consumption:
            consumption = {j: {i: tuple(round(pyo.value(model.c[i, j, k]))
                                        if (i, j, k) in model.U else 0
                                        for k in range(p.n_types))
                               for i in range(p.n_uavs) if (i, j) in members}
                           for j in range(p.n_targets) if any((i, j) in members
                                                              for i in range(p.n_uavs))}
        plan = Allocation.from_sequences(p, sequences, consumption)
        times = {j: float(pyo.value(model.t[j])) for j in plan.coalitions}
        return plan, times, note

    def _refine(self, times: dict[int, float]) -> bool:
        """Add breakpoints at these arrival times; True if any was new."""
        added = False
        for j, t in times.items():
            if j not in self.breakpoints:
                continue
            pts = self.breakpoints[j]
            t = min(max(t, pts[0]), pts[-1])
            scale = 1e-9 * max(1.0, pts[-1])
            if min(abs(t - b) for b in pts) > scale:
                self.breakpoints[j] = sorted([*pts, t])
                added = True
        return added


# ---------------------------------------------------------------------- constraint blocks
# Each builder adds one named group of constraints to its block; the variables live on the
# model (``block.model()``). ``docs/milp.md`` lists every constraint by block.
BlockBuilder = Callable[["AllocationMILP", pyo.Block], None]


def routing_block(milp: AllocationMILP, block: pyo.Block) -> None:
    """Membership, service and each UAV's sequence as one path start -> ... -> end."""
    md, p, cand = block.model(), milp.problem, milp.cand
    n, m, into, out_of = p.n_uavs, p.n_targets, milp.into, milp.out_of
    block.member_served = pyo.Constraint(md.P, rule=lambda _, i, j: md.x[i, j] <= md.y[j])
    block.served_has_member = pyo.Constraint(
        md.J, rule=lambda _, j: sum(md.x[i, j] for i in range(n)) >= md.y[j])
    block.flow_in = pyo.Constraint(md.P, rule=lambda _, i, j: md.start[i, j] + sum(
        md.arc[i, a, j] for a in into[i, j]) == md.x[i, j])
    block.flow_out = pyo.Constraint(md.P, rule=lambda _, i, j: md.end[i, j] + sum(
        md.arc[i, j, b] for b in out_of[i, j]) == md.x[i, j])
    flying = [i for i in range(n) if cand[i].any()]
    block.one_start = pyo.Constraint(flying, rule=lambda _, i: sum(
        md.start[i, j] for j in range(m) if cand[i, j]) <= 1)


def timing_block(milp: AllocationMILP, block: pyo.Block) -> None:
    """Synchronised arrival as a time flow, q = x t exactly, range, no waiting cycles."""
    md, p, lo, hi = block.model(), milp.problem, milp.lo, milp.hi
    m, into, out_of = p.n_targets, milp.into, milp.out_of
    # flow[i, a, b] = t_a when i flies a -> b, else 0; a member's time q_ij = t_j leaves j
    # along its out-arc and arrives after the leg.
    block.flow_low = pyo.Constraint(md.A, rule=lambda _, i, a, b: md.flow[
        i, a, b] >= max(float(lo[a]), float(milp.earliest[i, a])) * md.arc[i, a, b])
    block.flow_high = pyo.Constraint(md.A, rule=lambda _, i, a, b: md.flow[
        i, a, b] <= hi[a] * md.arc[i, a, b])
    block.flow_end_high = pyo.Constraint(md.P, rule=lambda _, i, j: md.flow_end[
        i, j] <= hi[j] * md.end[i, j])
    block.time_out = pyo.Constraint(md.P, rule=lambda _, i, j: sum(
        md.flow[i, j, b] for b in out_of[i, j]) + md.flow_end[i, j] == md.q[i, j])
    service = p.service.astype(float)
    block.time_in = pyo.Constraint(md.P, rule=lambda _, i, j: md.q[i, j] >= float(
        milp.start_time[i, j]) * md.start[i, j] + sum(
        md.flow[i, a, j] + float(service[a] + milp.leg_time[i, a, j]) * md.arc[i, a, j]
        for a in into[i, j]))
    # Range (Eq. 8): t_j + service_j grows along a sequence, so V_i (t_last + service_last)
    # <= L_max_i is V_i (t_j + service_j) <= L_max_i at every target of the UAV.
    endurance = milp.endurance
    ranged = [(i, j) for i, j in milp.pairs if endurance[i] < hi[j] + service[j]]
    block.range_limit = pyo.Constraint(ranged, rule=lambda _, i, j: md.q[i, j] <= float(
        endurance[i] - service[j]) * md.x[i, j])
    # No waiting cycles across UAVs along short legs (a global order over targets, MTZ).
    short = set(milp.short_legs)
    block.before_if_arc = pyo.Constraint(
        [(i, a, b) for i, a, b in milp.arcs if (a, b) in short],
        rule=lambda _, i, a, b: md.before[a, b] >= md.arc[i, a, b])
    block.rank_order = pyo.Constraint(md.S, rule=lambda _, a, b: md.rank[b] >= (
        md.rank[a] + 1 - m * (1 - md.before[a, b])))
    block.before_one_way = pyo.Constraint(
        [(a, b) for a, b in milp.short_legs if a < b and (b, a) in short],
        rule=lambda _, a, b: md.before[a, b] + md.before[b, a] <= 1)
    # Waits (precedences) of (near) zero gap join the waiting graph's order when both
    # targets are served (their time rows are the rules').
    block.rank_wait = pyo.Constraint(
        [(a, b) for a, b, gap in p.waits if gap < _SHORT_LEG_TIME],
        rule=lambda _, a, b: md.rank[b] >= md.rank[a] + 1 - m * (2 - md.y[a] - md.y[b]))
    # q_ij = x_ij * t_j exactly (McCormick on a binary times a bounded variable).
    block.q_low_member = pyo.Constraint(md.P, rule=lambda _, i, j: md.q[i, j] >= (
        md.t[j] - hi[j] * (1 - md.x[i, j])))
    block.q_low = pyo.Constraint(md.P, rule=lambda _, i, j: md.q[i, j] >= lo[j] * md.x[i, j])
    block.q_high = pyo.Constraint(md.P, rule=lambda _, i, j: md.q[i, j] <= hi[j] * md.x[i, j])
    block.q_high_member = pyo.Constraint(md.P, rule=lambda _, i, j: md.q[i, j] <= (
        md.t[j] - lo[j] * (1 - md.x[i, j])))


def lateness_block(milp: AllocationMILP, block: pyo.Block) -> None:
    """Valid inequalities over entry levels: t_j >= the latest member's arrival as a staircase
    over the times members can enter j (from the start, or along an arc from a predecessor a
    at t_a >= lo_a); late[j, s] = 1 once t_j reaches level s; while t_j is below a level the
    members that entered by earlier moves alone must cover j; the reward falls level by
    level."""
    md, p, lo = block.model(), milp.problem, milp.lo
    n, kk, cand, levels = p.n_uavs, p.n_types, milp.cand, milp.levels
    entries, entered = milp.entries, milp.entered
    late_members = [(j, s, i) for j, s in md.L for i in range(n) if cand[i, j] and any(
        tau >= levels[j][s][1] for _, tau in entries[i, j])]
    block.late_if_member = pyo.Constraint(late_members, rule=lambda _, j, s, i: md.late[
        j, s] >= entered(md, i, j, True, levels[j][s][1]))
    block.arrive_latest_member = pyo.Constraint(list(levels), rule=lambda _, j: md.t[
        j] >= float(lo[j]) + sum(float(rise) * md.late[j, s]
                                 for s, (rise, _) in enumerate(levels[j])))
    block.cover_while_early = pyo.Constraint(
        [(j, s, k) for j, s in md.L for k in range(kk) if p.requirement[j, k] > 0],
        rule=lambda _, j, s, k: sum(
            int(min(p.resources[i, k], p.requirement[j, k]))
            * entered(md, i, j, False, levels[j][s][1])
            for i in range(n) if cand[i, j] and p.resources[i, k] > 0)
        + int(p.requirement[j, k]) * md.late[j, s] >= int(p.requirement[j, k]) * md.y[j])
    # Knapsack covers while early: below a level, at least r of the big holders entered.
    covers = milp.covers
    block.cover_count_early = pyo.Constraint(
        [(j, s, k, alpha) for j, s in md.L for (jj, k, alpha) in covers if jj == j],
        rule=lambda _, j, s, k, alpha: sum(
            entered(md, i, j, False, levels[j][s][1]) for i in covers[j, k, alpha][0])
        >= covers[j, k, alpha][1] * (md.y[j] - md.late[j, s]))
    # A member at least level s late puts t_j at or after that level's time e_s, so the
    # reward falls by exp(-beta e_{s-1}) - exp(-beta e_s) for each level reached.
    reward_at = milp.reward_at
    level_times = {j: [float(lo[j]), *(tau for _, tau in steps)]
                   for j, steps in levels.items() if steps}
    block.reward_by_lateness = pyo.Constraint(list(level_times), rule=lambda _, j: md.g[
        j] <= reward_at(j, 0.0) * md.y[j] - sum(
        (reward_at(j, level_times[j][s]) - reward_at(j, level_times[j][s + 1]))
        * md.late[j, s] for s in range(len(level_times[j]) - 1)))


def resources_block(milp: AllocationMILP, block: pyo.Block) -> None:
    """Coverage (Eq. 11) and capacity (Eq. 9); only members consume."""
    md, p, cand = block.model(), milp.problem, milp.cand
    n, m, kk = p.n_uavs, p.n_targets, p.n_types
    block.consume_if_member = pyo.Constraint(md.U, rule=lambda _, i, j, k: md.c[
        i, j, k] <= int(min(p.resources[i, k], p.requirement[j, k])) * md.x[i, j])
    cover = [(j, k) for j in range(m) for k in range(kk)
             if p.requirement[j, k] > 0 and cand[:, j].any()]
    block.coverage = pyo.Constraint(cover, rule=lambda _, j, k: sum(
        md.c[i, j, k] for i in range(n) if (i, j, k) in md.U) >= int(p.requirement[j, k])
        * md.y[j])
    capacity = sorted({(i, k) for i, _, k in milp.uses})
    block.capacity = pyo.Constraint(capacity, rule=lambda _, i, k: sum(
        md.c[i, j, k] for j in range(m) if (i, j, k) in md.U) <= int(p.resources[i, k]))


def cuts_block(milp: AllocationMILP, block: pyo.Block) -> None:
    """Valid inequalities on memberships, speeds and rewards, and symmetry breaking."""
    md, p, cand, hi = block.model(), milp.problem, milp.cand, milp.hi
    n, m = p.n_uavs, p.n_targets
    # Knapsack covers: when the candidates holding less than alpha of type k cannot cover
    # j on their own, at least r of those holding alpha or more are members.
    covers = milp.covers
    block.cover_count = pyo.Constraint(list(covers), rule=lambda _, j, k, alpha: sum(
        md.x[i, j] for i in covers[j, k, alpha][0]) >= covers[j, k, alpha][1] * md.y[j])
    fewest = milp.fewest
    block.enough_members = pyo.Constraint(
        [j for j in range(m) if fewest[j] > 1],
        rule=lambda _, j: sum(md.x[i, j] for i in range(n)) >= int(fewest[j]) * md.y[j])
    # The members' total speed is at least that of the fewest, slowest candidates.
    slowest = {j: float(np.sort(p.speed[cand[:, j]])[:fewest[j]].sum())
               for j in milp.breakpoints}
    block.speed_times_time = pyo.Constraint(list(slowest), rule=lambda _, j: sum(
        float(p.speed[i]) * md.q[i, j] for i in range(n) if cand[i, j]) >= slowest[j] * (
        md.t[j] - float(hi[j]) * (1 - md.y[j])))
    if milp.symmetry_breaking and m <= _MAX_SYMMETRY_TARGETS:
        twins = milp._interchangeable_pairs()
        block.symmetry = pyo.Constraint(twins, rule=lambda _, i, i2: sum(
            (1 << j) * md.x[i, j] for j in range(m)) >= sum(
            (1 << j) * md.x[i2, j] for j in range(m)))
    # A member of j comes from its start or from a predecessor a, reaching j no earlier
    # than lo_a plus its leg: j's reward is at most exp(-beta) of that.
    reward_at = milp.reward_at
    block.reward_by_predecessor = pyo.Constraint(md.P, rule=lambda _, i, j: md.g[
        j] <= reward_at(j, 0.0) * (md.y[j] - md.x[i, j]) + reward_at(
        j, float(milp.start_time[i, j])) * md.start[i, j] + sum(
        reward_at(j, float(tau)) * md.arc[i, a, j]
        for a, tau in milp.entries[i, j] if a is not None))


def reward_block(milp: AllocationMILP, block: pyo.Block) -> None:
    """Only a served target earns a reward (its chords are the block ``exp_pw``)."""
    md = block.model()
    block.reward_if_served = pyo.Constraint(md.J, rule=lambda _, j: md.g[j] <= md.y[j])


def rules_block(milp: AllocationMILP, block: pyo.Block) -> None:
    """The problem's rules, each its own exact form (``milp_rows``) in a sub-block
    ``rule<n>_<kind>`` (n: its place in ``problem.constraints``)."""
    for n, rule in enumerate(milp.problem.constraints):
        sub = pyo.Block()
        block.add_component(f"rule{n}_{rule.kind}", sub)
        rule.milp_rows(milp, sub)


def refuse_inexact(problem: AllocationProblem, solver: str) -> None:
    """Raise :class:`UnsupportedModel` (one line) when a rule of ``problem`` has no exact
    form (``milp_rows`` None): an exact solver cannot honour it."""
    for rule in problem.constraints:
        if rule.milp_rows is None:
            raise UnsupportedModel(
                f"allocator {solver!r} cannot honour the rule {type(rule).__name__} "
                f"({rule.kind}): it has no exact form (milp_rows); choose brute or a "
                "heuristic that honours it")


BLOCKS = ("routing", "timing", "lateness", "resources", "cuts", "reward", "rules")
_DEFAULT_BLOCKS: dict[str, BlockBuilder] = {
    "routing": routing_block, "timing": timing_block, "lateness": lateness_block,
    "resources": resources_block, "cuts": cuts_block, "reward": reward_block,
    "rules": rules_block}


def _check_milp_options(options: Mapping[str, Any]) -> None:
    if options.get("initial_segments", 1) < 1:
        raise OptionValueError(f"initial_segments must be >= 1, got "
                               f"{options['initial_segments']}")
    if not options.get("chord_tolerance", 0.0) >= 0:
        raise OptionValueError(f"chord_tolerance must be >= 0, got "
                               f"{options['chord_tolerance']}")


@register_allocator("milp", doc="the exact allocation MILP (Pyomo + HiGHS), with a certified "
                    "bound (small instances)", honours=ALL_FEATURES, fallback="negotiation",
                    validate=_check_milp_options, options={
    "initial_segments": "even pieces of each arrival-time reward's first piecewise-linear "
                        "bound",
    "chord_tolerance": "refine the reward chords until they overstate by at most this "
                       "fraction",
    "symmetry_breaking": "order interchangeable UAVs (off when your rules tell them apart)",
    "gap_tolerance": "stop once the relative gap to the bound is at most this",
    "max_iterations": "chord refinements at most (then feasible, with the gap in info)",
    "start": "a plan (e.g. another allocator's) as HiGHS's first incumbent"}, limits=(
    SizeLimit("sequencing arcs (UAVs x targets x targets)", cells, 20_000,
              "use --allocator negotiation"),))
def milp_allocator(problem: AllocationProblem, *, seed: int | None = None,
                   budget: Budget = UNLIMITED,
                   initial_segments: int = 2, chord_tolerance: float = CHORD_TOLERANCE,
                   symmetry_breaking: bool = True, gap_tolerance: float = GAP_TOLERANCE,
                   max_iterations: int = 30, start: Allocation | None = None) -> AllocatorResult:
    """Build and solve :class:`AllocationMILP`; ``budget`` covers build and solve.
    ``start``: a plan (e.g. another allocator's) as HiGHS's first incumbent; with symmetry
    breaking on, a plan that orders interchangeable UAVs the other way is not representable
    and is ignored."""
    milp = AllocationMILP(problem, initial_segments=initial_segments,
                          chord_tolerance=chord_tolerance, symmetry_breaking=symmetry_breaking,
                          budget=budget)
    result = milp.solve(budget, seed=seed, gap_tolerance=gap_tolerance,
                        max_iterations=max_iterations, start=start)
    return (_witnessed(milp, result, start) if result.termination is Termination.INFEASIBLE
            else result)


def _witnessed(milp: AllocationMILP, result: AllocatorResult,
               start: Allocation | None) -> AllocatorResult:
    """HiGHS's "infeasible" checked against a feasible plan (``start``, else that of milp's
    registered fallback allocator): arrival times of 1e9 s and more (valid magnitudes, a UAV
    at 1e-2 m/s) are beyond what its 1e-9 tolerances resolve, and it then calls a feasible
    model infeasible.
    With such a plan the result is that plan, status ``feasible``, termination ``error`` and
    every reward at its earliest time as the bound."""
    from . import allocate

    p = milp.problem
    witnesses = [] if start is None else [("start", start)]
    fallback = ALLOCATORS.get("milp").fallback
    # A model the fallback cannot honour gives no witness from it.
    if fallback is not None:
        with contextlib.suppress(UnsupportedModel):
            witnesses.append((fallback, allocate(p, fallback, seed=result.seed).allocation))
    for name, plan in witnesses:
        verdict = evaluate(p, plan)
        if verdict.feasible and verdict.utility is not None:
            bound = max(milp._trivial_bound(), verdict.utility)
            return AllocatorResult(
                plan, "milp", termination=Termination.ERROR,
                solution_status=SolutionStatus.FEASIBLE, bound=bound, seed=result.seed,
                timings=result.timings,
                info={**result.info, "utility": verdict.utility, "witness": name,
                      "gap": relative_gap(bound, verdict.utility)},
                message=(f"HiGHS called the model infeasible, but the {name} plan is feasible "
                         f"(numerical trouble: arrival times up to {float(np.max(milp.hi)):.3g}"
                         " s); that plan is returned, with every reward at its earliest time "
                         "as the bound"))
    return result


def _gap(upper: float, best: tuple[float, Allocation, float] | None) -> float:
    """The one relative gap (:func:`missionopt.results.relative_gap`), infinite without a
    plan or a finite bound."""
    gap = relative_gap(upper if math.isfinite(upper) else None,
                       None if best is None else best[0])
    return math.inf if gap is None else max(0.0, gap)


def _termination(highs: str, capped: bool) -> Termination:
    """Why a solve holding a plan with a gap left stopped: at the refinement cap, at a limit
    of HiGHS, or because refining the chords added no point (its own rule)."""
    if capped or highs != TerminationCondition.convergenceCriteriaSatisfied.name:
        return (Termination.INTERRUPTED if highs == TerminationCondition.interrupted.name
                else Termination.ITERATION_LIMIT)
    return Termination.OPTIMAL


def _bounded_error_points(beta: float, lo: float, hi: float, tolerance: float) -> list[float]:
    """Breakpoints from lo over [lo, hi] whose chords of exp(-beta t) overshoot by at most
    ``tolerance * exp(-beta lo)``: a chord of width h from a overshoots by at most
    (beta h)^2 / 8 exp(-beta a), so h = sqrt(8 tolerance exp(beta (a - lo))) / beta."""
    if beta <= 0 or tolerance <= 0 or hi <= lo:
        return []
    points = [lo]
    while points[-1] < hi:
        points.append(points[-1] + math.sqrt(8 * tolerance * math.exp(beta * (
            points[-1] - lo))) / beta)
    return [t for t in points if t < hi]


def _dedupe(points: list[float], hi: float) -> list[float]:
    kept = [points[0]]
    for t in points[1:]:
        if t - kept[-1] > 1e-9 * max(1.0, hi):
            kept.append(t)
    return kept


class WriteTimeLimit(Exception):
    """:meth:`AllocationMILP.write` stopped at its budget: nothing was written."""


# HiGHS's LP -> MPS conversion takes at most this fraction of the LP's writing (measured at
# 10 x 40 coalitions, a 43 MB LP: 3.6 s after the LP's 8.6 s).
_MPS_PER_LP = 0.5
# Writes between two looks at the budget (the first write looks too).
_WRITES_PER_CHECK = 2048


class _StoppingStream:
    """A text stream that raises :class:`WriteTimeLimit` once ``budget`` has expired."""

    def __init__(self, stream: Any, budget: Budget) -> None:
        self._stream, self._budget, self._writes = stream, budget, 0

    def write(self, text: str) -> int:
        self._writes += 1
        if self._writes % _WRITES_PER_CHECK == 1 and self._budget.expired():
            raise WriteTimeLimit("the time limit passed while writing the model")
        return self._stream.write(text)


def _is_zero(expr: Any) -> bool:
    """True for the constant 0, also as Pyomo holds it (a ``NumericConstant``)."""
    if isinstance(expr, int | float):
        return expr == 0
    return bool(expr.is_constant()) and pyo.value(expr) == 0


def _infeasible_reason(problem: AllocationProblem) -> str:
    short = problem.shortfall()
    if problem.serve_all and (short["short_types"] or short["unservable_targets"]):
        return f"no feasible plan: resources short {short}"
    if not problem.plain:
        return ("no feasible plan meets coverage, capacity, range, serve_all, the time "
                "windows and the rules")
    return "no feasible plan meets coverage, capacity, range and serve_all"
