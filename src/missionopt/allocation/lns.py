"""Large-neighbourhood search (LNS): an anytime allocator that starts from the negotiation plan.

The search keeps one current plan (initially the negotiation heuristic's) and the best plan
found. Every candidate plan is scored by :func:`~missionopt.allocation.evaluate.evaluate` and
nothing else; a fast internal recomputation of the same objective only decides which candidates
are worth sending to the evaluator.

1. **Cheap moves** (local search, first improvement over the targets in random order): drop a
   member whose resources the rest of the coalition can replace; swap a member for another UAV,
   inserted at its best position in that UAV's sequence; move a target to another position of a
   member's sequence; exchange two targets' coalitions (each member flies to the other target
   where it flew to its own); trade one member of a target for one of a related target; with
   ``serve_all = false``, drop a target. (Adding a member alone never raises the objective:
   the coalition's arrival is a maximum over more members and it costs another speed term; it
   only pays as half of a swap.)
2. **Destroy**: ``destroy_min``..``destroy_max`` targets, chosen by relatedness (Shaw removal):
   the first is drawn with weight rising with its arrival rank (late targets first); each next
   one is drawn close to an already chosen one in the order of shortest leg between them (min
   over UAVs in the leg table) plus a penalty when they share no member, with a cubic bias
   towards the most related.
3. **Repair**, exact where the model is small enough (at most ``MAX_MILP_ARCS`` arc variables,
   e.g. 6 UAVs x 20 targets): one :class:`~missionopt.allocation.milp.AllocationMILP` of the
   whole problem is built once; for a repair, every kept target's membership is fixed, the
   destroyed targets may only take members among the neighbourhood's UAVs (at most
   ``neighbourhood_uavs``: their old members topped up with the closest other candidates; when
   the members alone fill it, a random part of them and one to half of it from the closest
   others; one more per ``_WIDEN_EVERY`` iterations without a new best), and the routes of
   every UAV outside the neighbourhood are fixed arc by arc (its memberships too, also at
   destroyed targets). HiGHS, started from the current plan (which
   lies in the neighbourhood) and cut off below it, then finds the best coalitions for the
   destroyed targets together with the neighbourhood UAVs' sequences and all arrival times
   within ``repair_time_limit`` (one chord MILP, not refined: the evaluator re-scores it).
   Beyond ``MAX_MILP_ARCS`` (where building the model alone would cost more than the budget)
   the repair is greedy instead: destroyed targets are re-inserted one at a time with the
   negotiation's exact coalition choice
   (:func:`~missionopt.allocation.negotiation.best_coalition`) over each UAV's best insertion
   position and spare resources; where the model exists, the greedy repair takes the
   iterations the MILP and the kicks do not (``milp_share``, ``kick_share``).
   A **kick** (``kick_share`` of the iterations) applies one random exchange or member trade
   of a destroyed target whatever it does to the utility: the cheap moves then climb from
   there (iterated local search), reaching plans two improving moves apart only through a
   worse one.
4. The repaired plan is improved by cheap moves on the touched targets and replaces the current
   plan if the evaluator scores it above the episode's best; after ``_DIVERSIFY_AFTER``
   iterations without that improving, also if it is at most ``accept_within`` below it
   (record-to-record travel). After ``restart_after`` such iterations a new episode starts from
   a randomised construction (every target inserted greedily, in random order, with each UAV
   sitting out each coalition choice with probability ``_FRESH_DROPOUT``): small instances
   have deep local optima several coalitions apart, which no neighbourhood of a few targets
   leaves. The best plan over all episodes is kept and returned.

Budget: the ``budget`` given (:class:`missionopt.budget.Budget`, including the negotiation
start); without a deadline, ``DEFAULT_BASE_SECONDS + DEFAULT_NEGOTIATION_FACTOR x`` the
negotiation's runtime;
``iterations`` caps the destroy-repair iterations. The stall criterion stops the search early
once it has gone ``max_stall`` iterations in a row without a new best plan *and* spent at least
``stall_share`` of its time so far since the last one (so a search that found its best at t
stops at about t / (1 - stall_share), and never before ``max_stall`` quiet iterations). With an
iteration budget below ``max_stall`` (and a time limit that is not reached) the result depends
only on the seed; when the wall budget or the stall criterion stops the search, or a MILP
repair hits ``repair_time_limit``, the result can vary with machine speed.

Beyond the paper's model (windows, services, rules) the search stays inside it: candidates are
scored by the :class:`~missionopt.allocation.scoring.Scorer` (the evaluator's recursion and
rules) and confirmed by the evaluator; the membership candidates honour the rules
(``allows_member``, required members); the greedy repair inserts targets after the targets
they wait on, times insertions with services, windows and waits, and chooses coalitions as the
negotiation does in the model (``best_coalition`` with the target's rules, ``allows_sequence``);
a MILP repair's plan is kept only if the evaluator accepts it.

``feedback`` (the pipeline's path-planning hook, Algorithm 1 line 12) goes to the negotiation
start, which is then planned round by round; the pipeline replans after the search only the
coalitions the search changed. The planning time is added to the default budget (not
multiplied by ``DEFAULT_NEGOTIATION_FACTOR``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from functools import partial
from itertools import pairwise
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..registry import ALL_FEATURES, Option, OptionValueError, RoundHook, options_from
from ..results import SolutionStatus, Termination
from ._anneal import ResourceCheck, anneal, exchange_targets, small_enough, trade_members
from ._exact import candidate_members
from .constraints import Precedence
from .evaluate import arrival_times, evaluate
from .negotiation import best_coalition, greedy_consumption, negotiation
from .problem import Allocation, AllocationProblem, AllocatorResult, register_allocator
from .rounds import target_rules
from .scoring import Scorer

DEFAULT_BASE_SECONDS = 10.0
DEFAULT_NEGOTIATION_FACTOR = 10.0
# Arc variables (sum over UAVs of candidate target pairs) up to which the MILP repair is used
# (6 UAVs x 20 targets has 2280). Beyond it Pyomo's per-solve overhead on the whole model
# (seconds) outweighs what one repair gains.
MAX_MILP_ARCS = 2500
# Beyond this many UAVs x targets x targets (20 x 60 has 72,000) candidates are scored by the
# compiled kernel (Scorer(compiled=True)): one plan of 150 targets costs 0.37 ms in Python,
# 0.024 ms compiled, and the moves score thousands per iteration.
COMPILED_CELLS = 20_000
# A MILP repair is not started with less budget left than this (seconds).
_MIN_MILP_BUDGET = 0.5
# Improvements below this (relative) are float noise, not progress.
_IMPROVEMENT = 1e-9
# After this many iterations in a row without a new best plan, every further such stretch
# lets one more UAV into the neighbourhood: small neighbourhoods solve fast, and when they
# stop paying the larger ones reach moves they cannot.
_WIDEN_EVERY = 100
# Worse plans (within accept_within of the best) are accepted only after this many
# iterations in a row without a new best: intensify first, then diversify.
_DIVERSIFY_AFTER = 20
# Improving moves per target whose consumption only a max flow can tell are tried up to this
# many, best first (the best may still lack resources: the scorer does not see them).
_MAX_FLOWS = 3
# A restart's construction leaves each UAV out of each coalition choice with this probability:
# diverse starts, each still built from good coalitions.
_FRESH_DROPOUT = 0.3
# Annealing restarts (small instances): start temperature per mean w1 * Value_j, and the
# factor it cools by over the run.
_ANNEAL_START = 0.3
_ANNEAL_COOLING = 1e-3
# The MILP repair's cutoff sits this far (relative) below the current plan's utility.
_CUTOFF_SLACK = 1e-7

Sequences = tuple[tuple[int, ...], ...]
Consumption = Mapping[int, Mapping[int, tuple[int, ...]]]
# handover's verdict for a coalition that cannot cover its target whatever the consumption.
_IMPOSSIBLE: Consumption = {}


@dataclass(frozen=True)
class _Plan:
    allocation: Allocation
    utility: float
    times: dict[int, float]

    @property
    def sequences(self) -> Sequences:
        return tuple(tuple(s) for s in self.allocation.sequences)


class _Search:
    """One LNS run: the fast scorer, the moves, destroy and repair."""

    def __init__(self, problem: AllocationProblem, rng: np.random.Generator, budget: Budget,
                 opts: LnsOptions, seed: int | None, use_milp: bool) -> None:
        p = problem
        self.problem, self.rng, self.budget = p, rng, budget
        self.destroy_min, self.destroy_max = opts.destroy_min, opts.destroy_max
        self.neighbourhood_uavs = opts.neighbourhood_uavs
        self.swap_candidates = opts.swap_candidates
        # Extra UAVs per neighbourhood, raised while the search stalls (see _WIDEN_EVERY).
        self.widen = 0
        self.repair_time_limit, self.milp_share = opts.repair_time_limit, opts.milp_share
        self.seed = seed
        self.kick_share, self.anneal_steps = opts.kick_share, opts.anneal_steps
        self.resource_check = ResourceCheck(p) if small_enough(p) else None
        # The operator of the latest repair ("milp", "kick" or "greedy").
        self.operator = ""
        self.scorer = Scorer(p, compiled=p.n_uavs * p.n_targets ** 2 > COMPILED_CELLS)
        # The kernel's objective (None on deadlock or range excess; resources not checked).
        self.score = self.scorer.sequences
        self.cand = candidate_members(p)
        if not p.plain:
            # The pruning may drop a member that gives nothing; a required member gives
            # nothing but must stay.
            for i in range(p.n_uavs):
                for j in range(p.n_targets):
                    self.cand[i, j] = self.cand[i, j] and p.allows_member(i, j)
            for i, j in p.required_pairs:
                self.cand[i, j] = p.allows_member(i, j)
        between = p.leg.min(axis=0) if p.n_uavs else np.zeros((p.n_targets,) * 2)
        self.closeness = between / max(float(between.max(initial=0.0)), 1e-12)
        self.evaluations = 0
        self.milp: _MilpRepair | None = None
        self.milp_error = ""
        if use_milp:
            self.milp = _MilpRepair(p, seed, budget)

    # ------------------------------------------------------------ scoring
    def late(self) -> bool:
        return self.budget.expired()

    def confirm(self, seqs: Sequences, consumption: Consumption | None) -> _Plan | None:
        """The evaluator's verdict on a candidate; without a consumption, one is found by
        max flow."""
        allocation = Allocation.from_sequences(self.problem, seqs, consumption)
        self.evaluations += 1
        verdict = evaluate(self.problem, allocation)
        if not verdict.feasible or verdict.utility is None:
            return None
        return _Plan(allocation, verdict.utility, dict(verdict.arrival_times))

    def better(self, candidate: float, incumbent: float) -> bool:
        return candidate > incumbent + _IMPROVEMENT * max(1.0, abs(incumbent))

    # ------------------------------------------------------------ cheap moves
    def improve(self, plan: _Plan, focus: Sequence[int]) -> _Plan:
        """First-improvement local search over ``focus`` until no move helps."""
        improved = True
        while improved and not self.late():
            improved = False
            order = list(focus)
            self.rng.shuffle(order)
            for j in order:
                if self.late():
                    break
                found = self.best_move(plan, int(j))
                if found is not None:
                    plan, improved = found, True
        return plan

    def best_move(self, plan: _Plan, j: int) -> _Plan | None:
        """The best improving cheap move on target j that the evaluator accepts.

        A move that changes j's coalition hands the leaving member's share to the remaining
        members' spare resources; only when that fails are the best such moves (up to
        ``_MAX_FLOWS``) tried with a max-flow consumption (a global rebalance)."""
        seqs = plan.sequences
        members = [i for i, seq in enumerate(seqs) if j in seq]
        if not members:
            return None
        spare = self.spare(plan)
        same = plan.allocation.consumption
        moves: list[tuple[float, Sequences, Consumption | None]] = []

        def consider(candidate: Sequences, value: float | None,
                     consumption: Callable[[], Consumption | None]) -> None:
            # The consumption is worked out only for improving moves.
            if value is not None and self.better(value, plan.utility):
                moves.append((value, candidate, consumption()))

        def replaced(base: Sequences, i: int, seq: tuple[int, ...]) -> Sequences:
            return (*base[:i], seq, *base[i + 1:])

        for i in members:
            without = tuple(t for t in seqs[i] if t != j)
            removed = replaced(seqs, i, without)
            if len(members) > 1:
                stay = [k for k in members if k != i]
                consider(removed, self.score(removed),
                         partial(self.handover, plan, spare, j, i, stay))
            here = seqs[i].index(j)
            for position in range(len(without) + 1):
                if position != here:
                    moved = replaced(seqs, i, (*without[:position], j, *without[position:]))
                    consider(moved, self.score(moved), lambda: same)
            for other in self.swap_partners(plan, j, members):
                best: tuple[float, Sequences] | None = None
                for position in range(len(seqs[other]) + 1):
                    seq = (*seqs[other][:position], j, *seqs[other][position:])
                    candidate = replaced(removed, other, seq)
                    value = self.score(candidate)
                    if value is not None and (best is None or value > best[0]):
                        best = (value, candidate)
                if best is not None:
                    joined = [other, *(k for k in members if k != i)]
                    consider(best[1], best[0],
                             partial(self.handover, plan, spare, j, i, joined))
        for other in self.exchange_partners(plan, j, members):
            exchanged, coalitions = self.exchanged(plan, j, other)
            consider(exchanged, self.score(exchanged),
                     partial(self.reassigned, plan, spare, coalitions))
        for giver, k, taker in self.trades(plan, j):
            traded, coalitions = self.traded(plan, j, giver, k, taker)
            consider(traded, self.score(traded),
                     partial(self.reassigned, plan, spare, coalitions))
        if not self.problem.serve_all:
            dropped = tuple(tuple(t for t in seq if t != j) for seq in seqs)
            consider(dropped, self.score(dropped),
                     lambda: {t: row for t, row in same.items() if t != j})
        moves.sort(key=lambda move: -move[0])
        flows = 0
        for _, candidate, consumption in moves:
            if consumption is _IMPOSSIBLE:
                continue
            if consumption is None:
                if flows == _MAX_FLOWS:
                    continue
                flows += 1
            found = self.confirm(candidate, consumption)
            if found is not None and self.better(found.utility, plan.utility):
                return found
        return None

    def spare(self, plan: _Plan, without: Collection[int] = ()) -> np.ndarray:
        """Each UAV's resources left after the plan's consumption at every target not in
        ``without``, (N, K)."""
        spare = self.problem.resources.astype(np.int64).copy()
        for j, row in plan.allocation.consumption.items():
            if j not in without:
                for i, amounts in row.items():
                    spare[i] -= np.asarray(amounts, dtype=np.int64)
        return spare

    def nearest_leg(self, seqs: Sequences, i: int, j: int) -> float:
        """UAV i's shortest leg into j: from its start or from a target of its sequence."""
        p = self.problem
        return min([float(p.start_leg[i, j]), *(float(p.leg[i, a, j]) for a in seqs[i])])

    def could_cover(self, j: int, coalition: Sequence[int]) -> bool:
        """Whether the coalition's whole holdings meet j's requirement (necessary for any
        consumption)."""
        p = self.problem
        held = np.minimum(p.resources[list(coalition)], p.requirement[j]).sum(axis=0)
        return bool(np.all(held >= p.requirement[j]))

    def handover(self, plan: _Plan, spare: np.ndarray, j: int, leaving: int,
                 staying: Sequence[int]) -> Consumption | None:
        """The plan's consumption with ``leaving``'s share of j taken over by ``staying``
        (in order, each up to its spare resources); None when only a global rebalance (max
        flow) could tell, ``_IMPOSSIBLE`` when the coalition cannot cover j at all."""
        row = plan.allocation.consumption.get(j, {})
        lacking = np.asarray(row.get(leaving, (0,) * self.problem.n_types), dtype=np.int64)
        new_row = {i: np.asarray(row.get(i, (0,) * self.problem.n_types), dtype=np.int64)
                   for i in staying}
        for i in staying:
            given = np.minimum(spare[i], lacking)
            new_row[i] = new_row[i] + given
            lacking = lacking - given
        if lacking.any():
            return None if self.could_cover(j, staying) else _IMPOSSIBLE
        consumption = dict(plan.allocation.consumption)
        consumption[j] = {i: tuple(int(a) for a in c) for i, c in new_row.items()}
        return consumption

    def reassigned(self, plan: _Plan, spare: np.ndarray,
                   coalitions: Mapping[int, Sequence[int]]) -> Consumption | None:
        """The plan's consumption after the given targets take the given coalitions, each
        giving greedily from the spare resources their old shares free; None or
        ``_IMPOSSIBLE`` as in :meth:`handover`."""
        p, old = self.problem, plan.allocation.consumption
        free = spare.copy()
        for j in coalitions:
            for i, amounts in old.get(j, {}).items():
                free[i] += np.asarray(amounts, dtype=np.int64)
        consumption = {j: row for j, row in old.items() if j not in coalitions}
        for j, coalition in coalitions.items():
            if not coalition:
                continue
            given = greedy_consumption(p, j, coalition, free)
            if (np.sum(list(given.values()), axis=0) < p.requirement[j]).any():
                possible = all(self.could_cover(t, c) for t, c in coalitions.items() if c)
                return None if possible else _IMPOSSIBLE
            for i, amounts in given.items():
                free[i] -= np.asarray(amounts, dtype=np.int64)
            consumption[j] = given
        return consumption

    def exchanged(self, plan: _Plan, a: int, b: int
                  ) -> tuple[Sequences, dict[int, tuple[int, ...]]]:
        """Targets a and b trade coalitions: every member flies to the other target where it
        flew to its own. Also the two new coalitions."""
        coalitions = plan.allocation.coalitions
        return (exchange_targets(plan.sequences, a, b),
                {a: coalitions.get(b, ()), b: coalitions.get(a, ())})

    def traded(self, plan: _Plan, j: int, giver: int, k: int, taker: int
               ) -> tuple[Sequences, dict[int, tuple[int, ...]]]:
        """Member ``giver`` of j and member ``taker`` of k trade places: each flies to the
        other's target where it flew to its own. Also the two new coalitions."""
        coalitions = plan.allocation.coalitions
        return (trade_members(plan.sequences, j, giver, k, taker),
                {j: tuple(taker if i == giver else i for i in coalitions[j]),
                 k: tuple(giver if i == taker else i for i in coalitions[k])})

    def trades(self, plan: _Plan, j: int) -> list[tuple[int, int, int]]:
        """(giver, k, taker) for every member trade of j with a partner target k."""
        coalitions = plan.allocation.coalitions
        members = coalitions.get(j, ())
        found = []
        partners = sorted((k for k in coalitions if k != j),
                          key=lambda k: (self.closeness[j, k], k))[:self.swap_candidates]
        for k in partners:
            for giver in members:
                if giver in coalitions[k] or not self.cand[giver, k]:
                    continue
                found.extend((giver, k, taker) for taker in coalitions[k]
                             if taker not in members and self.cand[taker, j])
        return found

    def exchange_partners(self, plan: _Plan, j: int, members: Sequence[int]) -> list[int]:
        """Targets whose coalition could take j's place and ``members`` theirs (every member
        a candidate of the other target), closest first."""
        coalitions = plan.allocation.coalitions
        partners = [b for b in range(self.problem.n_targets) if b != j
                    and all(self.cand[i, b] for i in members)
                    and all(self.cand[i, j] for i in coalitions.get(b, ()))
                    and (b in coalitions or not self.problem.serve_all)]
        return sorted(partners, key=lambda b: (self.closeness[j, b], b))[:self.swap_candidates]

    def swap_partners(self, plan: _Plan, j: int, members: Sequence[int]) -> list[int]:
        """Non-members that could serve j, closest first (by their nearest leg into j)."""
        seqs = plan.sequences
        others = [i for i in range(self.problem.n_uavs) if i not in members and self.cand[i, j]]
        return sorted(others, key=lambda i: (self.nearest_leg(seqs, i, j), i)
                      )[:self.swap_candidates]

    # ------------------------------------------------------------ destroy
    def destroy(self, plan: _Plan, count: int) -> list[int]:
        """Shaw removal: late targets seed, related targets follow (see module docstring)."""
        m = self.problem.n_targets
        latest = max(plan.times.values(), default=0.0) + 1.0
        arrival = np.array([plan.times.get(j, latest) for j in range(m)])
        rank = np.empty(m)
        rank[np.argsort(arrival, kind="stable")] = np.arange(1, m + 1)
        chosen = [int(self.rng.choice(m, p=rank / rank.sum()))]
        members = [set(plan.allocation.coalitions.get(j, ())) for j in range(m)]
        while len(chosen) < count:
            ref = chosen[int(self.rng.integers(len(chosen)))]
            rest = [b for b in range(m) if b not in chosen]
            related = sorted(rest, key=lambda b: (self.closeness[ref, b]
                                                  + (0.0 if members[ref] & members[b] else 0.5),
                                                  b))
            chosen.append(related[int(len(related) * self.rng.random() ** 3)])
        return sorted(chosen)

    def neighbourhood(self, plan: _Plan, destroyed: Sequence[int]) -> list[int]:
        """The destroyed targets' members and the closest other candidates; when the members
        alone fill it, a random part of them and one to half of it from the closest others."""
        p = self.problem
        members = sorted({i for j in destroyed for i in plan.allocation.coalitions.get(j, ())})
        limit = max(self.neighbourhood_uavs + self.widen, 1)
        seqs = plan.sequences
        nearest: dict[int, float] = {}
        for j in destroyed:
            for i in range(p.n_uavs):
                if self.cand[i, j] and i not in members:
                    near = self.nearest_leg(seqs, i, j)
                    nearest[i] = min(near, nearest.get(i, math.inf))
        outsiders = sorted(nearest, key=lambda i: (nearest[i], i))
        # Re-routing every member of a few coalitions is nearly the whole problem (and slow
        # to solve); a member left out keeps its route and memberships. Outsiders are what
        # lets a coalition change hands when its members alone fill the neighbourhood.
        if len(members) < limit:
            chosen = members + outsiders[:limit - len(members)]
        else:
            outside = 0
            if outsiders and limit > 1:
                outside = min(len(outsiders), int(self.rng.integers(1, limit // 2 + 1)))
            chosen = self.rng.choice(members, size=limit - outside, replace=False).tolist()
            chosen += outsiders[:outside]
        return sorted(int(i) for i in chosen)

    # ------------------------------------------------------------ repair
    def repair(self, plan: _Plan, destroyed: list[int]) -> tuple[_Plan | None, set[int]]:
        """Exact (MILP) repair with probability ``milp_share`` when the model exists, a kick
        (on one of the destroyed targets) with probability ``kick_share``, otherwise greedy
        re-insertion; also the targets the new plan may have changed."""
        draw = self.rng.random()
        if draw < self.kick_share:
            self.operator = "kick"
            return self.kick(plan, destroyed[int(self.rng.integers(len(destroyed)))])
        uavs = self.neighbourhood(plan, destroyed)
        repaired: _Plan | None = None
        budget = self.budget.capped(self.repair_time_limit)
        left = budget.remaining()
        if (self.milp is not None and draw < self.kick_share + self.milp_share
                and (left is None or left >= _MIN_MILP_BUDGET)):
            self.operator = "milp"
            seqs = self.milp.repair(plan.sequences, destroyed, uavs, budget, plan.utility,
                                    plan.allocation)
            repaired = None if seqs is None else self.confirm(seqs, None)
        else:
            self.operator = "greedy"
            repaired = self.greedy_repair(plan, destroyed)
        if repaired is None:
            return None, set()
        return repaired, {j for i in uavs for j in repaired.allocation.sequences[i]} | set(
            destroyed)

    def kick(self, plan: _Plan, j: int) -> tuple[_Plan | None, set[int]]:
        """A random exchange or member trade of target j with a related target, whatever it
        does to the utility: the cheap moves that follow climb from there (iterated local
        search), reaching plans two improving moves apart only through a worse one."""
        members = plan.allocation.coalitions.get(j, ())
        if not members:
            return None, set()
        spare = self.spare(plan)
        moves: list[tuple[int, int, int]] = [(-1, b, -1) for b in
                                             self.exchange_partners(plan, j, members)]
        moves.extend(self.trades(plan, j))
        if not moves:
            return None, set()
        giver, k, taker = moves[int(self.rng.integers(len(moves)))]
        if giver < 0:
            seqs, coalitions = self.exchanged(plan, j, k)
        else:
            seqs, coalitions = self.traded(plan, j, giver, k, taker)
        consumption = self.reassigned(plan, spare, coalitions)
        if consumption is _IMPOSSIBLE or self.score(seqs) is None:
            return None, set()
        kicked = self.confirm(seqs, consumption)
        touched = {j, k} | {t for seq in seqs for t in seq if j in seq or k in seq}
        return kicked, touched

    def greedy_repair(self, plan: _Plan, destroyed: list[int], dropout: float = 0.0
                      ) -> _Plan | None:
        """Re-insert the destroyed targets one at a time in random order, each with the best
        coalition over the UAVs' best insertion positions and spare resources; with
        ``dropout``, each UAV sits out a target's coalition choice with that probability
        (all take part again if the rest cannot form one)."""
        p = self.problem
        gone = set(destroyed)
        seqs = [[t for t in seq if t not in gone] for seq in plan.sequences]
        spare = self.spare(plan, gone)
        consumption = {j: row for j, row in plan.allocation.consumption.items() if j not in gone}
        order = self.rng.permutation(destroyed).tolist()
        if not p.plain:
            order = _waits_first(p, order)
        for j in order:
            frozen = tuple(tuple(s) for s in seqs)
            times = arrival_times(p, frozen)
            if times is None:
                return None
            rules = None if p.plain else target_rules(p, j)
            forced = () if rules is None else rules.forced
            if rules is not None and any(
                    isinstance(rule, Precedence) and rule.after == j and rule.before not in times
                    for rule in p.constraints):
                if p.serve_all or forced:
                    return None
                continue
            eta = np.full(p.n_uavs, np.inf)
            where: dict[int, int] = {}
            for i in range(p.n_uavs):
                if not self.cand[i, j] or (p.requirement[j].any() and not spare[i].any()
                                           and i not in forced):
                    continue
                eta[i], where[i] = self.insertion(frozen[i], i, j, times)
                if rules is not None and not p.allows_sequence(
                        i, (*frozen[i][:where[i]], j, *frozen[i][where[i]:])):
                    del where[i]
            need = p.requirement[j] > 0
            applicants = [i for i in where if not need.any() or (spare[i][need] > 0).any()
                          or i in forced]
            choice = None
            if dropout > 0:
                keep = self.rng.random(len(applicants)) >= dropout
                choice = best_coalition(p, j, eta, spare,
                                        [i for i, k in zip(applicants, keep, strict=True) if k],
                                        rules=rules)
            if choice is None:
                choice = best_coalition(p, j, eta, spare, applicants, rules=rules)
            if choice is None or (not p.serve_all and choice.utility < 0 and not forced):
                if p.serve_all or forced:
                    return None
                continue
            spent = greedy_consumption(p, j, choice.members, spare)
            consumption[j] = spent
            for i in choice.members:
                spare[i] -= np.asarray(spent[i], dtype=np.int64)
                seqs[i].insert(where[i], j)
        return self.confirm(tuple(tuple(s) for s in seqs), consumption)

    def fresh(self, best: _Plan) -> _Plan | None:
        """A new start: every target inserted greedily, in random order and with random UAVs
        sitting out each choice, into the empty plan; on small instances then annealed for
        ``anneal_steps`` moves (from ``best`` if the construction serves too little). None
        if nothing feasible comes of it."""
        p = self.problem
        empty = Allocation.from_sequences(p, [()] * p.n_uavs, {})
        built = self.greedy_repair(_Plan(empty, 0.0, {}), list(range(p.n_targets)),
                                   dropout=_FRESH_DROPOUT)
        if self.resource_check is None or not self.anneal_steps:
            return built
        # The temperature scales with the rewards at stake: worsening by a third of a mean
        # target's reward is accepted with probability 1/e at the start.
        hot = _ANNEAL_START * float(np.mean(p.w1 * p.value))
        if not hot > 0:  # no reward at stake: no temperature to anneal at
            return built
        found = anneal((built or best).sequences, self.score, self.resource_check, self.cand,
                       self.rng, self.anneal_steps, hot, hot * _ANNEAL_COOLING, self.late)
        return None if found is None else self.confirm(found[1], None)

    def insertion(self, seq: tuple[int, ...], i: int, j: int, times: dict[int, float]
                  ) -> tuple[float, int]:
        """UAV i's earliest arrival at j over insertion positions, and that position, with
        the delay it pushes onto i's next target as the tie-breaker's price."""
        best: tuple[float, float, int] | None = None
        p = self.problem
        floor, service = 0.0, 0.0
        if not p.plain:  # the window and the waits on targets already timed
            floor = max([float(p.earliest[j]), *(times[a] + gap for a, b, gap in p.waits
                                                 if b == j and a in times)])
            service = float(p.service[j])
        for position in range(len(seq) + 1):
            before = seq[position - 1] if position > 0 else None
            ready = 0.0 if before is None else times[before]
            if p.plain:
                eta = ready + (self.scorer.start_time[i][j] if before is None
                               else self.scorer.leg_time[i][before][j])
            else:
                eta = max(p.ready_time(i, before, ready, j), floor)
            delay = 0.0
            if position < len(seq):
                nxt = seq[position]
                delay = max(0.0, eta + service + self.scorer.leg_time[i][j][nxt] - times[nxt])
            key = (eta + delay, eta, position)
            if best is None or key < best:
                best = key
        assert best is not None
        return best[1], best[2]



def _waits_first(problem: AllocationProblem, order: list[int]) -> list[int]:
    """``order`` with every target after the targets of ``order`` it waits on (a stable
    topological order; the waits are acyclic on a valid model)."""
    waits_on: dict[int, set[int]] = {}
    for before, after, _ in problem.waits:
        waits_on.setdefault(after, set()).add(before)
    pending, out = list(order), []
    while pending:
        left = set(pending)
        ready = [j for j in pending if not (waits_on.get(j, set()) & left)] or pending[:1]
        out.append(ready[0])
        pending.remove(ready[0])
    return out


class _MilpRepair:
    """The exact repair: one MILP of the whole problem, parts of it fixed per repair."""

    def __init__(self, problem: AllocationProblem, seed: int | None, budget: Budget) -> None:
        """ValueError when ``budget`` (lns's) expires before the model is built and handed to
        HiGHS (1.8 s at 6 x 20)."""
        import pyomo.environ as pyo

        from .milp import AllocationMILP

        # Symmetry breaking orders identical UAVs, which a fixed plan need not respect.
        self.milp = AllocationMILP(problem, symmetry_breaking=False, budget=budget)
        if self.milp.interrupted is not None:  # lns then runs without exact repairs
            raise ValueError(f"lns's budget expired while the repair "
                             f"MILP was built ({self.milp.interrupted} and the rest not built)")
        self.model = self.milp.model
        self.problem, self.seed = problem, seed
        model = self.model
        self.base_fixed = {key for key in model.x if model.x[key].fixed}
        self.y_fixed = {j for j in model.y if model.y[j].fixed}
        # The cutoff is one constraint with a mutable right-hand side: adding and removing a
        # constraint per repair would make Pyomo re-sync the model each time. Without a
        # cutoff it sits at a floor every plan meets (no reward, every cost term at hi_j).
        self.floor = -sum(problem.w2 * float(problem.speed[i]) / problem.length_unit
                          * float(self.milp.hi[j]) for i, j in model.P) - 1.0
        model.lns_cutoff_value = pyo.Param(mutable=True, initialize=self.floor)
        model.lns_cutoff = pyo.Constraint(expr=model.utility >= model.lns_cutoff_value)
        # Into HiGHS once, here: a repair's own short budget would cut the first load off.
        if not self.milp.load(budget):
            raise ValueError("lns's budget expired while the repair "
                             "MILP was handed to HiGHS")

    def covers(self, seqs: Sequences) -> bool:
        """Every membership of the plan is a variable of the model (not pruned away)."""
        return all(self.milp.cand[i, j] for i, seq in enumerate(seqs) for j in seq)

    def repair(self, seqs: Sequences, destroyed: Sequence[int], uavs: Sequence[int],
               budget: Budget, cutoff: float = -math.inf, start: Allocation | None = None
               ) -> Sequences | None:
        """The best plan keeping everything but ``destroyed`` and the routes of ``uavs``
        (see the module docstring), worth at least ``cutoff``; None if HiGHS found none.
        ``start`` (the current plan, which lies in the neighbourhood) is HiGHS's first
        incumbent."""
        if not self.covers(seqs):
            return None
        model, p = self.model, self.problem
        gone, free = set(destroyed), set(uavs)
        member = {(i, j) for i, seq in enumerate(seqs) for j in seq}
        arcs = {(i, a, b) for i, seq in enumerate(seqs) for a, b in pairwise(seq)}
        firsts = {(i, seq[0]) for i, seq in enumerate(seqs) if seq}
        lasts = {(i, seq[-1]) for i, seq in enumerate(seqs) if seq}
        fixed: list[Any] = []

        def fix(var: Any, value: float) -> None:
            var.fix(value)
            fixed.append(var)

        for i in range(p.n_uavs):
            for j in range(p.n_targets):
                if (i, j) in self.base_fixed:
                    continue
                if j not in gone or i not in free:
                    fix(model.x[i, j], 1.0 if (i, j) in member else 0.0)
        # A free UAV keeps the order of its kept targets: the destroyed ones may only be
        # inserted into the gaps (before the first, between consecutive ones, after the last).
        kept = [tuple(j for j in seq if j not in gone) for seq in seqs]
        kept_next = {(i, a, b) for i, seq in enumerate(kept) for a, b in pairwise(seq)}
        kept_first = {(i, seq[0]) for i, seq in enumerate(kept) if seq}
        kept_last = {(i, seq[-1]) for i, seq in enumerate(kept) if seq}
        for i, j in model.P:
            if i not in free:
                fix(model.start[i, j], 1.0 if (i, j) in firsts else 0.0)
                fix(model.end[i, j], 1.0 if (i, j) in lasts else 0.0)
            elif j not in gone:
                if (i, j) not in kept_first:
                    fix(model.start[i, j], 0.0)
                if (i, j) not in kept_last:
                    fix(model.end[i, j], 0.0)
        for i, a, b in model.A:
            if i not in free:
                fix(model.arc[i, a, b], 1.0 if (i, a, b) in arcs else 0.0)
            elif a not in gone and b not in gone and (i, a, b) not in kept_next:
                fix(model.arc[i, a, b], 0.0)
        if not p.serve_all:
            served = {j for _, j in member}
            for j in range(p.n_targets):
                if j not in gone and j not in self.y_fixed:
                    fix(model.y[j], 1.0 if j in served else 0.0)
        # The current plan satisfies the chords (they over-estimate its reward), so asking for
        # at least its true utility keeps it feasible and prunes every worse branch.
        model.lns_cutoff_value.set_value(
            cutoff - _CUTOFF_SLACK * max(1.0, abs(cutoff)) if math.isfinite(cutoff)
            else self.floor)
        try:
            # One chord MILP per repair: the evaluator re-scores the plan anyway, and refining
            # the chords would rebuild their block (a full Pyomo re-sync) every time.
            result = self.milp.solve(budget, seed=self.seed, max_iterations=1,
                                     start=start)
        finally:
            for var in fixed:
                var.unfix()
        if (result.solution_status is SolutionStatus.NONE
                and result.termination is not Termination.TIME_LIMIT):
            return None
        return tuple(tuple(s) for s in result.allocation.sequences)


# Each LnsOptions field's documentation: its options schema.
OPTION_DOCS = {
    "iterations": "destroy-repair iterations at most (none: until the time budget or the "
                  "stall criterion)",
    "max_stall": "the stall criterion: stop once this many iterations in a row found no new "
                 "best plan and took at least stall_share of the time since the call (none: "
                 "never stop for a stall)",
    "stall_share": "the stall criterion's share of the time since the call (0: by iterations "
                   "alone)",
    "destroy_min": "targets destroyed per iteration, at least",
    "destroy_max": "targets destroyed per iteration, at most",
    "neighbourhood_uavs": "UAVs the MILP repair may re-route",
    "swap_candidates": "UAVs tried per member swap",
    "repair_time_limit": "seconds per MILP repair",
    "milp_repair": "force the exact repair on or off (none: on when the model has at most "
                   f"{MAX_MILP_ARCS} arc variables)",
    "milp_share": "the fraction of iterations repaired by the MILP when it is on (a MILP "
                  "repair costs 0.1-0.5 s, a greedy one or a kick milliseconds)",
    "kick_share": "the fraction of iterations that kick",
    "accept_within": f"after {_DIVERSIFY_AFTER} iterations without a new best in the episode, "
                     "a repaired plan at most this fraction of |episode best| below it "
                     "replaces the current one (record-to-record travel)",
    "restart_after": "iterations without a new episode best before a restart (none: never)",
    "anneal_steps": "annealing moves per restart on small instances (0: no annealing)",
    "default_budget": "search for the default budget even when the budget given has a "
                      "deadline (then only capping it), as milp-cg's heuristic start does",
}


@dataclass(frozen=True)
class LnsOptions:
    """lns's options, validated once (``LnsOptions(**kwargs)`` raises ``OptionValueError``
    naming the option); ``str()`` lists them. ``allocate(problem, "lns", **kwargs)`` takes
    the same names; :data:`OPTION_DOCS` documents each (the schema ``--option`` reads).
    """

    iterations: int | None = None
    max_stall: int | None = 20
    stall_share: float = 0.5
    destroy_min: int = 2
    destroy_max: int = 4
    neighbourhood_uavs: int = 4
    swap_candidates: int = 8
    repair_time_limit: float = 0.5
    milp_repair: bool | None = None
    milp_share: float = 0.1
    kick_share: float = 0.2
    accept_within: float = 0.05
    restart_after: int | None = 15
    anneal_steps: int = 40000
    default_budget: bool = False

    def __post_init__(self) -> None:
        if self.destroy_min < 1 or self.destroy_max < self.destroy_min:
            raise OptionValueError(f"lns needs 1 <= destroy_min <= destroy_max, got "
                             f"{self.destroy_min}, {self.destroy_max}")
        for name in ("iterations", "max_stall", "restart_after"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise OptionValueError(f"lns: {name} must be >= 0, got {value}")
        for name in ("anneal_steps", "neighbourhood_uavs", "swap_candidates"):
            if getattr(self, name) < 0:
                raise OptionValueError(f"lns: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("milp_share", "kick_share", "stall_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise OptionValueError(f"lns: {name} must be in [0, 1], got {getattr(self, name)}")
        if self.milp_share + self.kick_share > 1.0:
            raise OptionValueError(f"lns: milp_share + kick_share must be <= 1, got "
                             f"{self.milp_share} + {self.kick_share}")
        if not self.accept_within >= 0.0:
            raise OptionValueError(f"lns: accept_within must be >= 0, got {self.accept_within}")
        if not self.repair_time_limit > 0.0:
            raise OptionValueError(f"lns: repair_time_limit must be > 0, got "
                             f"{self.repair_time_limit}")

    @classmethod
    def from_kwargs(cls, options: Mapping[str, Any]) -> LnsOptions:
        """The options from keyword arguments; an unknown name is an error."""
        unknown = sorted(set(options) - {f.name for f in fields(cls)})
        if unknown:
            raise OptionValueError(f"lns: unknown options {', '.join(unknown)}")
        return cls(**options)

    def __str__(self) -> str:
        return "\n".join(f"{f.name} = {getattr(self, f.name)!r}" for f in fields(self))


def _check_lns_options(options: Mapping[str, Any]) -> None:
    """lns's option values checked without running (the registration's ``validate``)."""
    given = options.get("options")
    LnsOptions.from_kwargs({**(asdict(given) if isinstance(given, LnsOptions) else {}),
                            **{k: v for k, v in options.items() if k != "options"}})


@register_allocator("lns", doc="large-neighbourhood search from the negotiation plan: it "
                    "searches for the time limit, or without one for 10 s + 10x the "
                    "negotiation's runtime, and stops earlier once it stalls (max_stall "
                    "iterations and stall_share of its time without a better plan)",
                    fallback="negotiation", hook=RoundHook(every_round=False),
                    validate=_check_lns_options, honours=ALL_FEATURES, options=(
    *options_from(LnsOptions, "allocator", OPTION_DOCS),
    Option("options", object, None, "an LnsOptions (its fields given as options override it)",
           nullable=True),
    Option("start", object, None, "a feasible plan to start from instead of negotiation's",
           nullable=True)))
def lns(problem: AllocationProblem, *, seed: int | None = None, budget: Budget = UNLIMITED,
        feedback: Any = None, options: LnsOptions | None = None,
        start: Allocation | None = None, **kwargs: Any) -> AllocatorResult:
    """Large-neighbourhood search from the negotiation plan (see the module docstring).

    ``options`` (:class:`LnsOptions`), or its fields as keyword arguments (which override
    ``options``' values). ``start``: a plan to search from instead (negotiation's when it is
    not feasible). ``info["trajectory"]`` lists (seconds since the call, best utility)
    at the start and at each improvement; ``info["operators"]`` has each repair operator's
    calls, seconds (repair and the cheap moves after it) and new best plans;
    ``info["restarts"]`` counts episodes after the first; ``info["stopped"]`` says what ended
    the search (``iterations``, ``stall``, ``time``).
    """
    opts = LnsOptions.from_kwargs({**(asdict(options) if options else {}), **kwargs})
    started, given = time.perf_counter(), budget.remaining()
    if start is not None and evaluate(problem, start).feasible:
        begun = AllocatorResult(start, "lns", termination=Termination.OPTIMAL,
                                solution_status=SolutionStatus.FEASIBLE)
        negotiation_time = planning_time = 0.0
    else:
        begun, negotiation_time, planning_time = _negotiation_start(problem, feedback)
    seconds = _seconds(opts, given, negotiation_time, planning_time)
    searching = (budget if seconds is None
                 else budget.capped(seconds - (time.perf_counter() - started)))
    rng = np.random.default_rng(seed)
    arcs = sum(int(c) * (int(c) - 1) for c in candidate_members(problem).sum(axis=1))
    use_milp = arcs <= MAX_MILP_ARCS if opts.milp_repair is None else opts.milp_repair
    n, m = problem.n_uavs, problem.n_targets

    verdict = evaluate(problem, begun.allocation)
    info: dict[str, Any] = {"start_utility": verdict.utility,
                            "start_termination": begun.termination,
                            "start_solution_status": begun.solution_status,
                            "negotiation_seconds": negotiation_time,
                            "planning_seconds": planning_time,
                            "budget": given if seconds is None else seconds,
                            "milp_repair": use_milp, "iterations": 0, "improvements": 0,
                            "restarts": 0}
    timings = {"negotiation": negotiation_time}
    current: _Plan | None = None
    if verdict.feasible and verdict.utility is not None:
        current = _Plan(begun.allocation, verdict.utility, dict(verdict.arrival_times))
    trajectory: list[tuple[float, float]] = []
    if current is not None:
        trajectory.append((negotiation_time, current.utility))

    search: _Search | None = None
    if n and m:
        tick = time.perf_counter()
        try:
            search = _Search(problem, rng, searching, opts, seed, use_milp)
        except ValueError as exc:  # the exact model refuses (negative weights) or ran out of time
            info["milp_error"] = str(exc)
            search = _Search(problem, rng, searching, opts, seed, False)
        timings["setup"] = time.perf_counter() - tick

    if current is None and search is not None and search.milp is not None and not search.late():
        # An infeasible start: the whole problem is the neighbourhood.
        found = search.milp.repair(tuple(() for _ in range(n)), list(range(m)),
                                   list(range(n)), searching)
        if found is not None:
            current = search.confirm(found, None)
            if current is not None:
                trajectory.append((time.perf_counter() - started, current.utility))

    if current is None and search is not None and not problem.plain and not search.late():
        # Beyond the paper's model the negotiation's greedy rounds may miss a feasible plan
        # (a required member spent early, a window closed): a greedy construction may not.
        empty = Allocation.from_sequences(problem, [()] * n, {})
        current = search.greedy_repair(_Plan(empty, 0.0, {}), list(range(m)))
        if current is not None:
            trajectory.append((time.perf_counter() - started, current.utility))

    if current is not None and search is not None:
        current = _Iterations(search, opts, info, trajectory, started).run(current)
        info["evaluations"] = search.evaluations

    timings["allocate"] = time.perf_counter() - started
    info["trajectory"] = trajectory
    if current is None:
        return AllocatorResult(begun.allocation, "lns", termination=Termination.INFEASIBLE,
                               solution_status=SolutionStatus.NONE, seed=seed,
                               timings=timings, rounds=begun.rounds, info=info,
                               message=begun.message or "no feasible plan found")
    info["utility"] = current.utility
    return AllocatorResult(current.allocation, "lns",
                           termination=_TERMINATIONS[info.get("stopped", "stall")],
                           solution_status=SolutionStatus.FEASIBLE, seed=seed,
                           timings=timings, rounds=begun.rounds, info=info)


# What ended the search (info["stopped"]) as a termination; without a search (nothing to
# search) lns finished by its own rule, as when it stalls.
_TERMINATIONS = {"time": Termination.TIME_LIMIT, "iterations": Termination.ITERATION_LIMIT,
                 "stall": Termination.OPTIMAL}


def _negotiation_start(problem: AllocationProblem, feedback: Any
                       ) -> tuple[AllocatorResult, float, float]:
    """The negotiation plan lns starts from, its own seconds and the planning hook's seconds
    (``feedback`` plans it round by round when given). It runs whole, whatever the budget:
    lns is never worse than its start."""
    started = time.perf_counter()
    planning_time = 0.0

    def timed_feedback(*args: Any) -> Any:
        nonlocal planning_time
        tick = time.perf_counter()
        try:
            return feedback(*args)
        finally:
            planning_time += time.perf_counter() - tick

    start = negotiation(problem, feedback=None if feedback is None else timed_feedback)
    return start, time.perf_counter() - started - planning_time, planning_time


def _seconds(opts: LnsOptions, given: float | None, negotiation_time: float,
             planning_time: float) -> float | None:
    """Seconds for the whole call: the default (module docstring), at most the ``given``
    budget's; None (the given budget alone) when it has a deadline and ``default_budget`` is
    off."""
    if given is not None and not opts.default_budget:
        return None
    default = planning_time + DEFAULT_BASE_SECONDS + DEFAULT_NEGOTIATION_FACTOR * negotiation_time
    return default if given is None else min(default, given)


class _Iterations:
    """The destroy-repair loop over episodes (module docstring, steps 2-4), keeping the best
    plan and filling ``info`` and ``trajectory``."""

    def __init__(self, search: _Search, opts: LnsOptions, info: dict[str, Any],
                 trajectory: list[tuple[float, float]], started: float) -> None:
        self.search, self.opts, self.info = search, opts, info
        self.trajectory, self.started = trajectory, started
        self.operators: dict[str, dict[str, Any]] = info.setdefault("operators", {})
        self.best: _Plan | None = None
        # Iterations in a row without a new best plan (the stall criterion, neighbourhood
        # widening), and when the best plan was last improved.
        self.stall = 0
        self.improved_at = started

    def record(self, plan: _Plan) -> bool:
        """Keep the plan if it is the best so far (and say so)."""
        assert self.best is not None
        if not self.search.better(plan.utility, self.best.utility):
            return False
        self.best = plan
        self.info["improvements"] += 1
        self.improved_at = time.perf_counter()
        self.trajectory.append((self.improved_at - self.started, plan.utility))
        return True

    def stopped(self) -> str | None:
        """Why the search stops now, or None."""
        opts, done = self.opts, self.info["iterations"]
        if self.search.late():
            return "time"
        if opts.iterations is not None and done >= opts.iterations:
            return "iterations"
        if opts.max_stall is not None and self.stall >= opts.max_stall:
            now = time.perf_counter()
            if now - self.improved_at >= opts.stall_share * (now - self.started):
                return "stall"
        return None

    def run(self, current: _Plan) -> _Plan:
        search, opts, info = self.search, self.opts, self.info
        m = search.problem.n_targets
        self.best = current
        current = search.improve(current, range(m))
        self.record(current)
        # An episode runs from the start or a restart; ``quiet`` counts its iterations since
        # its own best plan (``episode``) last improved.
        episode, quiet = current.utility, 0
        while (reason := self.stopped()) is None:
            info["iterations"] += 1
            if opts.restart_after is not None and quiet >= opts.restart_after:
                fresh = search.fresh(self.best)
                if fresh is not None:
                    info["restarts"] += 1
                    current = search.improve(fresh, range(m))
                    episode, quiet = current.utility, 0
                    self.stall += 0 if self.record(current) else 1
                    continue
            repaired = self.iteration(current)
            if repaired is None:
                self.stall, quiet = self.stall + 1, quiet + 1
                continue
            if search.better(repaired.utility, episode):
                current, episode, quiet = repaired, repaired.utility, 0
                continue
            quiet += 1
            # Record-to-record travel once the episode stalls: a plan not far below its best
            # may replace the current one (a way out of local optima; the best is kept aside).
            floor = episode - opts.accept_within * max(1.0, abs(episode))
            if (quiet >= _DIVERSIFY_AFTER and repaired.utility != current.utility
                    and repaired.utility >= floor):
                current = repaired
        info["stopped"] = reason
        return self.best

    def iteration(self, current: _Plan) -> _Plan | None:
        """One destroy-repair-improve step from ``current``; tallies its operator and the
        stall count."""
        search, opts = self.search, self.opts
        m = search.problem.n_targets
        count = int(search.rng.integers(min(opts.destroy_min, m), min(opts.destroy_max, m) + 1))
        destroyed = search.destroy(current, count)
        search.widen = self.stall // _WIDEN_EVERY
        tick = time.perf_counter()
        repaired, touched = search.repair(current, destroyed)
        if repaired is not None:
            repaired = search.improve(repaired, sorted(touched))
        tally = self.operators.setdefault(search.operator, {"calls": 0, "seconds": 0.0,
                                                            "new_best": 0})
        tally["calls"] += 1
        tally["seconds"] += time.perf_counter() - tick
        if repaired is not None:
            found_best = self.record(repaired)
            tally["new_best"] += found_best
            self.stall = 0 if found_best else self.stall + 1
        return repaired
