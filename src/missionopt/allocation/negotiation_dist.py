"""Algorithms 1-2 run by the UAVs themselves, message by message (``negotiation-dist``).

Each UAV is an agent with its own view: its resources, length flown and last target, the bids
it heard this round, and the awards and drops it heard of. Static mission data (targets,
weights, every UAV's speed and range, its own leg row) is known to all before the mission;
everything that changes travels in messages over :class:`~missionopt.allocation.comms.Network`
(hops, delay, loss; see that module for the message size model). A round at UAV i:

1. **Bid and max-consensus** (Eqs. 14-17). i pre-allocates its best open target (Eq. 16) and
   runs synchronous max-consensus over the graph: in each of ``|component| - 1`` iterations
   (enough for any graph diameter) it sends its best known bid, ordered by (reward, lower UAV
   index) as Eq. 17, to its neighbours, and goes to the next iteration once every neighbour's
   message for this one arrived or ``timeout`` passed. Messages also carry the awards and
   drops the sender knows of, so a UAV that missed one learns it from its neighbours.
2. **Applications.** The UAV whose bid won in i's view is i's manager. Every other UAV sends
   it (routed over the hops) an application (remaining resources, ETA, last target) if it
   holds a resource the target needs, else a decline.
3. **Coalition.** The manager waits for a reply from every UAV of its component or ``timeout``,
   then runs Algorithm 2 (:func:`~missionopt.allocation.negotiation.best_coalition`) and
   Eq. 19 on the applications it has, and floods the award (members, consumption, arrival
   time, planned legs from the feedback hook) or the drop (no coalition covers it, or negative
   utility with ``serve_all = false``), as the centralised loop would. When replies were lost
   and no coalition covers the target, it floods a retry instead and the target stays open
   (at most ``MAX_RETRIES`` times, then it is dropped, the reason saying how many replies came).
4. **Members update** their resources, length flown and position. An applicant waits
   ``2 * timeout`` for the outcome (the manager may itself wait a timeout), then starts the
   next round with what it knows.

With a complete graph, no loss and no delay every UAV hears every bid and every reply, so the
rounds and the plan are exactly those of ``negotiation`` (tested on every shipped model).

Conflicts imperfect links create, each detected by the UAV that sees it, recorded in
``comms.conflicts`` and resolved by a fixed rule:

* ``two_managers``: two awards for one target. The earlier round wins, then the higher
  manager bid (Eq. 17's order); members of the losing award release it (resources back, the
  target out of their sequence). A manager that hears an award for its target before
  announcing stands down.
* ``dropped_and_awarded``: one manager dropped a target another awarded: the award stands (the
  drop was decided on fewer applications).
* ``promised_twice``: an award asks a UAV for resources it has since committed elsewhere (it
  arrived after the UAV stopped waiting): the UAV refuses, the manager revokes the award and
  the target reopens for a later round.
* ``stale_bid``: a bid for a target the receiver knows is closed: it is not adopted, and the
  receiver's next messages tell the sender.
* ``late_award``: an award that arrives after the member moved on, which it can still honour:
  it is accepted and the target takes its place in the sequence by award order.
* ``split_consensus``: UAVs of one round elected different managers (for different targets):
  both coalitions stand, being disjoint (each UAV applies to one manager).

Beyond the paper's model it honours what each UAV can check alone and the manager can check in
Algorithm 2 (its registration's ``honours``): time windows and service times (an ETA is at
least the target's ``earliest``, a member's length flown runs on through the service, the
manager's coalition arrives by ``latest`` and keeps its members in range through the
service), ``forbid`` and ``max_targets`` (a UAV neither bids on nor applies for a target its
rules refuse) and ``max_coalition`` (the manager's size cap). Precedence and require need
knowledge no single UAV holds (the times of awards it may not have heard of, another UAV's
duty), so ``allocate`` refuses models with them. The assembled plan is checked by the
evaluator; one it rejects (award order can shift a time past a window) is ``infeasible``.

Whatever is still contradictory when no message is left in flight (a member that never heard
of its award, a loser that never heard of the winner) is settled when the allocation is
assembled, by the same rules, and recorded with ``"at": "assembly"``: an award keeps the
members who committed to it if they still cover the requirement, else the target is
unallocated with the reason; each UAV's sequence follows award order (round, then bid), so the
members never wait on each other in a cycle; a target whose members would then exceed their
range is withdrawn, latest award first. Every target left out is listed with why in
``comms.unallocated``. Resources are never spent twice: a UAV commits only what it still holds.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..limits import SizeLimit, consensus_hops
from ..registry import RoundHook
from ..scenario import Comms
from .comms import (
    HEADER_BYTES,
    ID_BYTES,
    REAL_BYTES,
    Message,
    Network,
    comms_options_check,
    comms_settings,
    components,
    model_verdict,
    neighbours_of,
    outcome,
    traffic,
)
from .evaluate import arrival_times
from .negotiation import best_coalition, greedy_consumption
from .problem import (
    RANGE_TOLERANCE,
    Allocation,
    AllocationProblem,
    AllocatorResult,
    RoundFeedback,
    RoundPlan,
    checked_leg_lengths,
    register_allocator,
)
from .rounds import NO_COALITION, target_rules
from .timing import LATEST_TOLERANCE

NO_RESOURCES = "no UAV has resources left"
MAX_RETRIES = 2  # rounds a target is tried again when replies were lost before it is dropped

CONSENSUS, COLLECT, ANNOUNCED, AWAIT, DONE = "consensus", "collect", "announced", "await", "done"


@dataclass(frozen=True, order=True)
class Bid:
    """A pre-allocation (Eq. 16). Compared as Eq. 17: higher reward, then lower UAV index."""

    reward: float
    neg_uav: int
    target: int

    @property
    def uav(self) -> int:
        return -self.neg_uav


@dataclass(frozen=True)
class AwardId:
    """Which award: its round at the manager, the manager, its bid, the target."""

    round: int
    manager: int
    reward: float
    target: int

    def priority(self) -> tuple[float, float, int]:
        """Higher wins a two-manager conflict: the earlier round, then the higher bid."""
        return (-self.round, self.reward, -self.manager)

    def order(self) -> tuple[int, float, int]:
        """Sequence order of awards (the same at every UAV, so no waiting cycles)."""
        return (self.round, -self.reward, self.manager)


@dataclass(frozen=True)
class Award:
    ident: AwardId
    members: tuple[int, ...]
    consumption: Mapping[int, tuple[int, ...]]
    arrival_time: float
    utility: float
    planned: Mapping[int, float] | None
    next_legs: Mapping[int, np.ndarray]


def _size(kind: str, n_types: int, **parts: int) -> int:
    """Bytes of a message (the model in :mod:`~missionopt.allocation.comms`)."""
    ids, reals = parts.get("ids", 0), parts.get("reals", 0)
    return HEADER_BYTES + ID_BYTES * ids + REAL_BYTES * reals + ID_BYTES * n_types * parts.get(
        "vectors", 0)


class _Simulation:
    """The observer: the network, the agents, and the logs every agent writes to."""

    def __init__(self, problem: AllocationProblem, comms: Comms, seed: int | None,
                 feedback: RoundFeedback | None, max_size: int | None) -> None:
        self.problem = problem
        self.comms = comms
        self.feedback = feedback
        self.max_size = max_size
        neighbours = neighbours_of(comms, problem.uav_ids, problem.uav_positions)
        self.network = Network(neighbours, comms, np.random.default_rng(seed))
        self.network.deliver = self._deliver
        self.component = components(neighbours)
        self.max_rounds = 3 * problem.n_targets + 3
        self.records: list[dict[str, Any]] = []
        self.record_of: dict[AwardId, dict[str, Any]] = {}
        self.awards: dict[AwardId, Award] = {}
        self.revoked: set[AwardId] = set()
        self.drops: dict[int, str] = {}
        self.pending_drops: list[str] = []
        self.conflicts: list[dict[str, Any]] = []
        self._conflict_keys: set[Any] = set()
        self.rounds_held: set[int] = set()
        self.late = 0
        self.retries = 0
        self.agents = [_Agent(self, i) for i in range(problem.n_uavs)]

    def _deliver(self, uav: int, message: Message) -> None:
        self.agents[uav].receive(message)

    def conflict(self, key: Any, kind: str, target: int, detected_by: int, resolution: str,
                 **extra: Any) -> None:
        if key in self._conflict_keys:
            return
        self._conflict_keys.add(key)
        self.conflicts.append({"kind": kind, "target": self.problem.target_ids[target],
                               "detected_by": self.problem.uav_ids[detected_by],
                               "time": self.network.now, "at": "negotiation",
                               "resolution": resolution, **extra})


class _Agent:
    """One UAV running the protocol (module docstring)."""

    def __init__(self, sim: _Simulation, i: int) -> None:
        p = sim.problem
        self.sim, self.i, self.p = sim, i, p
        self.net = sim.network
        self.neighbours = set(self.net.neighbours[i])
        self.component = sim.component[i]
        self.open: set[int] = set(range(p.n_targets))
        self.known: dict[int, AwardId] = {}  # target -> the award i believes in
        self.dropped: dict[int, str] = {}
        self.revoked: set[AwardId] = set()
        self.remaining = p.resources[i].astype(np.int64).copy()
        self.flown = 0.0
        self.position: int | None = None
        self.leg_row: np.ndarray | None = None
        self.committed: dict[int, AwardId] = {}
        self.round = 0
        self.phase = CONSENSUS
        self.iteration = 0
        self.heard: dict[int, Bid] = {}
        self.responded: dict[int, set[int]] = defaultdict(set)
        self.buffer: list[Message] = []
        self.target = -1
        self.manager = -1
        self.replies: dict[int, Message] = {}
        self.timer = 0
        self.finish_reason = ""
        self.retries: dict[int, int] = {}
        self.consensus_started = 0.0
        self.consensus_spent = 0.0  # simulated s in consensus phases, over all rounds
        self.finished_at = 0.0

    # ----- local estimates (Eqs. 14-16) -----
    def eta(self) -> np.ndarray:
        p, i = self.p, self.i
        if self.position is None:
            legs = p.start_leg[i]
        else:
            legs = self.leg_row if self.leg_row is not None else p.leg[i, self.position]
        eta = (self.flown + legs) / float(p.speed[i])
        return eta if p.plain else np.maximum(eta, p.earliest)

    def allows(self, j: int, eta: float) -> bool:
        """Beyond the paper's model: i's rules let it add j, and it reaches j by latest."""
        p = self.p
        latest = float(p.latest[j])
        sequence = [t for t, _ in sorted(self.committed.items(), key=lambda c: c[1].order())]
        return (p.allows_member(self.i, j) and p.allows_sequence(self.i, [*sequence, j])
                and eta <= latest + LATEST_TOLERANCE * max(1.0, latest))

    def own_bid(self) -> Bid | None:
        p = self.p
        open_targets = sorted(self.open)
        if not self.remaining.any():
            open_targets = [j for j in open_targets if not p.requirement[j].any()]
        eta = self.eta()
        if not p.plain:
            open_targets = [j for j in open_targets if self.allows(j, float(eta[j]))]
        if not open_targets:
            return None
        reward = p.value * np.exp(-p.beta * eta)
        j = open_targets[int(np.argmax(reward[open_targets]))]
        return Bid(float(reward[j]), -self.i, j)

    def best(self) -> Bid | None:
        valid = [b for b in self.heard.values() if b.target in self.open]
        return max(valid, default=None)

    def refresh_bid(self) -> None:
        bid = self.own_bid()
        if bid is None:
            self.heard.pop(self.i, None)
        else:
            self.heard[self.i] = bid

    def applies(self, j: int) -> bool:
        if not self.p.plain and not self.allows(j, float(self.eta()[j])):
            return False
        need = self.p.requirement[j] > 0
        if need.any():
            return bool((self.remaining[need] > 0).any())
        return True  # a target needing nothing is open to everyone

    # ----- messages -----
    def summary(self) -> tuple[tuple[AwardId, ...], tuple[int, ...]]:
        return tuple(self.known.values()), tuple(self.dropped)

    def _cons(self, iteration: int, round_: int, reply: bool = False) -> Message:
        awards, drops = self.summary()
        bid = None if reply else self.best()
        return Message("cons", round_, self.i,
                       {"iteration": iteration, "bid": bid, "awards": awards, "drops": drops,
                        "reply": reply},
                       _size("cons", 0, ids=2 + 3 * len(awards) + len(drops) + 3,
                             reals=1 + len(awards)))

    def set_timer(self, seconds: float) -> None:
        self.timer += 1
        version = self.timer
        self.net.at(self.net.now + seconds, lambda: self.on_timer(version))

    def on_timer(self, version: int) -> None:
        if version != self.timer:
            return
        if self.phase == CONSENSUS:
            self.next_iteration()
        elif self.phase == COLLECT:
            self.form()
        elif self.phase == AWAIT:
            self.start_round()

    def receive(self, message: Message) -> None:
        kind, body = message.kind, message.body
        if kind == "cons":
            self.learn_summary(body["awards"], body["drops"], message.origin)
            self.on_cons(message)
        elif kind == "award":
            self.learn_award(body["award"].ident)
        elif kind == "drop":
            self.learn_drop(body["target"], body["reason"])
        elif kind == "retry":
            j = body["target"]
            self.retries[j] = max(self.retries.get(j, 0), body["count"])
            if self.phase == AWAIT and self.target == j:
                self.start_round()
        elif kind == "revoke":
            self.learn_revoke(body["ident"])
        elif kind == "reject":
            self.on_reject(body["ident"], message.origin)
        elif kind in ("apply", "decline"):
            self.on_reply(message)

    # ----- phase 1: bids and max-consensus -----
    def start_round(self) -> None:
        self.round += 1
        if self.round > self.sim.max_rounds:
            self.finish(f"round cap ({self.sim.max_rounds}) reached")
            return
        if not self.open:
            self.finish("")
            return
        self.phase = CONSENSUS
        self.iteration = 0
        self.heard = {}
        self.responded = defaultdict(set)
        self.refresh_bid()
        self.sim.rounds_held.add(self.round)
        self.consensus_started = self.net.now
        self.iterations = len(self.component) - 1
        pending, self.buffer = self.buffer, []
        self.next_iteration()
        for message in pending:
            self.receive(message)

    def next_iteration(self) -> None:
        if self.phase != CONSENSUS:
            return
        self.iteration += 1
        if self.iteration > self.iterations:
            self.decide()
            return
        self.net.to_neighbours(self.i, self._cons(self.iteration, self.round))
        self.set_timer(self.sim.comms.timeout)
        if self.neighbours <= self.responded[self.iteration]:
            self.next_iteration()

    def on_cons(self, message: Message) -> None:
        body, sender = message.body, message.origin
        if self.phase == DONE:
            if not body["reply"]:  # a finished UAV still tells its neighbours what it knows
                self.net.send(self.i, sender,
                              self._cons(body["iteration"], message.round, reply=True))
            return
        if message.round > self.round:
            self.buffer.append(message)
            return
        if message.round < self.round or self.phase != CONSENSUS:
            self.sim.late += 1
            return
        bid: Bid | None = body["bid"]
        if bid is not None:
            if bid.target in self.open:
                held = self.heard.get(bid.uav)
                self.heard[bid.uav] = bid if held is None else max(held, bid)
            elif bid.target in self.known or bid.target in self.dropped:
                self.sim.conflict(("stale", bid.uav, bid.target, message.round), "stale_bid",
                                  bid.target, self.i, "bid for a closed target not adopted; "
                                  "the sender learns the closure from the replies",
                                  round=message.round, bidder=self.p.uav_ids[bid.uav])
        k = body["iteration"]
        self.responded[k].add(sender)
        if k == self.iteration and self.neighbours <= self.responded[k]:
            self.next_iteration()

    def decide(self) -> None:
        best = self.best()
        r = self.round
        self.consensus_spent += self.net.now - self.consensus_started
        if best is None:
            self.finish(NO_RESOURCES)
            return
        self.target, self.manager = best.target, best.uav
        if best.uav == self.i:
            self.phase = COLLECT
            self.replies = {}
            self.heard_bids = {k: b for k, b in self.heard.items() if b.target in self.open}
            self.set_timer(self.sim.comms.timeout)
            pending, self.buffer = self.buffer, []
            for message in pending:
                self.receive(message)
            if self.phase == COLLECT and len(self.replies) >= len(self.component) - 1:
                self.form()
            return
        self.phase = AWAIT
        p, j = self.p, best.target
        if self.applies(j):
            message = Message("apply", r, self.i,
                              {"target": j, "eta": float(self.eta()[j]),
                               "remaining": self.remaining.copy(), "position": self.position},
                              _size("apply", p.n_types, ids=2, reals=1, vectors=1))
        else:
            message = Message("decline", r, self.i, {"target": j}, _size("decline", 0, ids=1))
        self.net.send(self.i, best.uav, message)
        self.set_timer(2 * self.sim.comms.timeout)

    # ----- phases 2-3: the manager -----
    def on_reply(self, message: Message) -> None:
        if message.round > self.round or (message.round == self.round
                                          and self.phase == CONSENSUS):
            self.buffer.append(message)
            return
        if (self.phase != COLLECT or message.round != self.round
                or message.body["target"] != self.target):
            self.sim.late += 1
            if message.round == self.round and self.phase == AWAIT:
                self.sim.conflict(("split", self.round, self.manager, message.origin),
                                  "split_consensus", message.body["target"], self.i,
                                  f"{self.p.uav_ids[message.origin]} took "
                                  f"{self.p.uav_ids[self.i]} for its manager, who followed "
                                  f"{self.p.uav_ids[self.manager]}: its application lapses",
                                  round=self.round)
            return
        self.replies[message.origin] = message
        if len(self.replies) >= len(self.component) - 1:
            self.form()

    def form(self) -> None:
        if self.phase != COLLECT:
            return
        p, i, j, sim = self.p, self.i, self.target, self.sim
        n = p.n_uavs
        eta = np.full(n, np.inf)
        remaining = np.zeros((n, p.n_types), dtype=np.int64)
        previous: dict[int, int | None] = {}
        applicants = []
        if self.applies(j):
            applicants.append(i)
            eta[i] = self.eta()[j]
            remaining[i] = self.remaining
            previous[i] = self.position
        for k, reply in self.replies.items():
            if reply.kind == "apply":
                applicants.append(k)
                eta[k] = reply.body["eta"]
                remaining[k] = reply.body["remaining"]
                previous[k] = reply.body["position"]
        applicants.sort()
        missing = len(self.component) - 1 - len(self.replies)
        if p.plain:
            choice = best_coalition(p, j, eta, remaining, applicants, max_size=sim.max_size)
        else:
            choice = best_coalition(p, j, eta, remaining, applicants,
                                    rules=target_rules(p, j, sim.max_size))
        number = len(sim.records) + 1
        reason = ""
        if choice is None:
            reason = NO_COALITION
        elif not p.serve_all and choice.utility < 0:
            reason = f"best coalition has negative utility {choice.utility:.6g}"
        if reason and missing and self.retries.get(j, 0) < MAX_RETRIES:
            # Replies were lost: try the target again in a later round instead of dropping it.
            self.retries[j] = self.retries.get(j, 0) + 1
            sim.retries += 1
            self.net.flood(i, Message("retry", self.round, i,
                                      {"target": j, "count": self.retries[j]},
                                      _size("retry", 0, ids=2)))
            self.phase = ANNOUNCED
            self.start_round()
            return
        if reason:
            if missing:
                reason += (f" ({len(self.replies)} of {len(self.component) - 1} replies reached "
                           f"the manager {p.uav_ids[i]})")
            reason = f"{reason} (round {number})"
            sim.drops.setdefault(j, reason)
            sim.pending_drops.append(p.target_ids[j])
            self.net.flood(i, Message("drop", self.round, i, {"target": j, "reason": reason},
                                      _size("drop", 0, ids=2)))
            self.phase = ANNOUNCED
            self.learn_drop(j, reason)
            self.start_round()
            return
        assert choice is not None
        members = choice.members
        consumption = greedy_consumption(p, j, members, remaining)
        planned: Mapping[int, float] | None = None
        next_legs: Mapping[int, np.ndarray] = {}
        if sim.feedback is not None:
            result = sim.feedback(j, members, {k: previous[k] for k in members})
            if isinstance(result, RoundPlan):
                next_legs = {k: np.asarray(v, dtype=float) for k, v in result.next_legs.items()}
                result = result.leg_lengths
            planned = checked_leg_lengths(p, j, members, result)
        ident = AwardId(self.round, i, self.heard_bids[i].reward, j)
        award = Award(ident, members, consumption, choice.arrival_time, choice.utility,
                      planned, next_legs)
        sim.awards[ident] = award
        uid, tid = p.uav_ids, p.target_ids
        record: dict[str, Any] = {
            "round": number,
            "target": tid[j],
            "manager": uid[i],
            "pre_allocations": {uid[k]: [tid[b.target], b.reward]
                                for k, b in sorted(self.heard_bids.items())},
            "candidates": choice.candidates,
            "coalition": [uid[k] for k in members],
            "utility": choice.utility,
            "arrival_time": choice.arrival_time,
            "consumption": {uid[k]: list(c) for k, c in consumption.items()},
        }
        if sim.pending_drops:
            record["dropped"] = sim.pending_drops
            sim.pending_drops = []
        if next_legs:
            record["reestimated"] = sorted(uid[k] for k in next_legs)
        if planned is not None:
            record["planned_lengths"] = {uid[k]: planned[k] for k in members}
        sim.records.append(record)
        sim.record_of[ident] = record
        size = _size("award", p.n_types, ids=3 + 2 * len(members), reals=3 + len(members),
                     vectors=len(members))
        self.net.flood(i, Message("award", self.round, i, {"award": award}, size))
        self.phase = ANNOUNCED
        self.learn_award(ident)
        self.start_round()

    def on_reject(self, ident: AwardId, member: int) -> None:
        if ident in self.revoked:
            return
        self.sim.conflict(("promised", ident, member), "promised_twice", ident.target, member,
                          "member refused (resources committed elsewhere); the manager "
                          "revoked the award and the target reopened",
                          round=ident.round, member=self.p.uav_ids[member])
        self.sim.revoked.add(ident)
        self.net.flood(self.i, Message("revoke", self.round, self.i, {"ident": ident},
                                       _size("revoke", 0, ids=3, reals=1)))
        self.learn_revoke(ident)

    # ----- what a UAV learns -----
    def learn_summary(self, awards: tuple[AwardId, ...], drops: tuple[int, ...],
                      sender: int) -> None:
        for ident in awards:
            self.learn_award(ident, full=False)
        for j in drops:
            if j not in self.dropped and j not in self.known:
                self.learn_drop(j, self.sim.drops.get(j, "dropped by its manager"))

    def learn_award(self, ident: AwardId, full: bool = True) -> None:
        if ident in self.revoked:
            return
        j = ident.target
        held = self.known.get(j)
        if held == ident:
            if full and self.i in self.sim.awards[ident].members:
                self.commit(ident)  # the full award after a summary of it
            return
        if held is not None:
            winner, loser = sorted((held, ident), key=AwardId.priority)[::-1]
            self.sim.conflict(("two", frozenset((held, ident))), "two_managers", j, self.i,
                              f"award of {self.p.uav_ids[winner.manager]} (round "
                              f"{winner.round}) kept, award of {self.p.uav_ids[loser.manager]} "
                              f"(round {loser.round}) released by its members",
                              rounds=[held.round, ident.round])
            if winner == held:
                return
            self.release(held)
        if j in self.dropped:
            self.sim.conflict(("dropaward", j, ident), "dropped_and_awarded", j, self.i,
                              "the award stands over the drop")
            del self.dropped[j]
        self.known[j] = ident
        self.open.discard(j)
        if self.phase == COLLECT and j == self.target:
            self.sim.conflict(("two", j, self.round, self.i), "two_managers", j, self.i,
                              f"manager {self.p.uav_ids[self.i]} heard an award for its target "
                              "before announcing and stood down", rounds=[ident.round, self.round])
            self.start_round()
            return
        if full and self.i in self.sim.awards[ident].members:
            self.commit(ident)
        self.after_closure(j)

    def learn_drop(self, j: int, reason: str) -> None:
        if j in self.known:
            self.sim.conflict(("dropaward", j, self.known[j]), "dropped_and_awarded", j, self.i,
                              "the award stands over the drop")
            return
        if j in self.dropped:
            return
        self.dropped[j] = reason
        self.open.discard(j)
        self.after_closure(j)

    def learn_revoke(self, ident: AwardId) -> None:
        if ident in self.revoked:
            return
        self.revoked.add(ident)
        j = ident.target
        if self.known.get(j) == ident:
            del self.known[j]
            self.release(ident)
            if j not in self.dropped:
                self.open.add(j)
                if self.phase == DONE:
                    self.start_round()

    def after_closure(self, j: int) -> None:
        if self.phase == AWAIT and j == self.target:
            self.start_round()
        elif self.phase == CONSENSUS and j in (b.target for b in self.heard.values()):
            self.refresh_bid()

    def commit(self, ident: AwardId) -> None:
        award = self.sim.awards[ident]
        j, i = ident.target, self.i
        if self.committed.get(j) == ident:
            return
        spend = np.asarray(award.consumption[i], dtype=np.int64)
        if np.any(spend > self.remaining):
            self.net.send(i, ident.manager, Message("reject", self.round, i, {"ident": ident},
                                                    _size("reject", 0, ids=3, reals=1)))
            self.sim.conflict(("promised", ident, i), "promised_twice", j, i,
                              "member refused (resources committed elsewhere); the manager "
                              "revokes the award and the target reopens",
                              round=ident.round, member=self.p.uav_ids[i])
            return
        self.remaining -= spend
        self.committed[j] = ident
        if max(self.committed.values(), key=AwardId.order) != ident:
            self.sim.conflict(("late", ident, i), "late_award", j, i,
                              "accepted; placed in the sequence by award order",
                              round=ident.round, member=self.p.uav_ids[i])
            return
        if award.planned is not None:
            self.flown += award.planned[i]
        else:
            self.flown = float(self.p.speed[i]) * award.arrival_time
        if not self.p.plain:  # it flies on while serving
            self.flown += float(self.p.speed[i]) * float(self.p.service[j])
        self.position = j
        self.leg_row = award.next_legs.get(i)

    def release(self, ident: AwardId) -> None:
        j = ident.target
        if self.committed.get(j) == ident:
            self.remaining += np.asarray(self.sim.awards[ident].consumption[self.i],
                                         dtype=np.int64)
            del self.committed[j]

    def finish(self, reason: str) -> None:
        self.phase = DONE
        self.finish_reason = reason
        self.timer += 1
        self.finished_at = self.net.now


def _assemble(sim: _Simulation
              ) -> tuple[Allocation, dict[str, str], dict[int, AwardId]]:
    """The allocation the UAVs' commitments make, contradictions settled (module docstring)."""
    p = sim.problem
    uid, tid = p.uav_ids, p.target_ids
    claims: dict[int, set[AwardId]] = defaultdict(set)
    for agent in sim.agents:
        for j, ident in agent.committed.items():
            if ident not in sim.revoked:
                claims[j].add(ident)
    why: dict[int, str] = {}
    kept: dict[int, tuple[AwardId, tuple[int, ...]]] = {}

    def settle(kind: str, j: int, resolution: str, **extra: Any) -> None:
        sim.conflicts.append({"kind": kind, "target": tid[j], "detected_by": None,
                              "time": sim.network.now, "at": "assembly",
                              "resolution": resolution, **extra})

    for j in range(p.n_targets):
        if not claims.get(j):
            continue
        ranked = sorted(claims[j], key=AwardId.priority, reverse=True)
        winner = ranked[0]
        for loser in ranked[1:]:
            settle("two_managers", j, f"award of {uid[winner.manager]} (round {winner.round}) "
                   f"kept; the members still holding that of {uid[loser.manager]} "
                   f"(round {loser.round}) release it", rounds=[winner.round, loser.round])
        award = sim.awards[winner]
        members = tuple(k for k in award.members if sim.agents[k].committed.get(j) == winner)
        given = sum((np.asarray(award.consumption[k], dtype=np.int64) for k in members),
                    np.zeros(p.n_types, dtype=np.int64))
        if len(members) < len(award.members):
            absent = [uid[k] for k in award.members if k not in members]
            if np.all(given >= p.requirement[j]):
                settle("incomplete_coalition", j, f"{', '.join(absent)} never committed; the "
                       "members who did still cover the requirement and serve it")
            else:
                why[j] = (f"award of {uid[winner.manager]} reached too few members: "
                          f"{', '.join(absent)} never committed and the rest do not cover it")
                settle("incomplete_coalition", j, f"{', '.join(absent)} never committed; "
                       "target left unallocated")
                continue
        kept[j] = (winner, members)

    def sequences() -> list[list[int]]:
        seqs: list[list[int]] = [[] for _ in range(p.n_uavs)]
        for j, (_, members) in sorted(kept.items(), key=lambda kv: kv[1][0].order()):
            for k in members:
                seqs[k].append(j)
        return seqs

    while True:  # withdraw the latest award whose members would exceed their range
        seqs = sequences()
        times = arrival_times(p, tuple(tuple(s) for s in seqs)) or {}
        over = [j for j, (_, members) in kept.items()
                if any(p.speed[k] * times[j] > p.max_range[k] * (1 + RANGE_TOLERANCE)
                       for k in members)]
        if not over:
            break
        j = max(over, key=lambda t: kept[t][0].order())
        why[j] = "withdrawn at assembly: a member would exceed its range in award order"
        settle("range", j, "award withdrawn: in award order a member exceeds its range")
        del kept[j]

    consumption = {j: {k: tuple(int(a) for a in sim.awards[ident].consumption[k])
                       for k in members} for j, (ident, members) in kept.items()}
    allocation = Allocation(coalitions={j: members for j, (_, members) in sorted(kept.items())},
                            sequences=tuple(tuple(s) for s in sequences()),
                            consumption=dict(sorted(consumption.items())),
                            unserved=tuple(j for j in range(p.n_targets) if j not in kept))
    for j in sim.drops:  # in the order the managers dropped them, as the centralised loop
        if j in allocation.unserved and j not in why:
            why[j] = sim.drops[j]
    for j in allocation.unserved:
        if j not in why:
            reasons = sorted({a.finish_reason for a in sim.agents if j in a.open
                              and a.finish_reason})
            why[j] = "; ".join(reasons) or "never allocated"
    unallocated = {tid[j]: reason for j, reason in why.items() if j in allocation.unserved}
    return allocation, unallocated, {j: ident for j, (ident, _) in kept.items()}


def _coalition_size(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        return f"must be a whole number >= 1 or none, got {value!r}"
    return None


@register_allocator("negotiation-dist", doc="Algorithms 1-2 by message passing over the "
                    "[comms] radio links; options: max_coalition_size and the [comms] keys",
                    fallback="negotiation", hook=RoundHook(),
                    validate=comms_options_check(
                        "negotiation-dist", {"max_coalition_size": _coalition_size}),
                    honours={"earliest", "latest", "service", "forbid", "max_targets",
                             "max_coalition"}, limits=(
    SizeLimit("consensus hops to simulate (targets x UAVs^3)", consensus_hops, 5_000_000,
              "use --allocator negotiation"),))
def negotiation_dist(problem: AllocationProblem, *, seed: int | None = None,
                     budget: Budget = UNLIMITED, feedback: RoundFeedback | None = None,
                     max_coalition_size: int | None = None, **options: Any) -> AllocatorResult:
    """Algorithms 1-2 by message passing (module docstring). The communication model is the
    problem's (the scenario's ``[comms]`` table), with ``options`` (``graph``, ``radius``,
    ``edges``, ``delay``, ``loss``, ``timeout``) overriding it key by key. ``seed`` drives
    the losses and random delays; ``budget`` stops the simulation once expired, and
    what was committed by then is assembled with status ``time_limit``."""
    started = time.perf_counter()
    comms = comms_settings("negotiation-dist", problem.comms, problem.uav_ids, options)
    sim = _Simulation(problem, comms, seed, feedback, max_coalition_size)
    finished = sim.network.run([agent.start_round for agent in sim.agents], budget)
    allocation, unallocated, kept = _assemble(sim)
    for ident, record in sim.record_of.items():
        if ident in sim.revoked:
            record["outcome"] = "revoked"
        elif kept.get(ident.target) != ident:
            record["outcome"] = "not kept"
        elif allocation.coalitions[ident.target] != sim.awards[ident].members:
            record["outcome"] = "served by the members who committed"
    now = sim.network.now
    # Stopped by the limit: a UAV still negotiating has spent until now (simulated time).
    spent = [a.consensus_spent + (now - a.consensus_started if a.phase == CONSENSUS and
                                  not finished else 0.0) for a in sim.agents]
    report = {
        **traffic(sim.network, sim.component),
        "rounds": len(sim.rounds_held),  # rounds whose consensus ran at some UAV
        "consensus_time": float(np.mean(spent)),
        "decision_time": max(a.finished_at if a.phase == DONE or finished else now
                             for a in sim.agents),
        "late_messages": sim.late,
        "retries": sim.retries,
        "conflicts": sim.conflicts,
        "unallocated": unallocated,
    }
    termination, message = outcome(finished, unallocated, problem.serve_all)
    termination, solution, message = model_verdict(problem, allocation, termination, message)
    uid = problem.uav_ids
    return AllocatorResult(
        allocation=allocation, solver="negotiation-dist", termination=termination,
        solution_status=solution, seed=seed,
        timings={"allocate": time.perf_counter() - started}, rounds=sim.records,
        info={"comms": report, "dropped": dict(unallocated),
              "remaining": {uid[a.i]: a.remaining.tolist() for a in sim.agents},
              "feedback": feedback is not None, "max_coalition_size": max_coalition_size},
        message=message)

