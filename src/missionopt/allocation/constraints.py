"""The model's rules: one object per ``[[constraints]]`` kind, and the protocol for your own.

A rule carries, in one place, what every layer needs of it:

- ``violations(problem, plan)``: the evaluator's check, one named line per violation;
- ``allows_member(problem, i, j)``, ``allows_coalition(problem, j, members)`` and
  ``allows_sequence(problem, i, seq)``: the filters constructive heuristics build with (a
  coalition or sequence passed to the last two is complete so far; both filters are monotone:
  what they refuse stays refused when members or targets are added);
- ``waits(problem)``: timing edges ``(before, after, gap)``, t_after >= t_before + gap, that the
  synchronised recursion adds to the waiting graph;
- ``required(problem)``: ``(i, j)`` pairs that every feasible plan contains;
- ``milp_rows(milp, block)``: its exact form, rows on the allocation MILP over the variables
  ``x[i, j]`` (membership), ``y[j]`` (served) and ``t[j]`` (arrival time), added as
  components of ``block`` (``milp.cand[i, j]``: i may serve j at all; the other ``x`` are
  fixed at 0; ``milp.lo``/``milp.hi``: valid bounds on t; ``milp.time_big_m``). A rule
  without it (``milp_rows = None``) makes the exact MILP solvers refuse the model.

Every rule only removes plans (or delays arrivals, which lowers every term of Eq. 6), so a
bound of the model without a rule is still a bound of the model with it.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from .problem import AllocationProblem

# Model features besides the rules' kinds: target attributes of the recursion.
WINDOW_FEATURES = ("earliest", "latest", "service")
# The feature a rule of a user's own class counts as, for allocators' capabilities.
CUSTOM = "custom"


class UnsupportedModel(ValueError):
    """A solver asked to solve a model with a feature it cannot honour: bad input."""


@dataclass(frozen=True)
class PlanView:
    """What a rule's check sees of a plan: per-UAV task sequences, per served target its
    members (by UAV index) and its arrival time (empty when the waiting graph has a cycle)."""

    sequences: tuple[tuple[int, ...], ...]
    members: Mapping[int, frozenset[int]]
    times: Mapping[int, float]

    @classmethod
    def of(cls, sequences: Sequence[Sequence[int]], times: Mapping[int, float] | None = None
           ) -> PlanView:
        members: dict[int, set[int]] = {}
        for i, seq in enumerate(sequences):
            for j in seq:
                members.setdefault(j, set()).add(i)
        return cls(tuple(tuple(s) for s in sequences),
                   {j: frozenset(m) for j, m in members.items()}, dict(times or {}))


class Constraint:
    """A rule of the model. Subclass it and override what applies; the defaults allow
    everything and add no waits. ``kind`` names it in violations and capabilities."""

    kind: ClassVar[str] = CUSTOM
    milp_rows: ClassVar[Callable[..., None] | None] = None

    def check_indices(self, problem: AllocationProblem) -> None:
        """Raise ValueError when the rule names a UAV or target the problem does not have."""

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Iterable[str]:
        return ()

    def allows_member(self, problem: AllocationProblem, i: int, j: int) -> bool:
        return True

    def allows_coalition(self, problem: AllocationProblem, j: int,
                         members: Collection[int]) -> bool:
        return True

    def allows_sequence(self, problem: AllocationProblem, i: int, seq: Sequence[int]) -> bool:
        return True

    def waits(self, problem: AllocationProblem) -> Iterable[tuple[int, int, float]]:
        return ()

    def required(self, problem: AllocationProblem) -> Iterable[tuple[int, int]]:
        return ()

    @property
    def builtin(self) -> bool:
        return type(self) in _BUILTIN_CLASSES

    @property
    def feature(self) -> str:
        """The capability an allocator needs to honour this rule."""
        return self.kind if self.builtin else CUSTOM


def _index(count: int, index: int | None, what: str, rule: str) -> None:
    if index is not None and not (isinstance(index, int) and 0 <= index < count):
        raise ValueError(f"{rule}: {what} index {index!r} out of range (0..{count - 1})")


@dataclass(frozen=True)
class Precedence(Constraint):
    """Target ``after`` is reached at least ``gap`` s after ``before``; serving ``after``
    requires serving ``before``."""

    before: int
    after: int
    gap: float = 0.0
    kind: ClassVar[str] = "precedence"

    def check_indices(self, problem: AllocationProblem) -> None:
        _index(problem.n_targets, self.before, "target", self.kind)
        _index(problem.n_targets, self.after, "target", self.kind)
        if self.before == self.after or not self.gap >= 0:
            raise ValueError(f"precedence: needs two targets and a gap >= 0, got "
                             f"{self.before} -> {self.after}, gap {self.gap}")

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Iterable[str]:
        tid = problem.target_ids
        if self.after in plan.members and self.before not in plan.members:
            yield f"precedence: {tid[self.after]} served without {tid[self.before]}"

    def waits(self, problem: AllocationProblem) -> Iterable[tuple[int, int, float]]:
        return ((self.before, self.after, float(self.gap)),)

    def milp_rows(self, milp: Any, block: Any) -> None:
        md = block.model()
        block.served = _row(md.y[self.after] <= md.y[self.before])
        block.after = _row(md.t[self.after] >= md.t[self.before] + self.gap
                           - milp.time_big_m(self.before, self.after, self.gap)
                           * (1 - md.y[self.after]))


@dataclass(frozen=True)
class Forbid(Constraint):
    """UAV ``uav`` never serves ``target``; with ``target`` None it serves nothing."""

    uav: int
    target: int | None = None
    kind: ClassVar[str] = "forbid"

    def check_indices(self, problem: AllocationProblem) -> None:
        _index(problem.n_uavs, self.uav, "UAV", self.kind)
        _index(problem.n_targets, self.target, "target", self.kind)

    def _forbids(self, i: int, j: int) -> bool:
        return i == self.uav and (self.target is None or j == self.target)

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Iterable[str]:
        for j in plan.sequences[self.uav] if self.uav < len(plan.sequences) else ():
            if self._forbids(self.uav, j):
                yield (f"forbid: {problem.uav_ids[self.uav]} serves {problem.target_ids[j]}"
                       + ("" if self.target is not None else " but may serve nothing"))

    def allows_member(self, problem: AllocationProblem, i: int, j: int) -> bool:
        return not self._forbids(i, j)

    def milp_rows(self, milp: Any, block: Any) -> None:
        md = block.model()
        cells = [(self.uav, j) for j in range(milp.problem.n_targets)
                 if self._forbids(self.uav, j) and milp.cand[self.uav, j]]
        block.rows = _rows([md.x[c] == 0 for c in cells])


@dataclass(frozen=True)
class Require(Constraint):
    """UAV ``uav`` is a member of ``target``'s coalition (so ``target`` is served)."""

    uav: int
    target: int
    kind: ClassVar[str] = "require"

    def check_indices(self, problem: AllocationProblem) -> None:
        _index(problem.n_uavs, self.uav, "UAV", self.kind)
        _index(problem.n_targets, self.target, "target", self.kind)

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Iterable[str]:
        if self.uav not in plan.members.get(self.target, ()):
            yield (f"require: {problem.uav_ids[self.uav]} is not a member of "
                   f"{problem.target_ids[self.target]}'s coalition")

    def allows_coalition(self, problem: AllocationProblem, j: int,
                         members: Collection[int]) -> bool:
        return j != self.target or self.uav in members

    def required(self, problem: AllocationProblem) -> Iterable[tuple[int, int]]:
        return ((self.uav, self.target),)

    def milp_rows(self, milp: Any, block: Any) -> None:
        # A pair the MILP leaves out (out of range or time) makes it infeasible (its
        # ``hopeless``): x is fixed at 0 there.
        md = block.model()
        block.rows = _rows([md.x[self.uav, self.target] == 1]
                           if milp.cand[self.uav, self.target] else [])


@dataclass(frozen=True)
class MaxCoalition(Constraint):
    """At most ``size`` members at ``target``; with ``target`` None, at every target."""

    size: int
    target: int | None = None
    kind: ClassVar[str] = "max_coalition"

    def check_indices(self, problem: AllocationProblem) -> None:
        _index(problem.n_targets, self.target, "target", self.kind)
        if not (isinstance(self.size, int) and self.size >= 1):
            raise ValueError(f"max_coalition: size must be an int >= 1, got {self.size!r}")

    def _applies(self, j: int) -> bool:
        return self.target is None or j == self.target

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Iterable[str]:
        for j, members in sorted(plan.members.items()):
            if self._applies(j) and len(members) > self.size:
                yield (f"max_coalition: {problem.target_ids[j]} has {len(members)} members "
                       f"> {self.size}")

    def allows_coalition(self, problem: AllocationProblem, j: int,
                         members: Collection[int]) -> bool:
        return not self._applies(j) or len(members) <= self.size

    def milp_rows(self, milp: Any, block: Any) -> None:
        md = block.model()
        block.rows = _rows([sum(md.x[i, j] for i in range(milp.problem.n_uavs)
                                if milp.cand[i, j]) <= self.size
                            for j in range(milp.problem.n_targets) if self._applies(j)])


@dataclass(frozen=True)
class MaxTargets(Constraint):
    """UAV ``uav`` serves at most ``count`` targets; with ``uav`` None, every UAV."""

    count: int
    uav: int | None = None
    kind: ClassVar[str] = "max_targets"

    def check_indices(self, problem: AllocationProblem) -> None:
        _index(problem.n_uavs, self.uav, "UAV", self.kind)
        if not (isinstance(self.count, int) and self.count >= 1):
            raise ValueError(f"max_targets: count must be an int >= 1, got {self.count!r}")

    def _applies(self, i: int) -> bool:
        return self.uav is None or i == self.uav

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Iterable[str]:
        for i, seq in enumerate(plan.sequences):
            if self._applies(i) and len(seq) > self.count:
                yield (f"max_targets: {problem.uav_ids[i]} serves {len(seq)} targets "
                       f"> {self.count}")

    def allows_sequence(self, problem: AllocationProblem, i: int, seq: Sequence[int]) -> bool:
        return not self._applies(i) or len(seq) <= self.count

    def milp_rows(self, milp: Any, block: Any) -> None:
        md = block.model()
        block.rows = _rows([sum(md.x[i, j] for j in range(milp.problem.n_targets)
                                if milp.cand[i, j]) <= self.count
                            for i in range(milp.problem.n_uavs) if self._applies(i)])


_BUILTIN_CLASSES: tuple[type[Constraint], ...] = (Precedence, Forbid, Require, MaxCoalition,
                                                  MaxTargets)
RULE_CLASSES: dict[str, type[Constraint]] = {c.kind: c for c in _BUILTIN_CLASSES}


def _row(expr: Any) -> Any:
    import pyomo.environ as pyo

    return pyo.Constraint(expr=expr)


def _rows(exprs: list[Any]) -> Any:
    import pyomo.environ as pyo

    exprs = [e for e in exprs if e is not True]
    return pyo.Constraint(range(len(exprs)), rule=lambda _, n: exprs[n])


def from_rules(rules: Iterable[Any], uav_ids: Sequence[str], target_ids: Sequence[str]
               ) -> tuple[Constraint, ...]:
    """The scenario's ``[[constraints]]`` records (:class:`missionopt.scenario.Rule`, by id)
    as rule objects (by index)."""
    ui = {u: n for n, u in enumerate(uav_ids)}
    ti = {t: n for n, t in enumerate(target_ids)}
    out: list[Constraint] = []
    for rule in rules:
        uav = None if rule.uav is None else ui[rule.uav]
        target = None if rule.target is None else ti[rule.target]
        if rule.kind == "precedence":
            out.append(Precedence(ti[rule.before], ti[rule.after], float(rule.gap)))
        elif rule.kind == "forbid":
            assert uav is not None
            out.append(Forbid(uav, target))
        elif rule.kind == "require":
            assert uav is not None and target is not None
            out.append(Require(uav, target))
        elif rule.kind == "max_coalition":
            out.append(MaxCoalition(int(rule.size), target))
        else:
            out.append(MaxTargets(int(rule.count), uav))
    return tuple(out)


def model_features(problem: AllocationProblem) -> dict[str, str]:
    """The features of ``problem`` beyond the paper's model: capability -> what it is (for
    messages). Empty for the paper's model."""
    out: dict[str, str] = {}
    if (problem.earliest > 0).any():
        out["earliest"] = "earliest arrival times"
    if (problem.latest < float("inf")).any():
        out["latest"] = "latest arrival times"
    if (problem.service > 0).any():
        out["service"] = "service times"
    for rule in problem.constraints:
        out.setdefault(rule.feature, f"{rule.kind} constraints")
    return out


def refuse_unhonoured(problem: AllocationProblem, solver: str, honours: Collection[str]) -> None:
    """Raise :class:`UnsupportedModel` (one line) when ``problem`` has a feature the solver
    does not declare it honours."""
    missing = {k: v for k, v in model_features(problem).items() if k not in honours}
    if missing:
        can = ", ".join(sorted(honours)) or "none of them"
        raise UnsupportedModel(f"allocator {solver!r} cannot honour the model's "
                               f"{', '.join(missing.values())} (it honours: {can}); choose "
                               "an allocator that does (docs/allocators.md)")
