"""Allocation data: the problem (a table of leg lengths, no geometry), a plan, and solver results.

Indices are used inside the layer (UAV ``i`` in ``range(N)``, target ``j`` in ``range(M)``);
ids appear only at the edges (``to_ids``/``from_ids``) where files and users meet it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import KW_ONLY, dataclass, field, replace
from functools import cached_property
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from .. import registry
from ..budget import UNLIMITED, Budget
from ..legs import LegTable, straight_legs
from ..results import SolutionStatus, Termination
from .constraints import Constraint, from_rules

if TYPE_CHECKING:
    from ..scenario import Comms, Scenario


# The evaluator's relative range tolerance (evaluate.py accepts flown <= L_max * (1 + 1e-9)).
RANGE_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class AllocationProblem:
    """Everything an allocator sees: resources, speeds, ranges, values, weights, leg lengths.

    The objective (Eqs. 6-7 with synchronised arrival) is defined once, in :func:`evaluate`.
    """

    uav_ids: tuple[str, ...]
    target_ids: tuple[str, ...]
    resources: np.ndarray  # (N, K) integers carried
    requirement: np.ndarray  # (M, K) integers required
    value: np.ndarray  # (M,) initial values
    speed: np.ndarray  # (N,) m/s
    max_range: np.ndarray  # (N,) m
    start_leg: np.ndarray  # (N, M) m
    leg: np.ndarray  # (N, M, M) m
    beta: float = 0.05
    w1: float = 0.8
    w2: float = 0.2
    length_unit: float = 1000.0
    serve_all: bool = True
    name: str = "problem"
    estimator: str = "custom"
    # Where the UAVs are when they negotiate ((N, 2) m) and how they hear each other: read only
    # by decentralised allocators (negotiation-dist, cbba); None: not given.
    uav_positions: np.ndarray | None = None
    comms: Comms | None = None
    # The model beyond the paper (docs/model.md): per target the time window [earliest,
    # latest] (s) and the service time (s); None: no window, no service. ``constraints`` are
    # rule objects (missionopt.allocation.constraints).
    earliest: np.ndarray | None = None  # (M,)
    latest: np.ndarray | None = None  # (M,)
    service: np.ndarray | None = None  # (M,)
    constraints: tuple[Constraint, ...] = ()

    def __post_init__(self) -> None:
        n, m = len(self.uav_ids), len(self.target_ids)
        for name, fill in (("earliest", 0.0), ("latest", math.inf), ("service", 0.0)):
            given = getattr(self, name)
            array = np.full(m, fill) if given is None else np.asarray(given, dtype=float)
            object.__setattr__(self, name, array)
        shapes = {"resources": (n, None), "requirement": (m, None), "value": (m,),
                  "speed": (n,), "max_range": (n,), "start_leg": (n, m), "leg": (n, m, m),
                  "earliest": (m,), "latest": (m,), "service": (m,)}
        for name, shape in shapes.items():
            actual = getattr(self, name).shape
            if len(actual) != len(shape) or any(s is not None and s != a
                                                for s, a in zip(shape, actual, strict=True)):
                raise ValueError(f"AllocationProblem.{name} has shape {actual}, expected {shape}")
        if self.resources.shape[1] != self.requirement.shape[1]:
            raise ValueError("resources and requirement list different numbers of types")
        if (np.isnan(self.earliest).any() or np.isnan(self.latest).any()
                or (self.earliest < 0).any() or (self.earliest > self.latest).any()
                or not np.isfinite(self.service).all() or (self.service < 0).any()):
            raise ValueError("AllocationProblem: time windows need 0 <= earliest <= latest and "
                             "service times finite and >= 0")
        object.__setattr__(self, "constraints", tuple(self.constraints))
        for rule in self.constraints:
            if not isinstance(rule, Constraint):
                raise TypeError(f"AllocationProblem.constraints holds a "
                                f"{type(rule).__name__}, not a Constraint")
            rule.check_indices(self)

    @cached_property
    def waits(self) -> tuple[tuple[int, int, float], ...]:
        """Every rule's timing edges (before, after, gap): t_after >= t_before + gap."""
        return tuple(w for rule in self.constraints for w in rule.waits(self))

    @cached_property
    def required_pairs(self) -> frozenset[tuple[int, int]]:
        """Every rule's required ``(i, j)`` pairs: UAV i is a member of target j in every
        feasible plan."""
        return frozenset(pair for rule in self.constraints for pair in rule.required(self))

    @cached_property
    def timed(self) -> bool:
        """Arrival times depend on more than the legs: windows' earliest, services, waits."""
        return bool((self.earliest > 0).any() or (self.service > 0).any() or self.waits)

    @cached_property
    def plain(self) -> bool:
        """The paper's model: no windows, no services, no rules."""
        return not (self.timed or (self.latest < math.inf).any() or self.constraints)

    def derived(self, name: str, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """``compute()``'s table, computed once per problem and read-only: for what several
        solvers derive from the same (immutable) problem, e.g. its shortest chains."""
        store = self.__dict__.setdefault("_derived", {})
        if name not in store:
            table = np.asarray(compute())
            table.setflags(write=False)
            store[name] = table
        return store[name]

    def allows_member(self, i: int, j: int) -> bool:
        """No rule forbids UAV i at target j."""
        return all(rule.allows_member(self, i, j) for rule in self.constraints)

    def allows_coalition(self, j: int, members: Collection[int]) -> bool:
        """No rule refuses ``members`` as (part of) target j's coalition."""
        return all(rule.allows_coalition(self, j, members) for rule in self.constraints)

    def allows_sequence(self, i: int, seq: Sequence[int]) -> bool:
        """No rule refuses ``seq`` as (the start of) UAV i's task sequence."""
        return all(rule.allows_sequence(self, i, seq) for rule in self.constraints)

    @property
    def n_uavs(self) -> int:
        return len(self.uav_ids)

    @property
    def n_targets(self) -> int:
        return len(self.target_ids)

    @property
    def n_types(self) -> int:
        return int(self.requirement.shape[1])

    @classmethod
    def from_scenario(cls, scenario: Scenario,
                      legs: LegTable | Callable[[Scenario], LegTable] | None = None
                      ) -> AllocationProblem:
        """Build from a scenario and a leg table (or a function making one; default straight)."""
        if legs is None:
            legs = straight_legs(scenario)
        elif callable(legs):
            legs = legs(scenario)
        p = scenario.params
        return cls(
            uav_ids=tuple(u.id for u in scenario.uavs),
            target_ids=tuple(t.id for t in scenario.targets),
            resources=np.array([u.resources for u in scenario.uavs], dtype=np.int64),
            requirement=np.array([t.requirement for t in scenario.targets], dtype=np.int64),
            value=np.array([t.value for t in scenario.targets], dtype=float),
            speed=np.array([u.speed for u in scenario.uavs], dtype=float),
            max_range=np.array([u.max_range for u in scenario.uavs], dtype=float),
            start_leg=np.asarray(legs.start_leg, dtype=float),
            leg=np.asarray(legs.leg, dtype=float),
            beta=p.beta, w1=p.w1, w2=p.w2, length_unit=p.length_unit, serve_all=p.serve_all,
            name=scenario.name, estimator=legs.estimator,
            uav_positions=np.array([u.position for u in scenario.uavs], dtype=float),
            comms=scenario.comms,
            earliest=np.array([t.earliest for t in scenario.targets], dtype=float),
            latest=np.array([t.latest for t in scenario.targets], dtype=float),
            service=np.array([t.service for t in scenario.targets], dtype=float),
            constraints=from_rules(scenario.constraints, [u.id for u in scenario.uavs],
                                   [t.id for t in scenario.targets]),
        )

    def with_legs(self, start_leg: np.ndarray, leg: np.ndarray,
                  estimator: str | None = None) -> AllocationProblem:
        return replace(self, start_leg=np.asarray(start_leg, float), leg=np.asarray(leg, float),
                       estimator=estimator or self.estimator)

    def travel_time(self, i: int, previous: int | None, j: int) -> float:
        """Flight time of UAV i from its start (``previous=None``) or from target ``previous``."""
        length = self.start_leg[i, j] if previous is None else self.leg[i, previous, j]
        return float(length / self.speed[i])

    def ready_time(self, i: int, previous: int | None, arrived: float, j: int) -> float:
        """When UAV i can reach j at the earliest, leaving ``previous`` (arrived at
        ``arrived``) once its service there is done; ``previous=None``: from its start."""
        if previous is None:
            return self.travel_time(i, None, j)
        return arrived + float(self.service[previous]) + self.travel_time(i, previous, j)

    def shortfall(self) -> dict[str, Any]:
        """Why the mission cannot serve every target, if it cannot: per resource type the total
        short, the targets that need more than all UAVs hold together, and the targets that
        need more than the UAVs able to reach them within range hold (shortest chains of legs
        from each start)."""
        total = self.resources.sum(axis=0)
        short_types = {int(k): int(need - have) for k, (need, have)
                       in enumerate(zip(self.requirement.sum(axis=0), total, strict=True))
                       if need > have}
        too_big = [self.target_ids[j] for j in range(self.n_targets)
                   if np.any(self.requirement[j] > total)]
        within = within_range(self)
        out_of_range = [self.target_ids[j] for j in range(self.n_targets)
                        if self.target_ids[j] not in too_big and np.any(
                            self.requirement[j] > self.resources[within[:, j]].sum(axis=0))]
        return {"short_types": short_types, "unservable_targets": too_big,
                "out_of_range_targets": out_of_range}


def shortest_chain_lengths(problem: AllocationProblem) -> np.ndarray:
    """``d[i, j]``: the shortest length UAV i can fly from its start to target j through any
    chain of targets (Floyd-Warshall on its leg table). Any member of j has flown at least this
    much when it reaches j, whatever the plan, so ``d / V`` bounds t_j from below. Computed
    once per problem (read-only)."""
    return problem.derived("shortest_chain_lengths", lambda: _chain_lengths(problem))


def _chain_lengths(problem: AllocationProblem) -> np.ndarray:
    from ._chains import floyd_warshall

    dist = problem.leg.astype(float).copy()
    idx = np.arange(problem.n_targets)
    dist[:, idx, idx] = 0.0
    for table in dist:
        floyd_warshall(table)
    return np.min(problem.start_leg[:, :, None] + dist, axis=1)


def within_range(problem: AllocationProblem) -> np.ndarray:
    """``reach[i, j]``: UAV i can reach target j within its range by its shortest chain."""
    limit = problem.max_range[:, None] * (1 + RANGE_TOLERANCE)
    direct = problem.start_leg <= limit
    if direct.all():  # no chain is longer than the direct leg: nothing more to find
        return direct
    return shortest_chain_lengths(problem) <= limit


@dataclass(frozen=True)
class Allocation:
    """A plan: who serves which target, in what order, consuming what.

    ``coalitions[j]`` lists target j's members in the allocator's order (for the negotiation
    heuristic: descending reward, Eq. 19); ``sequences[i]`` is UAV i's task sequence;
    ``consumption[j][i]`` the resource vector member i spends on j; ``unserved`` the rest.
    """

    coalitions: Mapping[int, tuple[int, ...]]
    sequences: tuple[tuple[int, ...], ...]
    consumption: Mapping[int, Mapping[int, tuple[int, ...]]]
    unserved: tuple[int, ...] = ()

    @classmethod
    def empty(cls, problem: AllocationProblem) -> Allocation:
        return cls({}, tuple(() for _ in range(problem.n_uavs)), {},
                   tuple(range(problem.n_targets)))

    @classmethod
    def from_sequences(cls, problem: AllocationProblem, sequences: Sequence[Sequence[int]],
                       consumption: Mapping[int, Mapping[int, Sequence[int]]] | None = None
                       ) -> Allocation:
        """Coalitions read off the sequences (members by UAV index); consumption, if not
        given, is found by an exact per-resource transportation problem."""
        members: dict[int, list[int]] = {}
        for i, seq in enumerate(sequences):
            for j in seq:
                members.setdefault(int(j), []).append(i)
        coalitions = {j: tuple(m) for j, m in sorted(members.items())}
        if consumption is None:
            found = assign_consumption(problem, coalitions)
            consumption = found if found is not None else {}
        return cls(
            coalitions=coalitions,
            sequences=tuple(tuple(int(j) for j in seq) for seq in sequences),
            consumption={int(j): {int(i): tuple(int(a) for a in c) for i, c in row.items()}
                         for j, row in consumption.items()},
            unserved=tuple(j for j in range(problem.n_targets) if j not in coalitions),
        )

    def to_ids(self, problem: AllocationProblem) -> dict[str, Any]:
        """The JSON fields ``coalitions``, ``sequences``, ``unserved``, ``consumption``."""
        u, t = problem.uav_ids, problem.target_ids
        return {
            "coalitions": {t[j]: [u[i] for i in members]
                           for j, members in sorted(self.coalitions.items())},
            "sequences": {u[i]: [t[j] for j in seq] for i, seq in enumerate(self.sequences)},
            "unserved": [t[j] for j in sorted(self.unserved)],
            "consumption": {t[j]: {u[i]: list(c) for i, c in row.items()}
                            for j, row in sorted(self.consumption.items())},
        }

    @classmethod
    def from_ids(cls, problem: AllocationProblem, data: Mapping[str, Any]) -> Allocation:
        """Inverse of :meth:`to_ids` (coalitions and sequences; consumption optional)."""
        ui = {k: n for n, k in enumerate(problem.uav_ids)}
        ti = {k: n for n, k in enumerate(problem.target_ids)}
        seqs = data.get("sequences", {})
        sequences = tuple(tuple(ti[t] for t in seqs.get(uid, [])) for uid in problem.uav_ids)
        consumption = {ti[t]: {ui[u]: tuple(c) for u, c in row.items()}
                       for t, row in data.get("consumption", {}).items()}
        coalitions = {ti[t]: tuple(ui[u] for u in m)
                      for t, m in data.get("coalitions", {}).items()}
        return cls(coalitions=coalitions, sequences=sequences, consumption=consumption,
                   unserved=tuple(j for j in range(problem.n_targets) if j not in coalitions))


def assign_consumption(problem: AllocationProblem, coalitions: Mapping[int, Sequence[int]]
                       ) -> dict[int, dict[int, tuple[int, ...]]] | None:
    """A consumption meeting every served target's requirement from its members within each
    UAV's resources, or None if there is none. Per resource type this is a transportation
    problem (UAVs supply, targets demand, arcs member -> target), solved exactly by max flow."""
    import networkx as nx

    result: dict[int, dict[int, list[int]]] = {
        j: {i: [0] * problem.n_types for i in members} for j, members in coalitions.items()}
    for k in range(problem.n_types):
        graph = nx.DiGraph()
        demand = 0
        for j, members in coalitions.items():
            need = int(problem.requirement[j, k])
            if need == 0:
                continue
            demand += need
            graph.add_edge(("t", j), "sink", capacity=need)
            for i in members:
                graph.add_edge("source", ("u", i), capacity=int(problem.resources[i, k]))
                graph.add_edge(("u", i), ("t", j), capacity=need)
        if demand == 0:
            continue
        flow_value, flow = nx.maximum_flow(graph, "source", "sink")
        if flow_value < demand:
            return None
        for j, members in coalitions.items():
            for i in members:
                result[j][i][k] = int(flow.get(("u", i), {}).get(("t", j), 0))
    return {j: {i: tuple(c) for i, c in row.items()} for j, row in result.items()}


@dataclass(frozen=True)
class RoundPlan:
    """A round's planning result: each member's planned leg length into the target, and,
    optionally, its legs from the target re-estimated from its real arrival pose
    (``next_legs[i][k]``: metres from this target to target k for UAV i), or, with legs on
    demand, the members whose later legs the legs' source will estimate from their real
    arrival pose (``reposed``)."""

    leg_lengths: Mapping[int, float]
    next_legs: Mapping[int, np.ndarray] = field(default_factory=dict)
    reposed: tuple[int, ...] = ()


class RoundFeedback(Protocol):
    """Algorithm 1, line 12: after a round allocates ``target`` to ``coalition``, a path planner
    returns each member's planned length of the leg into the target (synchronised, so
    lengthened where needed), or a :class:`RoundPlan` that also re-estimates the members' next
    legs from their real arrival headings. The allocator uses these as the real L_before and
    the leg estimates of later rounds."""

    def __call__(self, target: int, coalition: tuple[int, ...],
                 previous: Mapping[int, int | None]) -> Mapping[int, float] | RoundPlan: ...


def checked_leg_lengths(problem: AllocationProblem, target: int, members: Sequence[int],
                    planned: object) -> dict[int, float]:
    """Each member's leg length from a feedback's ``leg_lengths`` (or plain mapping);
    ValueError naming the target and UAV when one is missing, not finite or negative."""
    lengths = {}
    for i in members:
        length = planned.get(i) if isinstance(planned, Mapping) else None
        if length is None or not math.isfinite(length) or length < 0:
            raise ValueError(f"feedback for {problem.target_ids[target]} gave no valid leg "
                             f"length for {problem.uav_ids[i]} (got {length!r})")
        lengths[i] = float(length)
    return lengths


@dataclass
class AllocatorResult:
    """What every allocator returns. Its utility comes from :func:`evaluate`, never from here.

    ``allocation`` is the incumbent (the plan returned); ``termination`` (why the solver
    stopped) and ``solution_status`` (what the plan is, as the solver claims it) are the enums
    of :mod:`missionopt.results`, given by keyword. ``bound`` is a certified upper bound on
    the utility where the solver has one; ``info`` holds what is specific to the solver.
    """

    allocation: Allocation
    solver: str
    _: KW_ONLY
    termination: Termination
    solution_status: SolutionStatus
    bound: float | None = None
    seed: int | None = None
    timings: dict[str, float] = field(default_factory=dict)
    rounds: list[dict[str, Any]] | None = None
    info: dict[str, Any] = field(default_factory=dict)
    message: str = ""


AllocatorFunction = Callable[..., AllocatorResult]


class Allocator(Protocol):
    """What an allocator is: a function of the problem returning an :class:`AllocatorResult`.
    ``budget`` (:class:`missionopt.budget.Budget`) says when to stop: ask its ``expired()``
    and return the best plan held, termination ``TIME_LIMIT``. ``feedback`` is the coalition
    planner's hook (:class:`RoundFeedback`), passed only to allocators registered with a
    ``hook`` (:class:`missionopt.registry.RoundHook`); the rest are the options of its
    schema."""

    def __call__(self, problem: AllocationProblem, *, seed: int | None = None,
                 budget: Budget = UNLIMITED, **options: Any) -> AllocatorResult: ...


def register_allocator(name: str, allocator: AllocatorFunction | None = None,
                       **capabilities: Any) -> Any:
    """Register ``fn(problem, *, seed=None, budget=UNLIMITED, **options)`` under ``name`` so
    that ``allocate(problem, name)``, ``plan`` and the CLI find it. It returns
    ``AllocatorResult(plan, name, termination=Termination.X, solution_status=SolutionStatus.Y)``
    (enums of :mod:`missionopt.results`; a plain string is refused as the solver's fault).

    As a decorator (``@register_allocator("name", hook=RoundHook())``) or a call
    (``register_allocator("name", fn, ...)``). Capabilities (all optional, see
    :class:`missionopt.registry.Registration`): ``hook`` (a
    :class:`missionopt.registry.RoundHook`: the function then takes ``feedback=``, and
    ``legs=`` with legs on demand), ``limits``, ``options`` (default: read off the function's
    keyword parameters), ``doc``, ``honours`` (the model features it honours; a model with
    others is refused), ``fallback`` (the allocator whose plan replaces one stopped by its
    time limit without a feasible plan; default none)."""
    return registry.registrar(registry.ALLOCATORS, name, allocator, capabilities)
