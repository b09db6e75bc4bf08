"""The synchronised recursion of arrival times and the checks of the model beyond the paper.

One definition, read by the evaluator and by the searches' scorer (``docs/model.md``).
"""

from __future__ import annotations

from .constraints import PlanView
from .problem import AllocationProblem

# Relative slack on latest arrival times: solvers' float arithmetic, not a model tolerance.
LATEST_TOLERANCE = 1e-9


def arrival_times(problem: AllocationProblem, sequences: tuple[tuple[int, ...], ...]
                  ) -> dict[int, float] | None:
    """Synchronised arrival times, or None when the waiting graph (sequence edges, and the
    rules' waits among served targets) has a cycle:

        t_j = max(earliest_j, max over members i of (t_prev + service_prev + leg / V_i),
                  max over waits a -> j of (t_a + gap))
    """
    predecessors: dict[int, list[tuple[int, int | None]]] = {}
    successors: dict[int, set[int]] = {}
    for i, seq in enumerate(sequences):
        previous: int | None = None
        for j in seq:
            predecessors.setdefault(j, []).append((i, previous))
            if previous is not None:
                successors.setdefault(previous, set()).add(j)
            previous = j
    waits_on: dict[int, list[tuple[int, float]]] = {}
    for before, after, gap in problem.waits:
        if before in predecessors and after in predecessors:
            waits_on.setdefault(after, []).append((before, gap))
            successors.setdefault(before, set()).add(after)
    waiting = {j: len({p for _, p in preds if p is not None}
                      | {a for a, _ in waits_on.get(j, ())})
               for j, preds in predecessors.items()}
    ready = sorted(j for j, n in waiting.items() if n == 0)
    times: dict[int, float] = {}
    earliest = problem.earliest
    while ready:
        j = ready.pop()
        t = max(problem.ready_time(i, p, 0.0 if p is None else times[p], j)
                for i, p in predecessors[j])
        if problem.timed:
            t = max(t, float(earliest[j]), *(times[a] + gap for a, gap in waits_on.get(j, ())))
        times[j] = t
        for nxt in sorted(successors.get(j, ())):
            waiting[nxt] -= 1
            if waiting[nxt] == 0:
                ready.append(nxt)
    return times if len(times) == len(predecessors) else None


def rule_violations(problem: AllocationProblem, sequences: tuple[tuple[int, ...], ...],
                    times: dict[int, float]) -> list[str]:
    """The violations of the model beyond the paper: latest arrival times and every rule."""
    if problem.plain:
        return []
    out = []
    tid = problem.target_ids
    for j, t in sorted(times.items()):
        latest = float(problem.latest[j])
        if t > latest + LATEST_TOLERANCE * max(1.0, latest):
            out.append(f"latest: {tid[j]} reached at {t:.1f} s > {latest:.1f} s")
    plan = PlanView.of(sequences, times)
    for rule in problem.constraints:
        out.extend(rule.violations(problem, plan))
    return out
