"""Consensus-based bundle algorithm (CBBA; Choi, Brunet & How, IEEE T-RO 2009) as ``cbba``.

The field's standard decentralised task allocator, run over the same simulated links as
``negotiation-dist`` (:mod:`~missionopt.allocation.comms`; the problem's ``[comms]`` model,
overridden by options). **Single-UAV coalitions only**, as in the original algorithm: a target
is served by one UAV whose remaining resources cover its whole requirement, so a target that
needs several UAVs (more of some type than any one UAV holds) is never served; the run lists it
in ``comms.unallocated`` with that reason.

Each UAV i keeps winning bids ``y`` and winners ``z`` for every target, a timestamp per UAV of
its latest information about it, its bundle (targets in the order it added them) and its path
(the order it flies them). An iteration:

1. **Bundle construction.** While some target fits (its requirement within the resources left
   after the bundle, the range kept along the path), i computes for every target the marginal
   score of inserting it at the best position of its path, and adds the best one it would win
   (score above the known winning bid; ties to the lower UAV index), its bid warped down to
   at most its bid on the previous bundle target (bid warping: Johnson, Choi, Ponda & How,
   "Allowing non-submodular score functions in distributed task allocation", CDC 2012;
   marginal scores here can rise along a bundle, which made plain CBBA oscillate on some
   instances; warped bids fall along every bundle, as convergence needs). The path score is
   Eq. 6 with i arriving alone: the sum over its targets of
   w1 Value_j exp(-beta t_j) - w2 V_i t_j / length_unit, each plus a constant when
   ``serve_all`` holds (so that serving a target always beats leaving it, as the constraint
   demands; with ``serve_all = false`` only targets of positive marginal score are bid on).
2. **Consensus.** i sends ``(y, z, timestamps)`` to its neighbours, waits for theirs (or
   ``timeout``), and applies the conflict-resolution table of Choi et al. (Table 1: update,
   reset or leave per target, by who each side believes wins and whose information is newer).
   A target of i's bundle it was outbid on is released, with every target it added after it.

Beyond the paper's model cbba honours time windows, service times, ``forbid`` and
``max_targets`` (its registration's ``honours``): a path is timed by the recursion for a UAV
alone (t_j = max(earliest_j, t_prev + service_prev + leg / V_i)), a path arriving after a
target's ``latest`` or running out of range through its last service scores nothing, a UAV
never bids on a target forbidden to it nor beyond its ``max_targets``. Rules it cannot honour
(precedence, require, max_coalition, custom) make ``allocate`` refuse the model.

A UAV stops after its view stayed unchanged for twice its component's size in iterations (the
convergence criterion), or after ``10 M + 10`` iterations (a safeguard, reported). When the
links leave two UAVs both believing they won a target, the allocation keeps the higher bid
(the table's own order) and records the conflict; every target left out is explained.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..limits import SizeLimit, cells
from ..results import Termination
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
from .problem import (
    RANGE_TOLERANCE,
    Allocation,
    AllocationProblem,
    AllocatorResult,
    register_allocator,
)
from .scoring import term_utility
from .timing import LATEST_TOLERANCE

NONE = -1
SERVE_BONUS = 1e6  # per served target under serve_all: any assignment beats none
NEEDS_COALITION = ("needs a coalition of several UAVs (no single UAV holds its requirement); "
                   "cbba assigns single UAVs")


def _outbids(y_a: float, a: int, y_b: float, b: int) -> bool:
    return y_a > y_b or (y_a == y_b and a < b and a != NONE)


class _Agent:
    def __init__(self, run: _Run, i: int) -> None:
        p = run.problem
        self.run, self.i, self.p = run, i, p
        self.net = run.network
        self.neighbours = set(self.net.neighbours[i])
        self.patience = 2 * len(run.component[i])
        self.y = np.zeros(p.n_targets)
        self.z = np.full(p.n_targets, NONE)
        self.stamp = np.zeros(p.n_uavs)
        self.bundle: list[int] = []
        self.path: list[int] = []
        self.iteration = 0
        self.stable = 0
        self.done = False
        self.inbox: dict[int, list[Message]] = {}
        self.timer = 0
        self.finished_at = 0.0
        self.holds = np.all(p.resources[i][None, :] >= p.requirement, axis=1)
        self.can_serve = self.holds.copy()
        if not p.plain:
            self.can_serve &= np.array([p.allows_member(i, j) for j in range(p.n_targets)],
                                       dtype=bool)

    # ----- scores -----
    def path_score(self, path: list[int]) -> float | None:
        """Eq. 6 terms of i flying ``path`` alone (plus the serve bonus); None if out of range."""
        p, i = self.p, self.i
        if not p.plain:
            return self.timed_path_score(path)
        t, previous, score = 0.0, None, 0.0
        for j in path:
            t += p.travel_time(i, previous, j)
            previous = j
            score += term_utility(p, j, t, (i,)) + self.run.bonus
        if path and p.speed[i] * t > p.max_range[i] * (1 + RANGE_TOLERANCE):
            return None
        return score

    def timed_path_score(self, path: list[int]) -> float | None:
        """:meth:`path_score` with windows and services; None also when late or when the
        path breaks i's sequence rules."""
        p, i = self.p, self.i
        if not p.allows_sequence(i, path):
            return None
        t, previous, score = 0.0, None, 0.0
        for j in path:
            t = max(float(p.earliest[j]), p.ready_time(i, previous, t, j))
            latest = float(p.latest[j])
            if t > latest + LATEST_TOLERANCE * max(1.0, latest):
                return None
            previous = j
            score += term_utility(p, j, t, (i,)) + self.run.bonus
        if path and p.speed[i] * (t + float(p.service[path[-1]])) \
                > p.max_range[i] * (1 + RANGE_TOLERANCE):
            return None
        return score

    def build_bundle(self) -> None:
        p = self.p
        while True:
            used = p.requirement[self.bundle].sum(axis=0) if self.bundle else 0
            left = p.resources[self.i] - used
            base = self.path_score(self.path)
            if base is None:  # a window a release moved out of reach: the evaluator decides
                return
            best: tuple[float, float, int, int] | None = None
            for j in range(p.n_targets):
                if j in self.bundle or not self.can_serve[j] or np.any(p.requirement[j] > left):
                    continue
                gain, where = -math.inf, -1
                for k in range(len(self.path) + 1):
                    score = self.path_score([*self.path[:k], j, *self.path[k:]])
                    if score is not None and score - base > gain:
                        gain, where = score - base, k
                if where < 0 or gain <= 0:
                    continue
                # Bid warping: never bid more than on the bundle's previous target, so that
                # bids fall along the bundle as convergence needs (marginal scores here need
                # not, where a target is worth more before another than after it).
                bid = min(gain, float(self.y[self.bundle[-1]])) if self.bundle else gain
                if not _outbids(bid, self.i, self.y[j], int(self.z[j])) and self.z[j] != self.i:
                    continue
                if best is None or (bid, gain) > best[:2]:
                    best = (bid, gain, j, where)
            if best is None:
                return
            bid, _, j, where = best
            self.bundle.append(j)
            self.path.insert(where, j)
            self.y[j], self.z[j] = bid, self.i

    # ----- consensus (Choi et al., Table 1) -----
    def resolve(self, sender: int, y_k: np.ndarray, z_k: np.ndarray, s_k: np.ndarray) -> None:
        i, k = self.i, sender
        s_i = self.stamp
        def newer(m: int) -> bool:  # the sender's information about m is fresher
            return s_k[m] > s_i[m]

        for j in range(self.p.n_targets):
            zk, zi = int(z_k[j]), int(self.z[j])
            yk, yi = float(y_k[j]), float(self.y[j])
            third = zi not in (i, k, NONE)
            if zk == k:  # the sender believes it wins
                update = (zi in (k, NONE) or (zi == i and _outbids(yk, k, yi, i))
                          or (third and (newer(zi) or _outbids(yk, k, yi, zi))))
                action = "update" if update else "leave"
            elif zk == i:  # the sender believes the receiver wins
                action = "reset" if zi == k or (third and newer(zi)) else "leave"
            elif zk != NONE:  # the sender believes a third UAV m wins
                m = zk
                if zi == i:
                    action = "update" if newer(m) and _outbids(yk, m, yi, i) else "leave"
                elif zi == k:
                    action = "update" if newer(m) else "reset"
                elif zi in (m, NONE):
                    action = "update" if newer(m) else "leave"
                elif newer(m) and (newer(zi) or _outbids(yk, m, yi, zi)):
                    action = "update"
                else:
                    action = "reset" if newer(zi) and s_i[m] > s_k[m] else "leave"
            else:  # the sender believes nobody wins
                action = "update" if zi == k or (third and newer(zi)) else "leave"
            if action == "update":
                self.y[j], self.z[j] = y_k[j], zk
            elif action == "reset":
                self.y[j], self.z[j] = 0.0, NONE
        self.stamp = np.maximum(self.stamp, s_k)
        self.stamp[k] = self.net.now

    def release_outbid(self) -> None:
        for n, j in enumerate(self.bundle):
            if self.z[j] != self.i:
                for later in self.bundle[n + 1:]:
                    if self.z[later] == self.i:
                        self.y[later], self.z[later] = 0.0, NONE
                dropped = set(self.bundle[n:])
                self.bundle = self.bundle[:n]
                self.path = [t for t in self.path if t not in dropped]
                return

    # ----- the iteration loop -----
    def message(self, reply: bool = False) -> Message:
        p = self.p
        size = HEADER_BYTES + 2 + p.n_targets * (REAL_BYTES + ID_BYTES) + p.n_uavs * REAL_BYTES
        return Message("cbba", self.iteration, self.i,
                       {"y": self.y.copy(), "z": self.z.copy(), "stamp": self.stamp.copy(),
                        "reply": reply}, size)

    def start(self) -> None:
        self.build_bundle()
        self.send()

    def send(self) -> None:
        self.iteration += 1
        if self.iteration > self.run.max_iterations:
            self.finish()
            return
        self.net.to_neighbours(self.i, self.message())
        self.timer += 1
        version = self.timer
        self.net.at(self.net.now + self.run.comms.timeout, lambda: self.on_timer(version))
        self.check()

    def on_timer(self, version: int) -> None:
        if version == self.timer and not self.done:
            self.step()

    def receive(self, message: Message) -> None:
        if self.done:
            if not message.body["reply"]:
                self.net.send(self.i, message.origin, self.message(reply=True))
            before = (self.y.copy(), self.z.copy())
            self.absorb([message])
            if not (np.array_equal(before[0], self.y) and np.array_equal(before[1], self.z)):
                self.done = False  # news changed its view: it negotiates again
                self.stable = 0
                self.build_bundle()
                self.send()
            return
        self.inbox.setdefault(self.iteration if message.body["reply"] else message.round,
                              []).append(message)
        self.check()

    def check(self) -> None:
        heard = {m.origin for m in self.inbox.get(self.iteration, [])}
        if self.neighbours <= heard:
            self.step()

    def absorb(self, messages: list[Message]) -> None:
        for m in messages:
            self.resolve(m.origin, m.body["y"], m.body["z"], m.body["stamp"])
        self.release_outbid()

    def step(self) -> None:
        before = (self.y.copy(), self.z.copy())
        arrived = [m for k in sorted(self.inbox) if k <= self.iteration for m in self.inbox[k]]
        self.inbox = {k: v for k, v in self.inbox.items() if k > self.iteration}
        self.absorb(arrived)
        self.build_bundle()
        unchanged = np.array_equal(before[0], self.y) and np.array_equal(before[1], self.z)
        self.stable = self.stable + 1 if unchanged else 0
        if not unchanged:
            self.run.last_change = self.net.now
        if self.stable >= self.patience:
            self.finish()
            return
        self.send()

    def finish(self) -> None:
        self.done = True
        self.timer += 1
        self.finished_at = self.net.now


class _Run:
    def __init__(self, problem: AllocationProblem, options: Mapping[str, Any],
                 seed: int | None) -> None:
        self.comms = comms_settings("cbba", problem.comms, problem.uav_ids, options)
        self.problem = problem
        neighbours = neighbours_of(self.comms, problem.uav_ids, problem.uav_positions)
        self.network = Network(neighbours, self.comms, np.random.default_rng(seed))
        self.network.deliver = lambda uav, message: self.agents[uav].receive(message)
        self.component = components(neighbours)
        self.bonus = SERVE_BONUS if problem.serve_all else 0.0
        self.max_iterations = 10 * problem.n_targets + 10
        self.last_change = 0.0
        self.agents = [_Agent(self, i) for i in range(problem.n_uavs)]


@register_allocator("cbba", doc="consensus-based bundle algorithm over the [comms] radio "
                    "links (single UAVs only); options: the [comms] keys",
                    fallback="negotiation", validate=comms_options_check("cbba"),
                    honours={"earliest", "latest", "service", "forbid", "max_targets"}, limits=(
    SizeLimit("bundle-scoring cells (UAVs x targets x targets)", cells, 100_000,
              "use --allocator negotiation"),))
def cbba(problem: AllocationProblem, *, seed: int | None = None,
         budget: Budget = UNLIMITED, **options: Any) -> AllocatorResult:
    """CBBA over the problem's communication model (module docstring); ``options`` are the
    ``[comms]`` keys. ``seed`` drives losses and random delays."""
    started = time.perf_counter()
    run = _Run(problem, options, seed)
    p, net = problem, run.network
    finished = net.run([agent.start for agent in run.agents], budget)

    uid, tid = p.uav_ids, p.target_ids
    conflicts: list[dict[str, Any]] = []
    claims: dict[int, list[int]] = {}
    for agent in run.agents:
        for j in agent.path:
            claims.setdefault(j, []).append(agent.i)
    winner: dict[int, int] = {}
    for j, uavs in claims.items():
        # Each claimant's own bid; the highest wins (ties to the lower index), as the table.
        best = max(uavs, key=lambda i: (run.agents[i].y[j], -i))
        winner[j] = best
        if len(uavs) > 1:
            conflicts.append({"kind": "two_winners", "target": tid[j], "at": "assembly",
                              "claimants": [uid[i] for i in uavs],
                              "resolution": f"{uid[best]}'s higher bid kept; the others drop it"})
    sequences = tuple(tuple(j for j in agent.path if winner.get(j) == agent.i)
                      for agent in run.agents)
    served = {j for seq in sequences for j in seq}
    allocation = Allocation(
        coalitions={j: (winner[j],) for j in sorted(served)},
        sequences=sequences,
        consumption={j: {winner[j]: tuple(int(a) for a in p.requirement[j])}
                     for j in sorted(served)},
        unserved=tuple(j for j in range(p.n_targets) if j not in served))
    unallocated: dict[str, str] = {}
    for j in allocation.unserved:
        if not any(a.holds[j] for a in run.agents):
            unallocated[tid[j]] = NEEDS_COALITION
        elif not any(a.can_serve[j] for a in run.agents):
            unallocated[tid[j]] = "every UAV able to serve it alone is forbidden it"
        elif not p.serve_all:
            unallocated[tid[j]] = "no UAV gained by serving it within its resources and range"
        else:
            unallocated[tid[j]] = ("no UAV able to serve it alone had resources or range left "
                                   "for it")
    report = {
        **traffic(net, run.component),
        "rounds": max(a.iteration for a in run.agents),
        "consensus_time": run.last_change,  # the last time a bid or winner changed anywhere
        "decision_time": max(a.finished_at for a in run.agents),
        "conflicts": conflicts,
        "unallocated": unallocated,
        "needs_coalition": [tid[j] for j in range(p.n_targets)
                            if not any(a.holds[j] for a in run.agents)],
    }
    termination, message = outcome(finished, unallocated, p.serve_all)
    if report["needs_coalition"]:
        message = (f"cbba assigns single UAVs, and {', '.join(report['needs_coalition'])} "
                   "need a coalition of several (no single UAV holds the requirement); a "
                   "coalition allocator such as negotiation serves them"
                   + (f"; {message}" if termination is not Termination.INFEASIBLE and message
                      else ""))
    termination, solution, message = model_verdict(p, allocation, termination, message)
    return AllocatorResult(allocation=allocation, solver="cbba", termination=termination,
                           solution_status=solution, seed=seed,
                           timings={"allocate": time.perf_counter() - started},
                           info={"comms": report, "dropped": dict(unallocated)},
                           message=message)
