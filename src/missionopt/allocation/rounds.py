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
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..legs import LegsOnDemand
from ..results import SolutionStatus, Termination
from .problem import Allocation, AllocationProblem, AllocatorResult, RoundFeedback, RoundPlan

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


class CoalitionFormation(Protocol):
    """Algorithm 1, lines 9 and 11: the coalition and consumption for one round's target."""

    def form(self, problem: AllocationProblem, target: int, eta: np.ndarray,
             remaining: np.ndarray, applicants: Sequence[int]) -> FormedCoalition | None:
        """``eta[i]`` is UAV i's ETA to ``target`` (Eq. 15), ``remaining`` the (N, K) resources
        left (read-only) and ``applicants`` the UAVs that may join. None: nobody can serve it."""
        ...


def run_rounds(problem: AllocationProblem, formation: CoalitionFormation, *, solver: str,
               seed: int | None = None, time_limit: float | None = None,
               feedback: RoundFeedback | None = None, no_coalition_reason: str = NO_COALITION,
               info: Mapping[str, Any] | None = None,
               legs: LegsOnDemand | None = None) -> AllocatorResult:
    """Algorithm 1 with ``formation`` choosing each round's coalition (module docstring).

    ``feedback(target, coalition, previous)`` is called after each round with ``previous``
    mapping every member to its previous target (None for its start); it returns each
    member's planned length (m) of the leg into the target, which becomes part of its real
    L_before. Without it, member i's length after target j is V_i t_j (synchronised waiting).
    ``time_limit`` (s) stops the loop between rounds, leaving the rest unserved with status
    ``time_limit``. ``no_coalition_reason`` explains the targets ``formation`` cannot serve in
    ``info["dropped"]``; ``info`` adds entries to the result's info. ``solver`` and ``seed``
    are only recorded.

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
    n, m = problem.n_uavs, problem.n_targets
    uid, tid = problem.uav_ids, problem.target_ids
    speed = problem.speed.astype(float)
    remaining = problem.resources.astype(np.int64).copy()
    visible = remaining.view()
    visible.flags.writeable = False  # strategies see the resources but cannot spend them
    position: list[int | None] = [None] * n
    leg_from: dict[int, np.ndarray] = {}  # legs re-estimated from a UAV's real arrival pose
    flown = np.zeros(n)
    available = np.zeros(n)
    sequences: list[list[int]] = [[] for _ in range(n)]
    coalitions: dict[int, tuple[int, ...]] = {}
    consumption: dict[int, dict[int, tuple[int, ...]]] = {}
    open_targets = list(range(m))
    dropped: dict[str, str] = {}
    rounds: list[dict[str, Any]] = []
    stopped = False

    lazy = None if legs is None else _LazyRewards(problem, legs)
    while open_targets:
        if time_limit is not None and time.perf_counter() - started > time_limit:
            stopped = True
            break
        if lazy is None:
            rows = np.array([problem.start_leg[i] if position[i] is None
                             else leg_from.get(i, problem.leg[i, position[i]])
                             for i in range(n)])
            eta = (flown[:, None] + rows) / speed[:, None]  # Eq. 15, (N, M)
            reward = problem.value[None, :] * np.exp(-problem.beta * eta)  # Eq. 14
        else:
            lazy.start_round(position, flown, leg_from)
        excluded: list[str] = []
        formed: FormedCoalition | None = None
        while open_targets:
            # A UAV with nothing left can still serve targets that require nothing.
            free = [j for j in open_targets if not problem.requirement[j].any()]
            choices = {i: open_targets if remaining[i].any() else free for i in range(n)}
            active = [i for i in range(n) if choices[i]]
            if not active:  # nobody holds resources and every open target needs some
                for j in open_targets:
                    dropped[tid[j]] = "no UAV has resources left"
                open_targets.clear()
                break
            if lazy is None:
                pre = {i: choices[i][int(np.argmax(reward[i, choices[i]]))] for i in active}
            else:
                pre = lazy.pre_allocate(active, choices)
                reward = lazy.reward
            manager = max(active, key=lambda i: (reward[i, pre[i]], -i))  # Eq. 17
            target = pre[manager]
            need = problem.requirement[target] > 0
            applicants = ([i for i in active if (remaining[i][need] > 0).any()] if need.any()
                          else active)
            if lazy is None:
                formed = formation.form(problem, target, eta[:, target], visible, applicants)
            else:
                formed = lazy.form(formation, target, visible, applicants)
            if formed is None:
                reason = no_coalition_reason
            elif not problem.serve_all and formed.utility < 0:
                reason = f"best coalition has negative utility {formed.utility:.6g}"
            else:
                break
            dropped[tid[target]] = f"{reason} (round {len(rounds) + 1})"
            excluded.append(tid[target])
            open_targets.remove(target)
            formed = None
        if formed is None:
            break

        members = formed.members
        spent = _checked_consumption(problem, target, formed, remaining, solver)
        previous = {i: position[i] for i in members}
        for i in members:
            remaining[i] -= np.asarray(spent[i], dtype=np.int64)
            sequences[i].append(target)
        coalitions[target] = members
        consumption[target] = spent
        open_targets.remove(target)
        record: dict[str, Any] = {
            "round": len(rounds) + 1,
            "target": tid[target],
            "manager": uid[manager],
            "pre_allocations": {uid[i]: [tid[j], float(reward[i, j])] for i, j in pre.items()},
            "candidates": formed.candidates,
            "coalition": [uid[i] for i in members],
            "utility": formed.utility,
            **formed.record,
            "arrival_time": formed.arrival_time,
            "consumption": {uid[i]: list(c) for i, c in spent.items()},
        }
        if excluded:
            record["dropped"] = excluded
        for i in members:
            leg_from.pop(i, None)
        if feedback is not None:
            planned = feedback(target, members, previous)
            if isinstance(planned, RoundPlan):
                for i, row in planned.next_legs.items():
                    leg_from[i] = np.asarray(row, dtype=float)
                if planned.next_legs or planned.reposed:
                    record["reestimated"] = sorted(uid[i] for i in {*planned.next_legs,
                                                                    *planned.reposed})
                planned = planned.leg_lengths
            for i in members:
                length = planned.get(i) if isinstance(planned, Mapping) else None
                if length is None or not math.isfinite(length) or length < 0:
                    raise ValueError(f"feedback for {tid[target]} gave no valid leg length for "
                                     f"{uid[i]} (got {length!r})")
                flown[i] += float(length)
                available[i] = flown[i] / speed[i]
            record["planned_lengths"] = {uid[i]: float(planned[i]) for i in members}
        else:
            for i in members:
                available[i] = formed.arrival_time
                flown[i] = speed[i] * formed.arrival_time
        for i in members:
            position[i] = target
        rounds.append(record)

    served = set(coalitions)
    unserved = tuple(j for j in range(m) if j not in served)
    allocation = Allocation(
        coalitions=dict(sorted(coalitions.items())),
        sequences=tuple(tuple(seq) for seq in sequences),
        consumption=dict(sorted(consumption.items())),
        unserved=unserved,
    )
    # A partial plan stopped by the time limit holds no solution when every target must be
    # served.
    solution = (SolutionStatus.NONE if unserved and problem.serve_all
                else SolutionStatus.FEASIBLE)
    if stopped:
        status, message = "time_limit", f"stopped after {len(rounds)} rounds by the time limit"
        termination = Termination.TIME_LIMIT
    elif unserved and problem.serve_all:
        status = "infeasible"
        message = "; ".join(f"{t}: {why}" for t, why in dropped.items())
        termination = Termination.OPTIMAL  # the rounds ran to the end, proving nothing
    else:
        status, message, termination = "feasible", "", Termination.OPTIMAL
    return AllocatorResult(
        allocation=allocation,
        status=status,
        solver=solver,
        seed=seed,
        timings={"allocate": time.perf_counter() - started},
        rounds=rounds,
        info={"dropped": dropped, "flown": {uid[i]: float(flown[i]) for i in range(n)},
              "available": {uid[i]: float(available[i]) for i in range(n)},
              "remaining": {uid[i]: remaining[i].tolist() for i in range(n)},
              "feedback": feedback is not None, **(info or {})},
        message=message,
        termination=termination,
        solution_status=solution,
    )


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
