"""Solver faults: what a solver returns is checked where it returns into missionopt.

A result of the wrong type, an index out of range, a UAV listed where it does not fly, a
termination or solution status that is not the enum of :mod:`missionopt.results` (a plain
string is refused), or a bound that is not a finite number is the solver's fault, not the
mission's and not missionopt's: :class:`SolverFault` names the solver, the module that
defines it and what was wrong, in one line. An exception (or ``SystemExit``) escaping a
solver that is not built in is reported the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from .results import SolutionStatus, Termination


class SolverFault(Exception):
    """A solver broke its contract: ``kind`` ``name`` (defined in ``module``) did
    ``problem``. Exit status 1, like an internal error, but naming the solver."""

    def __init__(self, kind: str, name: str, module: str, problem: str) -> None:
        self.kind, self.name, self.module, self.problem = kind, name, module, problem
        super().__init__(f"{kind} {name!r} (module {module}) {problem}"[:500])


def module_of(solver: Any) -> str:
    """The module defining ``solver`` (a function, a factory or an instance)."""
    module = getattr(solver, "__module__", None)
    if not isinstance(module, str):
        module = getattr(type(solver), "__module__", None)
    return module if isinstance(module, str) else "?"


def is_builtin(solver: Any) -> bool:
    return module_of(solver).split(".")[0] == "missionopt"


@contextmanager
def solver_call(kind: str, name: str, solver: Any) -> Iterator[None]:
    """Run a solver: ``SystemExit`` from any solver, and any other exception from one that is
    not built in, become a :class:`SolverFault` naming it. missionopt's own exceptions raised
    inside a plugin (a refused option value, a size limit, no path) pass unchanged."""
    try:
        yield
    except SolverFault:
        raise
    except SystemExit as exc:
        raise SolverFault(kind, name, module_of(solver),
                          f"called sys.exit({exc.code!r}) while solving") from None
    except Exception as exc:
        if is_builtin(solver) or is_builtin(exc):
            raise
        text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        raise SolverFault(kind, name, module_of(solver), f"raised {text}") from None


def _index(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _real(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool)


def check_allocator_result(name: str, solver: Any, result: Any, n_uavs: int,
                           n_targets: int) -> Any:
    """``result`` if it is a well-formed :class:`AllocatorResult` for a problem of ``n_uavs``
    UAVs and ``n_targets`` targets; :class:`SolverFault` otherwise."""
    from .allocation.problem import Allocation, AllocatorResult

    def fault(problem: str) -> SolverFault:
        return SolverFault("allocator", name, module_of(solver), problem)

    if not isinstance(result, AllocatorResult):
        raise fault(f"returned {type(result).__name__}, not an AllocatorResult")
    plan = result.allocation
    if not isinstance(plan, Allocation):
        raise fault(f"returned an allocation of type {type(plan).__name__}, not an Allocation")
    _check_plan(plan, n_uavs, n_targets, fault)
    for what, value, kind in (("termination", result.termination, Termination),
                              ("solution status", result.solution_status, SolutionStatus)):
        if not isinstance(value, kind):
            raise fault(f"returned {what} {value!r}: must be a missionopt.results.{kind.__name__}"
                        f" ({', '.join(f'{kind.__name__}.{m.name}' for m in kind)})")
    bound = result.bound
    if bound is not None and not (_real(bound) and math.isfinite(bound)):
        raise fault(f"returned bound {bound!r}: must be a finite number or None")
    return result


def _check_plan(plan: Any, n: int, m: int, fault: Callable[[str], SolverFault]) -> None:
    sequences = plan.sequences
    if not isinstance(sequences, Sequence) or len(sequences) != n:
        size = len(sequences) if isinstance(sequences, Sequence) else type(sequences).__name__
        raise fault(f"returned {size} task sequences for {n} UAVs")
    flies: dict[int, set[int]] = {}
    for i, seq in enumerate(sequences):
        if not isinstance(seq, Sequence):
            raise fault(f"returned a task sequence of type {type(seq).__name__} for UAV {i}")
        for j in seq:
            if not _index(j) or not 0 <= j < m:
                raise fault(f"returned target index {j!r} in UAV {i}'s sequence "
                            f"(targets are 0..{m - 1})")
        if len(set(seq)) != len(seq):
            raise fault(f"returned a sequence visiting a target twice for UAV {i}")
        for j in seq:
            flies.setdefault(int(j), set()).add(i)
    if not isinstance(plan.coalitions, Mapping):
        raise fault("returned coalitions that are not a mapping of target to members")
    for j, members in plan.coalitions.items():
        if not _index(j) or not 0 <= j < m:
            raise fault(f"returned a coalition for target index {j!r} (targets are 0..{m - 1})")
        if not isinstance(members, Sequence) or not all(
                _index(i) and 0 <= i < n for i in members):
            raise fault(f"returned coalition {members!r} for target {j}: members must be UAV "
                        f"indices 0..{n - 1}")
        if set(members) != flies.get(int(j), set()) or len(set(members)) != len(members):
            raise fault(f"returned coalition {list(members)} for target {j}, but the sequences "
                        f"send {sorted(flies.get(int(j), set()))} there")
    for j in flies:
        if j not in plan.coalitions:
            raise fault(f"sends UAVs {sorted(flies[j])} to target {j} without a coalition")
    for j in plan.unserved:
        if not _index(j) or not 0 <= j < m:
            raise fault(f"returned unserved target index {j!r} (targets are 0..{m - 1})")
    if not isinstance(plan.consumption, Mapping):
        raise fault("returned a consumption that is not a mapping")
    for j, row in plan.consumption.items():
        if not _index(j) or not 0 <= j < m or not isinstance(row, Mapping) or not all(
                _index(i) and 0 <= i < n for i in row):
            raise fault(f"returned a consumption entry for target {j!r} out of range")


def check_estimates(name: str, solver: Any, answers: Any, count: int) -> list[Any]:
    """``answers`` if they are ``count`` leg estimates, each a length >= 0 (infinite: no
    path); :class:`SolverFault` otherwise."""
    from .paths.base import LegEstimate

    def fault(problem: str) -> SolverFault:
        return SolverFault("estimator", name, module_of(solver), problem)

    if not isinstance(answers, Sequence) or len(answers) != count:
        size = len(answers) if isinstance(answers, Sequence) else type(answers).__name__
        raise fault(f"answered {size} estimates for {count} legs")
    for answer in answers:
        if not isinstance(answer, LegEstimate):
            raise fault(f"answered a {type(answer).__name__}, not a LegEstimate")
        if not _real(answer.length) or math.isnan(answer.length) or answer.length < 0:
            raise fault(f"answered leg length {answer.length!r}: must be a number >= 0")
    return list(answers)


def check_leg_table(name: str, solver: Any, table: Any, n_uavs: int, n_targets: int) -> Any:
    """A table estimator's leg table: the right shapes, lengths >= 0 (infinite: no path)."""
    from .legs import LegTable

    def fault(problem: str) -> SolverFault:
        return SolverFault("estimator", name, module_of(solver), problem)

    if not isinstance(table, LegTable):
        raise fault(f"returned {type(table).__name__}, not a LegTable")
    for field, shape in (("start_leg", (n_uavs, n_targets)),
                         ("leg", (n_uavs, n_targets, n_targets))):
        values = np.asarray(getattr(table, field))
        if values.shape != shape:
            raise fault(f"returned {field} of shape {values.shape}, expected {shape}")
        if not np.issubdtype(values.dtype, np.number) or np.isnan(values).any() or (
                values < 0).any():
            raise fault(f"returned {field} with NaN or negative lengths")
    return table


def check_coalition_plan(name: str, solver: Any, plan: Any, target: int,
                         members: Sequence[int]) -> Any:
    """``plan`` if it is a :class:`CoalitionPlan` for ``target`` whose paths are for members
    only, each with a finite leg length >= 0 and an arrival heading; :class:`SolverFault`
    otherwise."""
    from .paths.base import CoalitionPlan

    def fault(problem: str) -> SolverFault:
        return SolverFault("planner", name, module_of(solver), problem)

    if not isinstance(plan, CoalitionPlan):
        raise fault(f"returned {type(plan).__name__}, not a CoalitionPlan")
    if plan.target != target:
        raise fault(f"returned a plan for target {plan.target!r} when asked for {target}")
    for i in plan.paths:
        if i not in members:
            raise fault(f"returned a path for UAV {i!r}, not a member of {list(members)}")
        length = plan.leg_lengths.get(i) if isinstance(plan.leg_lengths, Mapping) else None
        if not _real(length) or not math.isfinite(length) or length < 0:
            raise fault(f"returned leg length {length!r} for UAV {i}: must be a finite "
                        "number >= 0")
        heading = (plan.arrival_headings.get(i) if isinstance(plan.arrival_headings, Mapping)
                   else None)
        if not _real(heading) or not math.isfinite(heading):
            raise fault(f"returned arrival heading {heading!r} for UAV {i}")
    return plan


def table_legs(entry: Any, scenario: Any) -> Any:
    """The leg table of an estimator registered with a ``table`` function, checked."""
    with solver_call("estimator", entry.name, entry.table):
        table = entry.table(scenario)
    return check_leg_table(entry.name, entry.table, table, len(scenario.uavs),
                           len(scenario.targets))
