"""The paper's negotiation heuristic (Algorithms 1-2, Eqs. 14-19).

Algorithm 1's rounds (:func:`~missionopt.allocation.rounds.run_rounds`: rewards and ETAs,
Eqs. 14-15; pre-allocation and manager, Eqs. 16-17; applicants; the planner hook of line 12)
with :class:`NegotiationFormation` as lines 9 and 11:

* Line 9, Algorithm 2: among all coalitions of applicants, of every size, whose summed
  remaining resources cover the requirement, the manager takes the one of highest utility
  (Eq. 18), utility = the target's term of Eq. 6 with synchronised arrival at the latest
  member's ETA (:func:`~missionopt.allocation.scoring.term_utility`). A member must stay
  within its range (Eq. 8): it flies V_i t_j to reach the target at t_j.
* Line 11, Eq. 19: members consume greedily in descending order of reward, i.e. ascending ETA,
  ties by UAV index.

A target no coalition can cover is dropped for good: remaining resources only shrink and ETAs
only grow, so it cannot become coverable later. With ``serve_all = false`` a target whose best
coalition has negative utility is dropped the same way (with legs obeying the triangle
inequality its best utility can only fall later).

Coalition search (exact, see :func:`best_coalition`): for a fixed arrival time the utility falls
linearly in the members' summed speed, and the arrival time is the latest member's ETA. So the
applicants are taken in ascending ETA order, each in turn as the latest member, and a dynamic
programme over resource coverage (each type capped at the requirement) holds, for every coverage
state, the least summed speed of a subset of the earlier applicants reaching it (and, with
``max_coalition_size``, per coalition size). This is exact (equal to enumerating all subsets).
While prod_k (R_jk + 1) x applicants is at most ``MAX_TABLE_CELLS`` the states are a dense numpy
table, O(applicants x prod_k (R_jk + 1)) per round; beyond (large amounts such as [5000, 3000],
or tens of resource types) only the states some subset of the applicants reaches are kept, at
most 2^applicants however large the amounts, with the same ties; that search refuses, with a
message, beyond ``MAX_SPARSE_CELLS`` stored states.

Variants: :func:`~missionopt.allocation.rounds.run_rounds` takes any object with the
:class:`~missionopt.allocation.rounds.CoalitionFormation` method ``form``; wrapping
:func:`best_coalition` with a different consumption rule (or the reverse) is a few lines.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from ..budget import UNLIMITED, Budget
from ..legs import LegsOnDemand
from ..registry import ALL_FEATURES, Option, OptionValueError, RoundHook
from .problem import (
    RANGE_TOLERANCE,
    AllocationProblem,
    AllocatorResult,
    RoundFeedback,
    register_allocator,
)
from .rounds import FormedCoalition, TargetRules, run_rounds, target_rules
from .scoring import term_utility, term_value

# The programme keeps one table of (size buckets x coverage states) per applicant so that the
# chosen coalition can be read back: dense (numpy) up to this many cells (160 MB), else sparse.
MAX_TABLE_CELLS = 20_000_000
# The sparse table (a dictionary entry per reached state, ~0.3 kB) refuses beyond this.
MAX_SPARSE_CELLS = 1_000_000


@dataclass(frozen=True)
class CoalitionChoice:
    """The best coalition for one target: members in Eq. 19 order (ascending ETA, then index),
    their synchronised arrival time, the target's utility term and how many feasible coalitions
    there were to choose from."""

    members: tuple[int, ...]
    arrival_time: float
    utility: float
    candidates: int


def best_coalition(problem: AllocationProblem, target: int, eta: np.ndarray,
                   remaining: np.ndarray, applicants: Sequence[int], *,
                   max_size: int | None = None,
                   rules: TargetRules | None = None) -> CoalitionChoice | None:
    """The feasible coalition of highest utility for ``target`` among ``applicants``.

    ``eta[i]`` is UAV i's ETA to the target and ``remaining[i]`` its resources left. A coalition
    is feasible when its summed remaining resources cover the requirement, it has at most
    ``max_size`` members, and every member i keeps V_i t <= its range at the arrival time t.
    Returns None when no coalition is feasible. Ties in utility go to the coalition found first:
    the earliest latest member, then the dynamic programme's fixed order. ``candidates`` counts
    every feasible coalition (exactly, as a float sum while below 2**53).

    With ``rules`` (a model beyond the paper's; ``max_size`` is then ``rules.max_size``) the
    coalition holds every forced member, arrives by ``rules.latest``, keeps its members in
    range through the service and passes ``problem.allows_coalition``: the forced members
    join every subset (their resources and speeds counted first, their latest ETA a floor on
    the arrival), so the programme stays exact.
    """
    if problem.w2 < 0:
        raise ValueError(f"negotiation needs w2 >= 0, got {problem.w2}")
    need = np.asarray(problem.requirement[target], dtype=np.int64)
    forced: list[int] = []
    base_speed, base_arrival = 0.0, -math.inf
    if rules is not None:
        forced = list(rules.forced)
        if not set(forced) <= set(applicants):
            return None
        applicants = [i for i in applicants if i not in forced]
        max_size = rules.max_size
        if max_size is not None:
            max_size -= len(forced)
            if max_size < 0:
                return None
        if forced:
            need = need - np.minimum(need, remaining[forced].sum(axis=0))
            base_speed = float(sum(float(problem.speed[i]) for i in forced))
            base_arrival = max(float(eta[i]) for i in forced)
            if not need.any() or max_size == 0:
                return _forced_only(problem, target, eta, forced, base_arrival, need, rules)
    needed_types = np.flatnonzero(need > 0)
    caps = need[needed_types]
    buckets = 1 if max_size is None else max_size
    if buckets < 1:
        raise OptionValueError(f"max_coalition_size must be at least 1, got {max_size}")
    order = sorted(applicants, key=lambda i: (float(eta[i]), i))
    gains = {i: remaining[i, needed_types] for i in order}
    speeds = {i: float(problem.speed[i]) for i in order}
    n_states = math.prod(int(c) + 1 for c in caps)  # Python ints: no overflow
    table: _CoverageTable
    if n_states * buckets * len(applicants) <= MAX_TABLE_CELLS:
        table = _DenseTable(caps, gains, speeds, max_size)
    else:  # large amounts or many types: only the coverages subsets of applicants reach
        table = _SparseTable(caps, gains, speeds, max_size,
                             f"target {problem.target_ids[target]}")

    def in_range(i: int, arrival: float) -> bool:
        if rules is not None:
            return rules.in_range(problem, i, arrival)
        return problem.speed[i] * arrival <= problem.max_range[i] * (1 + RANGE_TOLERANCE)

    best: tuple[float, float, list[int]] | None = None
    candidates = 0.0
    for latest in order:
        arrival = float(eta[latest])
        if rules is not None:
            # Arrivals only grow along the order: once late or out of range, always.
            arrival = max(arrival, base_arrival)
            if arrival > rules.latest or not all(in_range(i, arrival) for i in forced):
                break
        if not in_range(latest, arrival):
            continue
        if any(not in_range(i, arrival) for i in table.items):
            # Members that can no longer reach this late a target leave the programme for good.
            table.restart([i for i in table.items if in_range(i, arrival)])
        count, cheapest = table.closing(latest)
        candidates += count
        if cheapest is not None:
            speed_sum, bucket, state = cheapest
            total_speed = speed_sum + speeds[latest]
            if forced:
                total_speed += base_speed
            utility = term_value(problem, target, arrival, total_speed)
            if best is None or utility > best[0]:
                best = (utility, arrival, [*table.members(bucket, state), latest, *forced])
        table.add(latest)
    if best is None:
        return None
    _, arrival, members = best
    if rules is not None and not problem.allows_coalition(target, members):
        # A rule of the user's own the programme cannot see: enumerate while that is cheap.
        return _enumerated(problem, target, eta, remaining, order, forced, rules, max_size)
    ordered = tuple(sorted(members, key=lambda i: (float(eta[i]), i)))
    return CoalitionChoice(ordered, arrival, term_utility(problem, target, arrival, ordered),
                           int(candidates))


# Applicants (besides the forced members) up to which a coalition refused by a rule of the
# user's own is replaced by enumerating every subset (2^12 = 4096 per round at most).
MAX_ENUMERATED = 12


def _enumerated(problem: AllocationProblem, target: int, eta: np.ndarray,
                remaining: np.ndarray, order: Sequence[int], forced: Sequence[int],
                rules: TargetRules, max_size: int | None) -> CoalitionChoice | None:
    """The best coalition passing every rule, by enumeration (None beyond
    ``MAX_ENUMERATED`` applicants); ties go to the first found."""
    if len(order) > MAX_ENUMERATED:
        return None
    need = np.asarray(problem.requirement[target], dtype=np.int64)
    best: tuple[float, float, tuple[int, ...]] | None = None
    candidates = 0
    for mask in range(1, 1 << len(order)):
        chosen = [i for b, i in enumerate(order) if mask >> b & 1]
        if max_size is not None and len(chosen) > max_size:
            continue
        members = [*chosen, *forced]
        if np.any(remaining[members].sum(axis=0) < need):
            continue
        arrival = max(float(eta[i]) for i in members)
        if (arrival > rules.latest or not all(rules.in_range(problem, i, arrival)
                                              for i in members)
                or not problem.allows_coalition(target, members)):
            continue
        candidates += 1
        utility = term_utility(problem, target, arrival, members)
        if best is None or utility > best[0]:
            best = (utility, arrival, tuple(members))
    if best is None:
        return None
    utility, arrival, members = best
    ordered = tuple(sorted(members, key=lambda i: (float(eta[i]), i)))
    return CoalitionChoice(ordered, arrival, term_utility(problem, target, arrival, ordered),
                           candidates)


def _forced_only(problem: AllocationProblem, target: int, eta: np.ndarray, forced: list[int],
                 arrival: float, need: np.ndarray, rules: TargetRules) -> CoalitionChoice | None:
    """The forced members alone, when they cover the requirement (any other member only adds
    speed and delay) or no one else may join."""
    if (need.any() or arrival > rules.latest
            or not all(rules.in_range(problem, i, arrival) for i in forced)
            or not problem.allows_coalition(target, forced)):
        return None
    ordered = tuple(sorted(forced, key=lambda i: (float(eta[i]), i)))
    return CoalitionChoice(ordered, arrival, term_utility(problem, target, arrival, ordered), 1)


class _CoverageTable(Protocol):
    """Algorithm 2's programme over coverage states (each needed type's summed resources,
    capped at the requirement): per coalition-size bucket and state, the least summed speed of
    a subset of ``items`` reaching it and how many subsets do. ``closing(latest)`` answers for
    the states that ``latest`` completes: (subsets counted, (least speed, bucket, state) or
    None); ``members`` reads that subset back."""

    items: list[int]

    def restart(self, items: list[int]) -> None: ...

    def add(self, i: int) -> None: ...

    def closing(self, latest: int) -> tuple[float, tuple[float, int, Any] | None]: ...

    def members(self, bucket: int, state: Any) -> list[int]: ...


class _DenseTable:
    """Every coverage state as a row-major index into numpy tables: O(prod_k (R_jk + 1)) per
    item, fast while that product is small."""

    def __init__(self, caps: np.ndarray, gains: Mapping[int, np.ndarray],
                 speeds: Mapping[int, float], max_size: int | None) -> None:
        self.max_size = max_size
        self.buckets = 1 if max_size is None else max_size
        self.n_states = int(np.prod(caps + 1))
        # Row-major strides; a target needing nothing has one state, already full.
        strides = np.cumprod(np.concatenate([[1], (caps + 1)[::-1]]))[:-1][::-1].astype(np.int64)
        coords = (np.arange(self.n_states)[:, None] // strides) % (caps + 1)
        self.full = self.n_states - 1
        self.transition = {i: np.minimum(coords + gain, caps) @ strides
                           for i, gain in gains.items()}
        self.speeds = speeds
        self.restart([])

    def _fresh(self) -> tuple[np.ndarray, np.ndarray]:
        speed_sum = np.full((self.buckets, self.n_states), np.inf)
        count = np.zeros((self.buckets, self.n_states))
        speed_sum[0, 0] = 0.0
        count[0, 0] = 1.0
        return speed_sum, count

    def restart(self, items: list[int]) -> None:
        self.items = []
        self.table = self._fresh()
        self.history = [self.table[0]]
        for i in items:
            self.add(i)

    def add(self, i: int) -> None:
        speed_sum, count = self.table
        new_speed, new_count = speed_sum.copy(), count.copy()
        moves = self.transition[i]
        speed = self.speeds[i]
        if self.max_size is None:
            np.minimum.at(new_speed[0], moves, speed_sum[0] + speed)
            np.add.at(new_count[0], moves, count[0])
        else:
            rows = np.arange(1, self.buckets)[:, None]
            np.minimum.at(new_speed, (rows, moves[None, :]), speed_sum[:-1] + speed)
            np.add.at(new_count, (rows, moves[None, :]), count[:-1])
        self.table = (new_speed, new_count)
        self.items.append(i)
        self.history.append(new_speed)

    def closing(self, latest: int) -> tuple[float, tuple[float, int, Any] | None]:
        speed_sum, count = self.table
        closing = self.transition[latest] == self.full
        reachable = speed_sum[:, closing]
        if not np.isfinite(reachable).any():
            return float(count[:, closing].sum()), None
        bucket, column = np.unravel_index(int(np.argmin(reachable)), reachable.shape)
        state = int(np.flatnonzero(closing)[column])
        return (float(count[:, closing].sum()),
                (float(reachable[bucket, column]), int(bucket), state))

    def members(self, bucket: int, state: Any) -> list[int]:
        """Walk back through the programme: history[k] is the table before items[k] joined,
        history[-1] the table after the last item."""
        chosen: list[int] = []
        history = self.history
        for k in range(len(self.items) - 1, -1, -1):
            value = history[k + 1][bucket, state]
            before = history[k]
            if before[bucket, state] == value:
                continue
            i = self.items[k]
            source_bucket = 0 if self.max_size is None else bucket - 1
            sources = np.flatnonzero((self.transition[i] == state)
                                     & (before[source_bucket] + self.speeds[i] == value))
            chosen.append(i)
            bucket, state = source_bucket, int(sources[0])
        return chosen


class _SparseTable:
    """Only the coverage states some subset of the items reaches (at most 2^items, however
    large the amounts or many the types), as tuples in dictionaries. The same programme and
    ties as :class:`_DenseTable` (lexicographic order of coverages is its row-major order);
    refuses, with a message, more than ``MAX_SPARSE_CELLS`` stored states."""

    def __init__(self, caps: np.ndarray, gains: Mapping[int, np.ndarray],
                 speeds: Mapping[int, float], max_size: int | None, what: str) -> None:
        self.max_size = max_size
        self.buckets = 1 if max_size is None else max_size
        self.caps = tuple(int(c) for c in caps)
        self.gains = {i: tuple(int(g) for g in gain) for i, gain in gains.items()}
        self.speeds = speeds
        self.what = what
        self.restart([])

    def restart(self, items: list[int]) -> None:
        self.items = []
        start: list[dict[tuple[int, ...], tuple[float, float]]] = [{} for _ in range(self.buckets)]
        start[0][(0,) * len(self.caps)] = (0.0, 1.0)
        self.table = start
        self.history = [start]
        self.cells = 1
        for i in items:
            self.add(i)

    def _move(self, state: tuple[int, ...], i: int) -> tuple[int, ...]:
        return tuple(min(s + g, c) for s, g, c in zip(state, self.gains[i], self.caps,
                                                      strict=True))

    def add(self, i: int) -> None:
        speed = self.speeds[i]
        new = [dict(row) for row in self.table]
        shift = 0 if self.max_size is None else 1
        for bucket in range(self.buckets - shift):
            target_row = new[bucket + shift]
            for state, (speed_sum, count) in self.table[bucket].items():
                moved = self._move(state, i)
                old_speed, old_count = target_row.get(moved, (math.inf, 0.0))
                target_row[moved] = (min(old_speed, speed_sum + speed), old_count + count)
        self.cells += sum(len(row) for row in new)
        if self.cells > MAX_SPARSE_CELLS:
            raise ValueError(f"{self.what}: the coalition search reaches more than "
                             f"{MAX_SPARSE_CELLS:,} coverage states (applicants x distinct "
                             "resource sums)")
        self.table = new
        self.items.append(i)
        self.history.append(new)

    def closing(self, latest: int) -> tuple[float, tuple[float, int, Any] | None]:
        count, cheapest = 0.0, None
        for bucket, row in enumerate(self.table):
            for state, (speed_sum, n) in row.items():
                if self._move(state, latest) != self.caps:
                    continue
                count += n
                key = (speed_sum, bucket, state)
                if math.isfinite(speed_sum) and (cheapest is None or key < cheapest):
                    cheapest = key
        return count, cheapest

    def members(self, bucket: int, state: Any) -> list[int]:
        chosen: list[int] = []
        for k in range(len(self.items) - 1, -1, -1):
            value = self.history[k + 1][bucket].get(state, (math.inf, 0.0))[0]
            if self.history[k][bucket].get(state, (math.inf, 0.0))[0] == value:
                continue
            i = self.items[k]
            source_bucket = 0 if self.max_size is None else bucket - 1
            sources = [s for s, (speed_sum, _) in self.history[k][source_bucket].items()
                       if self._move(s, i) == state and speed_sum + self.speeds[i] == value]
            chosen.append(i)
            bucket, state = source_bucket, min(sources)
        return chosen


def greedy_consumption(problem: AllocationProblem, target: int, members: Sequence[int],
                       remaining: np.ndarray) -> dict[int, tuple[int, ...]]:
    """Eq. 19: members in the given order each give what the target still lacks, up to what
    they hold."""
    lacking = np.asarray(problem.requirement[target], dtype=np.int64).copy()
    consumption: dict[int, tuple[int, ...]] = {}
    for i in members:
        given = np.minimum(remaining[i], lacking)
        lacking -= given
        consumption[i] = tuple(int(a) for a in given)
    return consumption


@dataclass(frozen=True)
class NegotiationFormation:
    """Algorithm 2 (:func:`best_coalition`) and Eq. 19 (:func:`greedy_consumption`) as a
    :class:`~missionopt.allocation.rounds.CoalitionFormation`; ``max_size`` caps the
    coalition size (None: no cap)."""

    max_size: int | None = None
    # Every coalition holding UAV k is worth at most w1 Value_j exp(-beta ETA_k) (w2 >= 0):
    # rounds with legs on demand may leave out applicants whose bound cannot beat the best.
    utility_bounded: ClassVar[bool] = True

    def form(self, problem: AllocationProblem, target: int, eta: np.ndarray,
             remaining: np.ndarray, applicants: Sequence[int]) -> FormedCoalition | None:
        if problem.plain:
            choice = best_coalition(problem, target, eta, remaining, applicants,
                                    max_size=self.max_size)
        else:
            choice = best_coalition(problem, target, eta, remaining, applicants,
                                    rules=target_rules(problem, target, self.max_size))
        if choice is None:
            return None
        return FormedCoalition(
            members=choice.members,
            consumption=greedy_consumption(problem, target, choice.members, remaining),
            utility=choice.utility, arrival_time=choice.arrival_time,
            candidates=choice.candidates)


def _check_negotiation_options(options: Mapping[str, Any]) -> None:
    size = options.get("max_coalition_size")
    if size is not None and size < 1:
        raise OptionValueError(f"max_coalition_size must be at least 1, got {size}")


@register_allocator("negotiation", doc="the paper's negotiation (Algorithms 1-2), planning "
                    "each round's coalition", fallback="negotiation",
                    hook=RoundHook(legs_on_demand=True), validate=_check_negotiation_options,
                    honours=ALL_FEATURES, options=(
    Option("max_coalition_size", int, None, "members per coalition at most (none: no cap)",
           nullable=True),))
def negotiation(problem: AllocationProblem, *, seed: int | None = None,
                budget: Budget = UNLIMITED, feedback: RoundFeedback | None = None,
                max_coalition_size: int | None = None, legs: LegsOnDemand | None = None,
                **options: Any) -> AllocatorResult:
    """Algorithm 1 with Algorithm 2 as the coalition formation (see the module docstring).

    ``feedback(target, coalition, previous)`` is called after each round with ``previous``
    mapping every member to its previous target (None for its start); it returns each
    member's planned length (m) of the leg into the target, which becomes part of its real
    L_before. Without it, member i's length after target j is V_i t_j (synchronised waiting).
    The heuristic is deterministic; ``seed`` is only recorded. ``budget`` stops it between
    rounds, leaving the rest unserved with status ``time_limit``. ``legs`` supplies
    the leg lengths on demand instead of the problem's table (``run_rounds``).
    """
    if options:
        raise OptionValueError(f"negotiation: unknown options {', '.join(sorted(options))}")
    return run_rounds(problem, NegotiationFormation(max_coalition_size), solver="negotiation",
                      seed=seed, budget=budget, feedback=feedback,
                      info={"max_coalition_size": max_coalition_size}, legs=legs)


def format_rounds(problem: AllocationProblem, rounds: Sequence[Mapping[str, Any]]) -> str:
    """A readable table of the negotiation rounds (for ``--trace``)."""
    if not rounds:
        return "no negotiation rounds"
    header = (f"{'round':>5}  {'target':<8} {'manager':<8} {'coalition':<24} {'arrival s':>10} "
              f"{'utility':>10} {'cands':>7}  consumption")
    lines = [header, "-" * len(header)]
    for r in rounds:
        spent = ", ".join(f"{u}:{c}" for u, c in r["consumption"].items())
        lines.append(f"{r['round']:>5}  {r['target']:<8} {r['manager']:<8} "
                     f"{' '.join(r['coalition']):<24} {r['arrival_time']:>10.2f} "
                     f"{r['utility']:>10.4f} {r['candidates']:>7}  {spent}")
        pre = ", ".join(f"{u}->{t} ({w:.3f})" for u, (t, w) in r["pre_allocations"].items())
        lines.append(f"{'':>7}pre-allocations: {pre}")
        if "planned_lengths" in r:
            planned = ", ".join(f"{u}:{length:.1f} m" for u, length in r["planned_lengths"].items())
            lines.append(f"{'':>7}planned legs: {planned}")
        if r.get("dropped"):
            lines.append(f"{'':>7}dropped before this round: {', '.join(r['dropped'])}")
    return "\n".join(lines)
