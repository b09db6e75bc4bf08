"""A seeded discrete-event network of UAV radios: links, hops, delay, loss, message counts.

The graph comes from a :class:`~missionopt.scenario.Comms` model and the UAVs' positions as
plain numbers (no geometry here). Every transmission is one hop over one link: it counts as
one message sent of ``size`` bytes, is lost with probability ``loss`` and otherwise arrives
after the hop delay. A message to a UAV that is not a neighbour is relayed along a shortest
path (fewest hops, ties to the lower UAV index), each hop sent, delayed and lost on its own; a
flood reaches every UAV of the sender's component, each UAV forwarding the first copy it gets
to its other neighbours.

Message size model (bytes): a header of 12 (kind 1, round 2, source 2, destination 2,
sequence number 4, hop count 1), then 2 per id or count, 4 per real number.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import count
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..registry import OptionValueError
from ..results import SolutionStatus, Termination
from ..scenario import Comms, CommsError, read_comms
from .evaluate import evaluate
from .problem import Allocation, AllocationProblem

HEADER_BYTES = 12
ID_BYTES = 2
REAL_BYTES = 4


@dataclass(frozen=True)
class Message:
    """One protocol message: ``kind``, the sender's ``round``, who made it and its content."""

    kind: str
    round: int
    origin: int
    body: dict[str, Any] = field(default_factory=dict)
    size: int = HEADER_BYTES


def comms_settings(solver: str, base: Comms | None, uav_ids: Sequence[str],
                   options: Mapping[str, Any]) -> Comms:
    """The problem's communication model ``base`` with allocator ``options`` overriding it key
    by key; a bad option is a one-line ``ValueError`` naming it."""
    try:
        return read_comms(dict(options), uav_ids, base=base)
    except CommsError as exc:
        raise OptionValueError(f"{solver}: option {exc.field}: {exc.problem}") from None


def comms_options_check(solver: str, own: Mapping[str, Callable[[Any], str | None]] | None = None
                        ) -> Callable[[Mapping[str, Any]], None]:
    """A registration's ``validate`` for a decentralised allocator: its ``[comms]`` options
    checked without the problem (UAV ids named in ``edges`` are taken as known, and a graph
    needing a radius or edges the scenario may give is accepted). ``own`` maps the solver's
    other options to a check returning the problem with a value, or None."""
    own = own or {}

    def validate(options: Mapping[str, Any]) -> None:
        for key, check in own.items():
            problem = check(options[key]) if key in options else None
            if problem:
                raise OptionValueError(f"{solver}: option {key}: {problem}")
        settings = {k: v for k, v in options.items() if k not in own}
        edges = settings.get("edges")
        ids = ([end for pair in edges if isinstance(pair, list | tuple) for end in pair
                if isinstance(end, str)] if isinstance(edges, list | tuple) else [])
        comms_settings(solver, Comms(radius=1.0, edges=(("", " "),)), ids, settings)

    return validate


def traffic(network: Network, component: Sequence[frozenset[int]]) -> dict[str, Any]:
    """The part of a ``comms`` report every decentralised allocator shares."""
    n = len(network.neighbours)
    return {
        "model": network.comms.to_dict(),
        "links": sum(len(v) for v in network.neighbours) // 2,
        "components": len(set(component)),
        "messages_sent": network.sent,
        "messages_delivered": network.delivered,
        "messages_lost": network.lost,
        "messages_per_uav": network.sent / max(n, 1),
        "bytes": network.bytes,
        "message_size_model": (f"{HEADER_BYTES} B header + {ID_BYTES} B per id or count + "
                               f"{REAL_BYTES} B per real number, per hop"),
    }


def outcome(finished: bool, unallocated: Mapping[str, str], serve_all: bool
            ) -> tuple[Termination, str]:
    """Termination and message of a decentralised run: stopped by the wall-time limit,
    infeasible when ``serve_all`` and targets are left (the message says why), else finished
    by its own rule."""
    if not finished:
        return (Termination.TIME_LIMIT,
                "stopped by the time limit; what was committed is assembled")
    if unallocated and serve_all:
        return (Termination.INFEASIBLE,
                "; ".join(f"{t}: {why}" for t, why in unallocated.items()))
    return Termination.OPTIMAL, ""


def model_verdict(problem: AllocationProblem, allocation: Allocation,
                  termination: Termination, message: str
                  ) -> tuple[Termination, SolutionStatus, str]:
    """Termination, solution status and message of an assembled decentralised plan, checked
    against the model beyond the paper (an agent's local view cannot see every rule: dropping
    a conflicting target from a path can delay the rest past a window). A rejected plan is
    no solution; a run that finished with a plan becomes infeasible, with the violations."""
    planless = termination is Termination.INFEASIBLE or (
        termination is Termination.TIME_LIMIT and not allocation.coalitions)
    claim = SolutionStatus.NONE if planless else SolutionStatus.FEASIBLE
    if problem.plain:
        return termination, claim, message
    verdict = evaluate(problem, allocation)
    if verdict.feasible:
        return termination, claim, message
    if termination is Termination.OPTIMAL:
        termination, message = Termination.INFEASIBLE, "; ".join(verdict.violations)
    return termination, SolutionStatus.NONE, message


def neighbours_of(comms: Comms, uav_ids: Sequence[str],
                  positions: np.ndarray | None) -> list[tuple[int, ...]]:
    """Each UAV's neighbours (sorted indices) in the communication graph."""
    n = len(uav_ids)
    if comms.graph == "complete":
        return [tuple(k for k in range(n) if k != i) for i in range(n)]
    linked = np.zeros((n, n), dtype=bool)
    if comms.graph == "range":
        if positions is None:
            raise ValueError('comms graph "range" needs the UAV positions (the problem has none)')
        xy = np.asarray(positions, dtype=float)
        gap = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
        linked = gap <= float(comms.radius or 0.0)
    else:
        index = {u: k for k, u in enumerate(uav_ids)}
        for a, b in comms.edges:
            linked[index[a], index[b]] = linked[index[b], index[a]] = True
    np.fill_diagonal(linked, False)
    return [tuple(int(k) for k in np.flatnonzero(linked[i])) for i in range(n)]


def components(neighbours: Sequence[Sequence[int]]) -> list[frozenset[int]]:
    """Each UAV's connected component (the UAVs it can reach over any number of hops)."""
    n = len(neighbours)
    of: list[frozenset[int]] = [frozenset()] * n
    for start in range(n):
        if of[start]:
            continue
        seen, todo = {start}, [start]
        while todo:
            for k in neighbours[todo.pop()]:
                if k not in seen:
                    seen.add(k)
                    todo.append(k)
        part = frozenset(seen)
        for k in part:
            of[k] = part
    return of


class Network:
    """The event queue and the radios. ``deliver(uav, message)`` is called on every arrival
    addressed to ``uav`` (for floods: on the first copy each UAV receives)."""

    def __init__(self, neighbours: Sequence[Sequence[int]], comms: Comms,
                 rng: np.random.Generator) -> None:
        self.neighbours = [tuple(sorted(v)) for v in neighbours]
        self.comms = comms
        self.rng = rng
        self.now = 0.0
        self.sent = self.delivered = self.lost = self.bytes = 0
        self.deliver: Callable[[int, Message], None] = lambda uav, message: None
        self._queue: list[tuple[float, int, Callable[[], None]]] = []
        self._order = count()
        self._next_hop = [self._routes(s) for s in range(len(self.neighbours))]
        self._flooded: dict[int, set[int]] = {}
        self._flood_ids = count()

    def _routes(self, source: int) -> dict[int, int]:
        """First hop from ``source`` to every UAV it can reach (breadth first)."""
        first: dict[int, int] = {}
        queue = deque()
        for k in self.neighbours[source]:
            first[k] = k
            queue.append(k)
        while queue:
            at = queue.popleft()
            for k in self.neighbours[at]:
                if k != source and k not in first:
                    first[k] = first[at]
                    queue.append(k)
        return first

    def reachable(self, source: int, destination: int) -> bool:
        return destination in self._next_hop[source]

    def at(self, time: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._queue, (time, next(self._order), action))

    def run(self, starts: Sequence[Callable[[], None]], budget: Budget = UNLIMITED) -> bool:
        """Call every UAV's ``starts`` at simulated time 0, then process events in time order
        until none is left (True) or ``budget`` has expired (False)."""
        for start in starts:
            self.at(0.0, start)
        while self._queue:
            if budget.expired():
                return False
            self.now, _, action = heapq.heappop(self._queue)
            action()
        return True

    def _delay(self) -> float:
        lo, hi = self.comms.delay_bounds
        return lo if hi == lo else float(self.rng.uniform(lo, hi))

    def _hop(self, sender: int, receiver: int, message: Message,
             on_arrival: Callable[[], None]) -> None:
        self.sent += 1
        self.bytes += message.size
        if self.comms.loss and self.rng.random() < self.comms.loss:
            self.lost += 1
            return

        def arrive() -> None:
            self.delivered += 1
            on_arrival()

        self.at(self.now + self._delay(), arrive)

    def to_neighbours(self, sender: int, message: Message) -> None:
        for k in self.neighbours[sender]:
            self._hop(sender, k, message, lambda k=k: self.deliver(k, message))

    def send(self, sender: int, destination: int, message: Message) -> bool:
        """Route ``message`` hop by hop to ``destination``; False if it is out of reach."""
        hop = self._next_hop[sender].get(destination)
        if hop is None:
            return False

        def relay() -> None:
            if hop == destination:
                self.deliver(destination, message)
            else:
                self.send(hop, destination, message)  # the radio relays without the UAV

        self._hop(sender, hop, message, relay)
        return True

    def flood(self, sender: int, message: Message) -> None:
        """Send ``message`` to every UAV of the sender's component."""
        ident = next(self._flood_ids)
        self._flooded[ident] = {sender}
        self._forward(ident, sender, None, message)

    def _forward(self, ident: int, at: int, came_from: int | None, message: Message) -> None:
        for k in self.neighbours[at]:
            if k != came_from:
                self._hop(at, k, message, lambda k=k: self._arrive(ident, k, at, message))

    def _arrive(self, ident: int, at: int, came_from: int, message: Message) -> None:
        seen = self._flooded[ident]
        if at in seen:
            return
        seen.add(at)
        self._forward(ident, at, came_from, message)  # relayed before the UAV acts on it
        self.deliver(at, message)
