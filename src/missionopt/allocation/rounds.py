"""Algorithm 1's round loop, shared by every variant of the negotiation scheme.

:func:`run_rounds` allocates one target per round; only the coalition formation (Algorithm 1,
lines 9 and 11: which applicants serve the target and what each consumes) is left to a
:class:`CoalitionFormation` strategy. The negotiation heuristic
(:class:`~missionopt.allocation.negotiation.NegotiationFormation`: Algorithm 2 and Eq. 19) and
the resource-welfare baseline (:class:`~missionopt.allocation.welfare.WelfareFormation`:
balanced split, highest welfare) are both this loop; pass your own strategy to build another
Algorithm-1 variant (see docs/extending.md).

Each round:

1. Every UAV with resources left scores every open target with
   Reward(i, j) = Value_j exp(-beta ETA(i, j)) (Eq. 14), where
   ETA(i, j) = (L_before_i + leg_i(position_i, j)) / V_i (Eq. 15); ``position_i`` is the UAV's
   last target (its start before its first one) and ``L_before_i`` the real length flown so far
   (V_i t_prev under synchronised arrival, or what the planner hook returned).
2. Each UAV pre-allocates its best target (Eq. 16; ties go to the lower target index); the UAV
   of highest reward is the manager (Eq. 17; ties go to the lower UAV index) and its target is
   this round's target.
3. Applicants are the UAVs holding some resource the target needs (every UAV with resources
   left when it needs none). The strategy picks the coalition among them and its consumption,
   or answers None when none can serve the target (it is responsible for coverage and range).
4. The target joins the members' sequences and their resources shrink by the consumption; each
   member is next available at the target's position at the synchronised arrival time, or the
   optional planner hook (Algorithm 1, line 12) returns the real lengths of the legs into the
   target.

A target the strategy cannot serve is dropped for good and the round starts again without it;
with ``serve_all = false`` so is a target whose chosen coalition has negative utility. When no
UAV has resources left the open targets are dropped and the loop ends.

Beyond the paper's model (windows, services, rules: ``docs/allocators.md``) the rounds run in
the model: the ETA of Eq. 15 is the recursion's ready time (``problem.ready_time``, then at
least the target's ``earliest`` and every precedence wait ``t_before + gap``); a target waits
until every target it waits on is allocated (so the times already fixed never move: targets
only join the ends of sequences), and is dropped when a precedence it needs is dropped; a UAV
chooses and applies only for targets its rules allow (``allows_member``, ``allows_sequence``
with room kept for its required targets) that it can reach by ``latest``; a coalition must
pass ``allows_coalition``, hold every required member, arrive by ``latest`` and keep its
members within range through the service. A required target is never dropped for negative
utility. The finished plan is checked by the evaluator: one it rejects is ``infeasible``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..budget import UNLIMITED, Budget
from ..legs import LegsOnDemand
from ..results import SolutionStatus, Termination
from .constraints import MaxCoalition, Precedence
from .evaluate import evaluate
from .problem import (
    RANGE_TOLERANCE,
    Allocation,
    AllocationProblem,
    AllocatorResult,
    RoundFeedback,
    RoundPlan,
    checked_leg_lengths,
)
from .timing import LATEST_TOLERANCE

NO_COALITION = "no coalition of the remaining resources covers its requirement"


@dataclass(frozen=True)
class FormedCoalition:
    """A strategy's answer for one target: the members (in the order they consume), what each
    consumes (a tuple per resource type), the target's utility term, the synchronised arrival
    time, how many coalitions were considered, and extra fields for the round record."""

    members: tuple[int, ...]
    consumption: Mapping[int, tuple[int, ...]]
    utility: float
    arrival_time: float
    candidates: int
    record: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TargetRules:
    """What the model beyond the paper asks of a coalition for one target: the members it
    must hold (``require``), the most members it may have (``max_coalition``; None: no cap),
    the latest arrival accepted (the evaluator's, with its float slack) and the service time
    its members fly through (range)."""

    forced: tuple[int, ...]
    max_size: int | None
    latest: float
    service: float

    def in_range(self, problem: AllocationProblem, i: int, arrival: float) -> bool:
        return bool(problem.speed[i] * (arrival + self.service)
                    <= problem.max_range[i] * (1 + RANGE_TOLERANCE))


def target_rules(problem: AllocationProblem, target: int,
                 max_size: int | None = None) -> TargetRules:
    """:class:`TargetRules` of ``target``, the size cap the least of ``max_size`` and the
    rules' (built-in ``max_coalition``; other rules are checked by ``allows_coalition``)."""
    forced = sorted({i for i, j in problem.required_pairs if j == target})
    for rule in problem.constraints:
        if isinstance(rule, MaxCoalition) and rule.target in (None, target):
            max_size = rule.size if max_size is None else min(max_size, rule.size)
    latest = float(problem.latest[target])
    return TargetRules(tuple(forced), max_size,
                       latest + LATEST_TOLERANCE * max(1.0, latest) if math.isfinite(latest)
                       else math.inf,
                       float(problem.service[target]))


class _RuledRounds:
    """The rounds' bookkeeping beyond the paper's model (module docstring)."""

    def __init__(self, problem: AllocationProblem) -> None:
        self.problem = problem
        self.required_of: dict[int, set[int]] = {}
        self.required_at: dict[int, set[int]] = {}
        for i, j in problem.required_pairs:
            self.required_of.setdefault(i, set()).add(j)
            self.required_at.setdefault(j, set()).add(i)
        self.waits_on: dict[int, list[tuple[int, float]]] = {}
        for before, after, gap in problem.waits:
            self.waits_on.setdefault(after, []).append((before, gap))
        self.needs: dict[int, set[int]] = {}
        for rule in problem.constraints:
            if isinstance(rule, Precedence):
                self.needs.setdefault(rule.after, set()).add(rule.before)
        self.rules = [target_rules(problem, j) for j in range(problem.n_targets)]
        self.times: dict[int, float] = {}

    def floor(self) -> np.ndarray:
        """Per target the earliest arrival the window and the allocated waits allow."""
        floor = self.problem.earliest.astype(float).copy()
        for j, waits in self.waits_on.items():
            for before, gap in waits:
                if before in self.times:
                    floor[j] = max(floor[j], self.times[before] + gap)
        return floor

    def waiting(self, j: int, open_set: set[int]) -> bool:
        return any(before in open_set for before, _ in self.waits_on.get(j, ()))

    def missing(self, j: int, open_set: set[int]) -> int | None:
        """A target j's precedence needs that will never be served, if any."""
        for before in sorted(self.needs.get(j, ())):
            if before not in open_set and before not in self.times:
                return before
        return None

    def allows(self, i: int, j: int, seq: Sequence[int]) -> bool:
        """UAV i may add j to ``seq``, keeping room for its required targets still open."""
        problem = self.problem
        if not problem.allows_member(i, j):
            return False
        pending = sorted(self.required_of.get(i, set()) - {j} - set(seq))
        return problem.allows_sequence(i, [*seq, j, *pending])

    def accepts(self, target: int, eta: np.ndarray, members: Sequence[int],
                sequences: Sequence[Sequence[int]]) -> bool:
        """A formation's coalition passes every rule (guards strategies of users' own)."""
        problem, rules = self.problem, self.rules[target]
        arrival = max(float(eta[i]) for i in members)
        return (set(rules.forced) <= set(members)
                and problem.allows_coalition(target, members)
                and arrival <= rules.latest
                and all(self.allows(i, target, sequences[i])
                        and rules.in_range(problem, i, arrival) for i in members))


class CoalitionFormation(Protocol):
    """Algorithm 1, lines 9 and 11: the coalition and consumption for one round's target."""

    def form(self, problem: AllocationProblem, target: int, eta: np.ndarray,
             remaining: np.ndarray, applicants: Sequence[int]) -> FormedCoalition | None:
        """``eta[i]`` is UAV i's ETA to ``target`` (Eq. 15), ``remaining`` the (N, K) resources
        left (read-only) and ``applicants`` the UAVs that may join. None: nobody can serve it."""
        ...


def run_rounds(problem: AllocationProblem, formation: CoalitionFormation, *, solver: str,
               seed: int | None = None, budget: Budget = UNLIMITED,
               feedback: RoundFeedback | None = None, no_coalition_reason: str = NO_COALITION,
               info: Mapping[str, Any] | None = None,
               legs: LegsOnDemand | None = None) -> AllocatorResult:
    """Algorithm 1 with ``formation`` choosing each round's coalition (module docstring).

    ``feedback(target, coalition, previous)`` is called after each round with ``previous`` mapping
    every member to its previous target (None for its start); it returns each member's planned
    length (m) of the leg into the target, which becomes part of its real L_before. Without it,
    member i's length after target j is V_i t_j (synchronised waiting). ``budget`` stops the loop
    between rounds once expired, leaving the rest unserved with status ``time_limit``.
    ``no_coalition_reason`` explains the targets ``formation`` cannot serve in ``info["dropped"]``;
    ``info`` adds entries to the result's info. ``solver`` and ``seed`` are only recorded.

    With ``legs`` the leg lengths come from it, on demand, instead of the problem's table:
    a UAV's pre-allocation (Eq. 16) fetches legs in descending order of the reward bound that
    ``legs``' lower bounds give, until no unfetched target can beat (or tie) the best fetched
    one, and the round's target fetches the applicants' legs. The rounds are then exactly
    those the full table would give; ``formation`` sees the ETAs of the applicants only (NaN
    for the others). A formation with ``utility_bounded = True`` (every coalition holding UAV
    k has utility at most w1 Value_j exp(-beta ETA_k), as in Algorithm 2) gets the applicants
    nearest by ETA bound first, and more only while one could still beat its best coalition;
    it then chooses the same coalition, but ``candidates`` counts the coalitions of the
    applicants it saw.
    """
    started = time.perf_counter()
    loop = _RoundLoop(problem, formation, solver, feedback, no_coalition_reason, legs)
    stopped = False
    while loop.open_targets:
        if budget.expired():
            stopped = True
            break
        if not loop.play_round():
            break
    result = loop.result(stopped, seed, info)
    result.timings["allocate"] = time.perf_counter() - started
    return result


@dataclass(frozen=True)
class _Pick:
    """A round's choice: its target, the manager, every active UAV's pre-allocation with the
    rewards they were chosen by, and the coalition formed for the target."""

    target: int
    manager: int
    pre: dict[int, int]
    reward: np.ndarray
    formed: FormedCoalition


class _RoundLoop:
    """The state of Algorithm 1's rounds (``run_rounds``) and one method per job of a round:
    rewards, choices, pre-allocation, applicants, the coalition, its record, the members'
    advance, and the result."""

    def __init__(self, problem: AllocationProblem, formation: CoalitionFormation, solver: str,
                 feedback: RoundFeedback | None, no_coalition_reason: str,
                 legs: LegsOnDemand | None) -> None:
        n = problem.n_uavs
        self.problem, self.formation, self.solver = problem, formation, solver
        self.feedback, self.no_coalition_reason, self.legs = feedback, no_coalition_reason, legs
        self.speed = problem.speed.astype(float)
        self.remaining = problem.resources.astype(np.int64).copy()
        self.visible = self.remaining.view()
        self.visible.flags.writeable = False  # strategies see the resources but cannot spend
        self.position: list[int | None] = [None] * n
        self.leg_from: dict[int, np.ndarray] = {}  # legs re-estimated from a real arrival pose
        self.flown = np.zeros(n)
        self.available = np.zeros(n)
        self.sequences: list[list[int]] = [[] for _ in range(n)]
        self.coalitions: dict[int, tuple[int, ...]] = {}
        self.consumption: dict[int, dict[int, tuple[int, ...]]] = {}
        self.open_targets = list(range(problem.n_targets))
        self.dropped: dict[str, str] = {}
        self.rounds: list[dict[str, Any]] = []
        self.ruled = None if problem.plain else _RuledRounds(problem)
        # Beyond the paper's model every open leg is read each round (the rewards' bounds do
        # not hold the windows and rules).
        self.lazy = (None if legs is None or self.ruled is not None
                     else _LazyRewards(problem, legs))

    def play_round(self) -> bool:
        """Allocate one target (dropping those nobody can serve on the way); False when none
        is left to allocate."""
        eta, reward = self.rewards()
        excluded: list[str] = []
        pick = self.pick(eta, reward, excluded)
        if pick is None:
            return False
        members = pick.formed.members
        previous = {i: self.position[i] for i in members}
        record = self.commit(pick, excluded)
        self.advance(pick, previous, eta, record)
        self.rounds.append(record)
        return True

    def rewards(self) -> tuple[np.ndarray, np.ndarray]:
        """Every UAV's ETA (Eq. 15) and reward (Eq. 14) at every target this round; with legs
        on demand the lazy rewards are refreshed instead (their arrays come with the
        pre-allocation), and both are empty."""
        problem, n = self.problem, self.problem.n_uavs
        if self.ruled is not None:
            eta = _ruled_eta(problem, self.legs, self.position, self.leg_from, self.flown,
                             self.available, self.open_targets, self.feedback is not None)
            eta = np.maximum(eta, self.ruled.floor()[None, :])
            return eta, problem.value[None, :] * np.exp(-problem.beta * eta)
        if self.lazy is None:
            rows = np.array([problem.start_leg[i] if self.position[i] is None
                             else self.leg_from.get(i, problem.leg[i, self.position[i]])
                             for i in range(n)])
            eta = (self.flown[:, None] + rows) / self.speed[:, None]  # Eq. 15, (N, M)
            return eta, problem.value[None, :] * np.exp(-problem.beta * eta)  # Eq. 14
        self.lazy.start_round(self.position, self.flown, self.leg_from)
        return np.empty((0, 0)), np.empty((0, 0))

    def pick(self, eta: np.ndarray, reward: np.ndarray, excluded: list[str]) -> _Pick | None:
        """The round's target and coalition (Eqs. 16-17, Algorithm 1 lines 9-11); a target no
        coalition may serve is dropped (recorded in ``excluded``) and the next one tried.
        None when every open target is gone."""
        problem, ruled, tid = self.problem, self.ruled, self.problem.target_ids
        while self.open_targets:
            if ruled is not None and _drop_unneeded(ruled, self.open_targets, self.dropped,
                                                    excluded, len(self.rounds) + 1):
                continue
            choices = self.choices(eta)
            active = [i for i in range(problem.n_uavs) if choices[i]]
            if not active:  # nobody holds resources and every open target needs some
                for j in self.open_targets:
                    self.dropped[tid[j]] = (
                        "no UAV has resources left" if ruled is None
                        else "no UAV may still serve it (resources, window or rules)")
                self.open_targets.clear()
                return None
            if self.lazy is None:
                pre = {i: choices[i][int(np.argmax(reward[i, choices[i]]))] for i in active}
            else:
                pre = self.lazy.pre_allocate(active, choices)
                reward = self.lazy.reward
            manager = max(active, key=lambda i: (reward[i, pre[i]], -i))  # Eq. 17
            target = pre[manager]
            applicants = self.applicants(target, active, choices)
            if self.lazy is None:
                formed = self.formation.form(problem, target, eta[:, target], self.visible,
                                             applicants)
            else:
                formed = self.lazy.form(self.formation, target, self.visible, applicants)
            reason = self.refusal(target, eta, formed)
            if reason is None and formed is not None:
                return _Pick(target, manager, pre, reward, formed)
            self.dropped[tid[target]] = f"{reason} (round {len(self.rounds) + 1})"
            excluded.append(tid[target])
            self.open_targets.remove(target)
        return None

    def choices(self, eta: np.ndarray) -> dict[int, list[int]]:
        """Each UAV's candidate targets: every open one while it holds resources, else those
        requiring nothing (and, beyond the paper's model, only those its rules allow)."""
        problem, open_targets = self.problem, self.open_targets
        # A UAV with nothing left can still serve targets that require nothing.
        free = [j for j in open_targets if not problem.requirement[j].any()]
        if self.ruled is None:
            return {i: open_targets if self.remaining[i].any() else free
                    for i in range(problem.n_uavs)}
        return _ruled_choices(problem, self.ruled, open_targets, free, self.remaining, eta,
                              self.sequences)

    def applicants(self, target: int, active: Sequence[int],
                   choices: Mapping[int, Sequence[int]]) -> list[int]:
        """The UAVs that may join the target's coalition: those holding a resource it needs
        (every active one when it needs none), and beyond the paper's model only those whose
        choices hold it, or whom a rule requires."""
        need = self.problem.requirement[target] > 0
        remaining = self.remaining
        if self.ruled is None:
            return ([i for i in active if (remaining[i][need] > 0).any()]
                    if need.any() else list(active))
        forced = self.ruled.required_at.get(target, set())
        return [i for i in active if target in choices[i] and (
            not need.any() or (remaining[i][need] > 0).any() or i in forced)]

    def refusal(self, target: int, eta: np.ndarray, formed: FormedCoalition | None
                ) -> str | None:
        """Why the target is dropped with the coalition formed for it; None: it is served."""
        ruled = self.ruled
        if formed is None:
            return self.no_coalition_reason
        if ruled is not None and not ruled.accepts(target, eta[:, target], formed.members,
                                                   self.sequences):
            return "its coalition breaks the model's rules or window"
        if (not self.problem.serve_all and formed.utility < 0
                and (ruled is None or target not in ruled.required_at)):
            return f"best coalition has negative utility {formed.utility:.6g}"
        return None

    def commit(self, pick: _Pick, excluded: list[str]) -> dict[str, Any]:
        """Allocate the pick: the members spend their consumption and add the target to their
        sequences. Returns the round's record."""
        problem, target, formed = self.problem, pick.target, pick.formed
        uid, tid = problem.uav_ids, problem.target_ids
        members = formed.members
        spent = _checked_consumption(problem, target, formed, self.remaining, self.solver)
        for i in members:
            self.remaining[i] -= np.asarray(spent[i], dtype=np.int64)
            self.sequences[i].append(target)
        self.coalitions[target] = members
        self.consumption[target] = spent
        self.open_targets.remove(target)
        record: dict[str, Any] = {
            "round": len(self.rounds) + 1,
            "target": tid[target],
            "manager": uid[pick.manager],
            "pre_allocations": {uid[i]: [tid[j], float(pick.reward[i, j])]
                                for i, j in pick.pre.items()},
            "candidates": formed.candidates,
            "coalition": [uid[i] for i in members],
            "utility": formed.utility,
            **formed.record,
            "arrival_time": formed.arrival_time,
            "consumption": {uid[i]: list(c) for i, c in spent.items()},
        }
        if excluded:
            record["dropped"] = excluded
        return record

    def advance(self, pick: _Pick, previous: Mapping[int, int | None], eta: np.ndarray,
                record: dict[str, Any]) -> None:
        """The members fly into the target: by the planner hook's lengths (Algorithm 1 line
        12) when there is one, else to the synchronised arrival; they then stand at it."""
        problem, target, members = self.problem, pick.target, pick.formed.members
        speed, flown, available = self.speed, self.flown, self.available
        for i in members:
            self.leg_from.pop(i, None)
        if self.feedback is not None:
            planned = self.planned_lengths(self.feedback, target, members, previous, record)
            for i in members:
                flown[i] += planned[i]
                available[i] = flown[i] / speed[i]
            record["planned_lengths"] = {problem.uav_ids[i]: planned[i] for i in members}
            if self.ruled is not None:  # members fly on while serving
                for i in members:
                    flown[i] += speed[i] * float(problem.service[target])
        elif self.ruled is not None:
            arrival = max(float(eta[i, target]) for i in members)
            for i in members:
                available[i] = arrival
                flown[i] = speed[i] * (arrival + float(problem.service[target]))
        else:
            for i in members:
                available[i] = pick.formed.arrival_time
                flown[i] = speed[i] * pick.formed.arrival_time
        if self.ruled is not None:
            self.ruled.times[target] = max(float(eta[i, target]) for i in members)
        for i in members:
            self.position[i] = target

    def planned_lengths(self, feedback: RoundFeedback, target: int, members: tuple[int, ...],
                        previous: Mapping[int, int | None],
                        record: dict[str, Any]) -> dict[int, float]:
        """The planner hook's leg lengths into the target per member (checked), taking the
        members' next legs it re-estimated from their real arrival poses."""
        uid = self.problem.uav_ids
        planned = feedback(target, members, previous)
        if isinstance(planned, RoundPlan):
            for i, row in planned.next_legs.items():
                self.leg_from[i] = np.asarray(row, dtype=float)
            if planned.next_legs or planned.reposed:
                record["reestimated"] = sorted(uid[i] for i in {*planned.next_legs,
                                                                *planned.reposed})
            planned = planned.leg_lengths
        return checked_leg_lengths(self.problem, target, members, planned)

    def result(self, stopped: bool, seed: int | None,
               info: Mapping[str, Any] | None) -> AllocatorResult:
        """The plan, its status and the rounds' record; beyond the paper's model the plan is
        checked by the evaluator (one it rejects holds no solution)."""
        problem, n, uid = self.problem, self.problem.n_uavs, self.problem.uav_ids
        unserved = tuple(j for j in range(problem.n_targets) if j not in self.coalitions)
        allocation = Allocation(
            coalitions=dict(sorted(self.coalitions.items())),
            sequences=tuple(tuple(seq) for seq in self.sequences),
            consumption=dict(sorted(self.consumption.items())),
            unserved=unserved,
        )
        # A partial plan stopped by the time limit holds no solution when every target must
        # be served.
        solution = (SolutionStatus.NONE if unserved and problem.serve_all
                    else SolutionStatus.FEASIBLE)
        # Unless stopped, the rounds ran to the end by their own rule, proving nothing.
        termination = Termination.TIME_LIMIT if stopped else Termination.OPTIMAL
        if stopped:
            message = f"stopped after {len(self.rounds)} rounds by the time limit"
        elif unserved and problem.serve_all:
            message = "; ".join(f"{t}: {why}" for t, why in self.dropped.items())
        else:
            message = ""
        if self.ruled is not None and solution is SolutionStatus.FEASIBLE:
            legs = self.legs
            checked = problem if legs is None else problem.with_legs(legs.table().start_leg,
                                                                     legs.table().leg)
            verdict = evaluate(checked, allocation)
            if not verdict.feasible:
                solution = SolutionStatus.NONE
                if not stopped:
                    message = "; ".join(verdict.violations)
        return AllocatorResult(
            allocation=allocation,
            solver=self.solver,
            seed=seed,
            rounds=self.rounds,
            info={"dropped": self.dropped,
                  "flown": {uid[i]: float(self.flown[i]) for i in range(n)},
                  "available": {uid[i]: float(self.available[i]) for i in range(n)},
                  "remaining": {uid[i]: self.remaining[i].tolist() for i in range(n)},
                  "feedback": self.feedback is not None, **(info or {})},
            message=message,
            termination=termination,
            solution_status=solution,
        )


def _ruled_eta(problem: AllocationProblem, legs: LegsOnDemand | None,
               position: Sequence[int | None], leg_from: Mapping[int, np.ndarray],
               flown: np.ndarray, available: np.ndarray, open_targets: Sequence[int],
               planned: bool) -> np.ndarray:
    """Every UAV's ready time at every target (open targets' legs fetched when on demand):
    the recursion's ``problem.ready_time``, or with a planner hook the length flown so far
    (through services) plus the leg."""
    n = problem.n_uavs
    if legs is None:
        rows = np.array([problem.start_leg[i] if position[i] is None
                         else leg_from.get(i, problem.leg[i, position[i]]) for i in range(n)])
    else:
        rows = np.array([legs.bound(i, position[i]) for i in range(n)], dtype=float)
        asked = [(i, position[i], j) for i in range(n) if i not in leg_from for j in open_targets]
        for (i, _, j), length in zip(asked, legs.get(asked), strict=True):
            rows[i, j] = length
        for i, row in leg_from.items():
            rows[i] = row
    speed = problem.speed.astype(float)
    if planned:
        return (flown[:, None] + rows) / speed[:, None]
    service = np.array([0.0 if p is None else float(problem.service[p]) for p in position])
    return (available + service)[:, None] + rows / speed[:, None]


def _drop_unneeded(ruled: _RuledRounds, open_targets: list[int], dropped: dict[str, str],
                   excluded: list[str], round_number: int) -> bool:
    """Drop the open targets a precedence needs a dropped target for; True if any was."""
    tid = ruled.problem.target_ids
    gone = False
    for j in list(open_targets):
        before = ruled.missing(j, set(open_targets))
        if before is not None:
            dropped[tid[j]] = f"precedence: {tid[before]} is not served (round {round_number})"
            excluded.append(tid[j])
            open_targets.remove(j)
            gone = True
    return gone


def _ruled_choices(problem: AllocationProblem, ruled: _RuledRounds, open_targets: list[int],
                   free: list[int], remaining: np.ndarray, eta: np.ndarray,
                   sequences: Sequence[Sequence[int]]) -> dict[int, list[int]]:
    """Each UAV's candidate targets under the model: open, not waiting on an open target,
    allowed by the rules, reachable by latest and within range through the service."""
    open_set = set(open_targets)
    ready = [j for j in open_targets if not ruled.waiting(j, open_set)]
    free_set = set(free)
    out: dict[int, list[int]] = {}
    for i in range(problem.n_uavs):
        holds = bool(remaining[i].any())
        required = ruled.required_of.get(i, set())
        out[i] = [j for j in ready
                  if (holds or j in free_set or j in required)
                  and eta[i, j] <= ruled.rules[j].latest
                  and ruled.rules[j].in_range(problem, i, float(eta[i, j]))
                  and ruled.allows(i, j, sequences[i])]
    return out


class _LazyRewards:
    """Rewards (Eq. 14) from legs fetched on demand (``run_rounds`` notes). Per UAV, from its
    current position: ``length`` holds the fetched legs (NaN elsewhere), ``reward`` their
    exact rewards and an upper bound (from the legs' lower bounds) elsewhere; both are
    computed exactly as the eager loop computes them, so fetched values match bit for bit."""

    # Legs fetched per UAV per pass while its pre-allocation is not settled (the coalition's
    # applicants: twice as many). One is cheapest: a leg costs more than a pass, measured on
    # the 6 x 30 and 20 x 60 scale instances (CPU 3.5 s / 5.0 s and 6.6 s / 9.2 s for 1 / 4).
    PER_PASS = 1

    def __init__(self, problem: AllocationProblem, legs: LegsOnDemand) -> None:
        self.problem, self.legs = problem, legs
        n, m = problem.n_uavs, problem.n_targets
        self.speed = problem.speed.astype(float)
        self.length = np.full((n, m), np.nan)
        self.reward = np.zeros((n, m))
        self.state: list[tuple[int | None, float] | None] = [None] * n
        self.origin: list[int | None] = [None] * n
        self.flown = np.zeros(n)

    def start_round(self, position: Sequence[int | None], flown: np.ndarray,
                    rows: Mapping[int, np.ndarray]) -> None:
        """Refresh the UAVs that moved since the last round (``rows``: legs a feedback hook
        re-estimated in full, which replace the fetched ones)."""
        self.origin, self.flown = list(position), flown
        for i, o in enumerate(self.origin):
            state = (o, float(flown[i]))
            if state == self.state[i]:
                continue
            self.state[i] = state
            bound = (np.asarray(rows[i], dtype=float) if i in rows
                     else np.asarray(self.legs.bound(i, o), dtype=float))
            self.length[i] = np.asarray(rows[i], dtype=float) if i in rows else np.nan
            self.reward[i] = self._rewards(i, np.arange(len(bound)), bound)
            if i not in rows:
                known = self.legs.known
                js = [j for j in range(len(bound)) if (i, o, j) in known]
                if js:
                    self._set(i, js, [known[(i, o, j)] for j in js])

    def _rewards(self, i: int, targets: Any, lengths: Any) -> np.ndarray:
        p = self.problem
        eta = (self.flown[i] + np.asarray(lengths, dtype=float)) / self.speed[i]
        return p.value[targets] * np.exp(-p.beta * eta)

    def _set(self, i: int, targets: Sequence[int], lengths: Sequence[float]) -> None:
        self.length[i, targets] = lengths
        self.reward[i, targets] = self._rewards(i, targets, lengths)

    def _fetch(self, requests: list[tuple[int, int]]) -> None:
        lengths = self.legs.get([(i, self.origin[i], j) for i, j in requests])
        for (i, j), length in zip(requests, lengths, strict=True):
            self._set(i, [j], [float(length)])

    def pre_allocate(self, active: Sequence[int], choices: Mapping[int, Sequence[int]]
                     ) -> dict[int, int]:
        """Each UAV's best target among its choices (Eq. 16, ties to the lower index), exact:
        fetch until no unfetched target's bound reaches the best fetched reward."""
        pre: dict[int, int] = {}
        pending = list(active)
        while pending:
            requests: list[tuple[int, int]] = []
            still = []
            for i in pending:
                js = np.asarray(choices[i])
                reward = self.reward[i, js]
                exact = ~np.isnan(self.length[i, js])
                best = float(reward[exact].max()) if exact.any() else -math.inf
                unsettled = js[~exact & (reward >= best)]
                if unsettled.size == 0:
                    pre[i] = int(js[exact][int(np.argmax(reward[exact]))])
                    continue
                order = np.argsort(-self.reward[i, unsettled], kind="stable")
                requests.extend((i, int(j)) for j in unsettled[order[: self.PER_PASS]])
                still.append(i)
            if requests:
                self._fetch(requests)
            pending = still
        return pre

    def form(self, formation: CoalitionFormation, target: int, remaining: np.ndarray,
             applicants: Sequence[int]) -> FormedCoalition | None:
        """``formation``'s coalition for ``target`` (``run_rounds`` notes): with a utility bound,
        applicants are fetched nearest first until none left out could beat the best."""
        p = self.problem
        if not getattr(formation, "utility_bounded", False) or p.w2 < 0:
            return formation.form(p, target, self.eta_column(target, applicants), remaining,
                                  applicants)
        rows = np.asarray(applicants, dtype=np.intp)
        known = self.length[rows, target]
        bound = np.array([self.legs.bound(int(i), self.origin[i])[target] for i in rows])
        eta = (self.flown[rows] + np.where(np.isnan(known), bound, known)) / self.speed[rows]
        ceiling = dict(zip(rows.tolist(), p.w1 * float(p.value[target]) * np.exp(-p.beta * eta),
                           strict=True))
        order = [int(rows[k]) for k in np.lexsort((rows, eta))]
        seen: set[int] = set()
        batch = order[: 2 * self.PER_PASS]
        while True:
            seen.update(batch)
            subset = [i for i in applicants if i in seen]
            formed = formation.form(p, target, self.eta_column(target, subset), remaining,
                                    subset)
            rest = [i for i in order if i not in seen]
            if formed is None:
                batch = rest[: 2 * self.PER_PASS]
            else:
                # Rounding slack: a ceiling within 1e-9 of the best is still fetched.
                floor = formed.utility - 1e-9 * max(abs(formed.utility), 1.0)
                batch = [i for i in rest if ceiling[i] >= floor]
            if not batch:
                return formed

    def eta_column(self, target: int, applicants: Sequence[int]) -> np.ndarray:
        """ETAs (Eq. 15) of the applicants to ``target``, NaN for the other UAVs."""
        missing = [(i, target) for i in applicants if np.isnan(self.length[i, target])]
        if missing:
            self._fetch(missing)
        column = np.full(self.problem.n_uavs, np.nan)
        rows = np.asarray(applicants, dtype=np.intp)
        column[rows] = (self.flown[rows] + self.length[rows, target]) / self.speed[rows]
        return column


def _checked_consumption(problem: AllocationProblem, target: int, formed: FormedCoalition,
                         remaining: np.ndarray, solver: str) -> dict[int, tuple[int, ...]]:
    """The strategy's consumption, per member in order; it must cover the requirement from
    what the members hold."""
    name = problem.target_ids[target]
    if set(formed.consumption) != set(formed.members):
        raise ValueError(f"{solver}: consumption for {name} is not given for exactly the members")
    spent = {i: tuple(int(a) for a in formed.consumption[i]) for i in formed.members}
    given = np.array(list(spent.values()), dtype=np.int64).reshape(len(spent), problem.n_types)
    if np.any(given < 0) or np.any(given > remaining[list(spent)]):
        raise ValueError(f"{solver}: consumption for {name} exceeds what its members hold")
    if np.any(given.sum(axis=0) < problem.requirement[target]):
        raise ValueError(f"{solver}: consumption for {name} does not cover its requirement")
    return spent
