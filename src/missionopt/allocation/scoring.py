"""The scoring kernel: the objective J (Eq. 6) every search scores with.

J = sum over served targets j of w1 Value_j exp(-beta t_j) - w2 (sum of members' V_i) t_j /
length_unit, with synchronised arrival t_j = max over members of (t_prev + leg / V_i), t = 0 at
a UAV's start. :func:`~missionopt.allocation.evaluate.evaluate` certifies a plan (every
constraint, the violations) over the same kernel; the searches - negotiation, brute, lns and
its annealer, pso, welfare - call it instead of writing the objective again, so a search's
value and the certifier's agree to the bit. One arithmetic everywhere: a term is
``reward_j * exp(-beta t) - w2 * speed_sum * t / length_unit`` with ``math.exp``, terms are
summed in target order, range is ``V_i t <= L_max,i (1 + RANGE_TOLERANCE)``.

Like PyVRP's ``CostEvaluator``, a :class:`Scorer` is built once per problem and holds what the
hot loops need as plain Python lists (the lns moves and the annealer score tens of thousands of
plans); :func:`batch_terms` scores whole populations at once (pso, brute's bounds).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from itertools import chain

import numpy as np

from .problem import RANGE_TOLERANCE, AllocationProblem
from .timing import arrival_times, rule_violations

# math.exp over arrays: bit-identical to the scalar terms (numpy's exp may differ in the last
# bit).
_EXP = np.frompyfunc(math.exp, 1, 1)


def term_utility(problem: AllocationProblem, j: int, arrival_time: float,
                 members: Iterable[int]) -> float:
    """Target j's term of Eq. 6 when its coalition arrives together at ``arrival_time``:
    w1 * Value_j * exp(-beta t_j) - w2 * sum_members V_i t_j / length_unit."""
    return term_value(problem, j, arrival_time, float(sum(problem.speed[i] for i in members)))


def term_value(problem: AllocationProblem, j: int, arrival_time: float,
               speed_sum: float) -> float:
    """Target j's term when members of total speed ``speed_sum`` arrive at ``arrival_time``."""
    reward = problem.w1 * problem.value[j] * math.exp(-problem.beta * arrival_time)
    return float(reward - problem.w2 * speed_sum * arrival_time / problem.length_unit)


def batch_terms(problem: AllocationProblem, times: np.ndarray, speed_sum: np.ndarray
                ) -> np.ndarray:
    """:func:`term_value` of every target over a batch: ``times`` and ``speed_sum`` shaped
    (..., M), the last axis the targets (pso's swarms, brute's bounds)."""
    reward = problem.w1 * problem.value * _EXP(-problem.beta * times).astype(float)
    return reward - problem.w2 * speed_sum * times / problem.length_unit


class Scorer:
    """The objective of one problem, for searches (see the module docstring). ``compiled``:
    score plans of the paper's model with a compiled kernel (lns at swarm scale, where one
    plan of 300 targets takes milliseconds in Python); its sums may differ from the Python
    arithmetic in the last bits, so the searches that must stay bit-identical do not use it."""

    def __init__(self, problem: AllocationProblem, compiled: bool = False) -> None:
        self.problem = problem
        self.compiled = compiled and problem.plain
        speed = problem.speed.astype(float)
        self.beta = float(problem.beta)
        self.w2 = float(problem.w2)
        self.length_unit = float(problem.length_unit)
        self.reward = (problem.w1 * problem.value.astype(float)).tolist()
        self.speed = speed.tolist()
        self.start_time = (problem.start_leg / speed[:, None]).tolist()
        self.leg_time = (problem.leg / speed[:, None, None]).tolist()
        self.range_limit = (problem.max_range * (1 + RANGE_TOLERANCE)).tolist()
        if self.compiled:
            self._arrays = (problem.start_leg / speed[:, None], problem.leg / speed[:, None, None],
                            speed, np.asarray(self.reward), self.beta, self.w2,
                            self.length_unit, np.asarray(self.range_limit))
            from ._sequences import compiled_sequences  # numba loads only when asked for

            self._compiled_sequences = compiled_sequences

    def term(self, j: int, arrival_time: float, speed_sum: float) -> float:
        """Target j's term when members of total speed ``speed_sum`` arrive at
        ``arrival_time`` (the value :func:`term_utility` gives)."""
        return (self.reward[j] * math.exp(-self.beta * arrival_time)
                - self.w2 * speed_sum * arrival_time / self.length_unit)

    def sequences(self, seqs: Sequence[Sequence[int]]) -> float | None:
        """J of per-UAV task sequences; None when the members wait on each other in a cycle,
        a UAV flies beyond its range, or (beyond the paper's model) an arrival is late or a
        rule is broken. Coverage and resources are not checked here."""
        if not self.problem.plain:
            return self._ruled(seqs)
        if self.compiled:
            lengths = [len(seq) for seq in seqs]
            flat = np.fromiter(chain.from_iterable(seqs), dtype=np.int64, count=sum(lengths))
            offsets = np.zeros(len(seqs) + 1, dtype=np.int64)
            np.cumsum(lengths, out=offsets[1:])
            value = self._compiled_sequences(flat, offsets, len(self.reward), *self._arrays)
            return None if math.isnan(value) else float(value)
        members: dict[int, list[int]] = {}
        for i, seq in enumerate(seqs):
            for j in seq:
                members.setdefault(j, []).append(i)
        at = dict.fromkeys(members, 0)
        ready = []
        for seq in seqs:
            if seq:
                at[seq[0]] += 1
                if at[seq[0]] == len(members[seq[0]]):
                    ready.append(seq[0])
        n = len(seqs)
        avail, last, pos = [0.0] * n, [-1] * n, [0] * n
        terms = [0.0] * len(self.reward)
        done = 0
        start, leg, speed, limit = self.start_time, self.leg_time, self.speed, self.range_limit
        reward, beta, w2, unit, exp = self.reward, self.beta, self.w2, self.length_unit, math.exp
        while ready:
            j = ready.pop()
            group = members[j]
            t = max(avail[i] + (start[i][j] if last[i] < 0 else leg[i][last[i]][j])
                    for i in group)
            done += 1
            # self.term(j, t, ...), inlined: this loop is the searches' hot path.
            terms[j] = reward[j] * exp(-beta * t) - w2 * sum(speed[i] for i in group) * t / unit
            for i in group:
                avail[i], last[i] = t, j
                pos[i] += 1
                if pos[i] < len(seqs[i]):
                    nxt = seqs[i][pos[i]]
                    at[nxt] += 1
                    if at[nxt] == len(members[nxt]):
                        ready.append(nxt)
        if done < len(members):
            return None
        # Times grow along a sequence, so a UAV's range binds at its last target.
        for v, a, bound in zip(speed, avail, limit, strict=True):
            if v * a > bound:
                return None
        return sum(terms)

    def _ruled(self, seqs: Sequence[Sequence[int]]) -> float | None:
        """:meth:`sequences` on a model with windows, services or rules: the evaluator's
        recursion and checks, without coverage."""
        problem = self.problem
        frozen = tuple(tuple(s) for s in seqs)
        times = arrival_times(problem, frozen)
        if times is None or rule_violations(problem, frozen, times):
            return None
        members: dict[int, float] = {}
        for i, seq in enumerate(frozen):
            if seq:
                last = seq[-1]
                if self.speed[i] * (times[last] + float(problem.service[last])) \
                        > self.range_limit[i]:
                    return None
                for j in seq:
                    members[j] = members.get(j, 0.0) + self.speed[i]
        return sum(self.term(j, times[j], speed_sum) for j, speed_sum in sorted(members.items()))
