"""The one evaluator: feasibility and utility of an allocation (Eqs. 6-13, synchronised arrival).

Every allocator's answer is certified here: every constraint is checked and the violations are
named; the objective's terms come from the scoring kernel the searches use
(:mod:`missionopt.allocation.scoring`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .problem import RANGE_TOLERANCE, Allocation, AllocationProblem
from .scoring import term_utility
from .timing import arrival_times, rule_violations

__all__ = ["Evaluation", "arrival_times", "evaluate"]


@dataclass(frozen=True)
class Evaluation:
    """The evaluator's verdict. ``utility`` is None unless the plan is feasible; ``objective``
    is Eq. 6 computed regardless of the violations (None when arrival times are undefined)."""

    feasible: bool
    utility: float | None
    objective: float | None
    arrival_times: dict[int, float]
    mission_time: float | None
    flown: np.ndarray
    terms: dict[int, float]
    violations: tuple[str, ...]

    def arrival_times_by_id(self, problem: AllocationProblem) -> dict[str, float]:
        return {problem.target_ids[j]: t for j, t in sorted(self.arrival_times.items())}


def evaluate(problem: AllocationProblem, allocation: Allocation) -> Evaluation:
    """Check every constraint and score the plan."""
    violations: list[str] = []
    uid, tid = problem.uav_ids, problem.target_ids
    n, m = problem.n_uavs, problem.n_targets

    sequences = tuple(tuple(seq) for seq in allocation.sequences)
    if len(sequences) != n:
        violations.append(f"plan lists {len(sequences)} task sequences for {n} UAVs")
        sequences = tuple(sequences[i] if i < len(sequences) else () for i in range(n))
    for i, seq in enumerate(sequences):
        bad = [j for j in seq if not 0 <= j < m]
        if bad:
            violations.append(f"{uid[i]}: sequence names unknown target index {bad[0]}")
        if len(set(seq)) != len(seq):
            violations.append(f"{uid[i]}: sequence visits a target twice")
    if violations:
        return _infeasible(problem, violations)

    members_of: dict[int, set[int]] = {}
    for i, seq in enumerate(sequences):
        for j in seq:
            members_of.setdefault(j, set()).add(i)
    for j, coalition in allocation.coalitions.items():
        if set(coalition) != members_of.get(j, set()):
            violations.append(f"{tid[j]}: coalition {sorted(uid[i] for i in coalition)} "
                              "disagrees with the task sequences")
    for j in members_of:
        if j not in allocation.coalitions:
            violations.append(f"{tid[j]}: in a task sequence but has no coalition")
    served = set(members_of)
    if set(allocation.unserved) & served:
        violations.append("a target is listed as unserved but is served")
    if problem.serve_all:
        for j in range(m):
            if j not in served:
                violations.append(f"{tid[j]}: not served, but serve_all requires every target")

    spent = np.zeros_like(problem.resources)
    for j, row in allocation.consumption.items():
        if j not in served:
            if any(any(c) for c in row.values()):
                violations.append(f"{tid[j]}: resources consumed at an unserved target")
            continue
        for i, amounts in row.items():
            vector = np.asarray(amounts, dtype=np.int64)
            if vector.shape != (problem.n_types,) or np.any(vector < 0):
                violations.append(f"{tid[j]}: {uid[i]} consumes an invalid vector {amounts}")
                continue
            if i not in members_of[j] and vector.any():
                violations.append(f"{tid[j]}: {uid[i]} consumes resources but is no member")
            spent[i] += vector
    for j in sorted(served):
        given = sum((np.asarray(c, dtype=np.int64)
                     for c in allocation.consumption.get(j, {}).values()),
                    np.zeros(problem.n_types, dtype=np.int64))
        if np.any(given < problem.requirement[j]):
            violations.append(f"{tid[j]}: requirement {problem.requirement[j].tolist()} not "
                              f"covered (consumed {np.asarray(given).tolist()}) (Eq. 11)")
    for i in range(n):
        if np.any(spent[i] > problem.resources[i]):
            violations.append(f"{uid[i]}: consumes {spent[i].tolist()} but carries "
                              f"{problem.resources[i].tolist()} (Eq. 9)")

    times = arrival_times(problem, sequences)
    flown = np.zeros(n)
    if times is None:
        violations.append("task sequences wait on each other in a cycle (deadlock)"
                          if not problem.waits else
                          "task sequences and precedences wait on each other in a cycle "
                          "(deadlock)")
        violations.extend(rule_violations(problem, sequences, {}))
        return _infeasible(problem, violations)
    for i, seq in enumerate(sequences):
        if seq:
            # Fixed-wing members fly on while they serve: the last service counts too.
            flown[i] = problem.speed[i] * (times[seq[-1]] + problem.service[seq[-1]])
            if flown[i] > problem.max_range[i] * (1 + RANGE_TOLERANCE):
                violations.append(f"{uid[i]}: flies {flown[i]:.1f} m, range is "
                                  f"{problem.max_range[i]:.1f} m (Eq. 8)")
    violations.extend(rule_violations(problem, sequences, times))
    terms = {j: term_utility(problem, j, times[j], members_of[j]) for j in sorted(served)}
    objective = float(sum(terms.values()))
    if not math.isfinite(objective):  # only reachable beyond the documented magnitudes
        violations.append(f"utility is not a finite number ({objective}): a term of Eq. 6 "
                          "overflows (see the magnitude limits of the scenario format)")
    feasible = not violations
    return Evaluation(
        feasible=feasible,
        utility=objective if feasible else None,
        objective=objective,
        arrival_times=dict(sorted(times.items())),
        mission_time=max(times.values(), default=0.0),
        flown=flown,
        terms=terms,
        violations=tuple(violations),
    )


def _infeasible(problem: AllocationProblem, violations: list[str]) -> Evaluation:
    return Evaluation(False, None, None, {}, None, np.zeros(problem.n_uavs), {},
                      tuple(violations))
