"""The communication model of a scenario's ``[comms]`` table (decentralised negotiation).

One validator, :func:`read_comms`, serves the scenario file and the allocator options alike;
it raises :class:`CommsError` naming the field (relative to the table) and the problem.
The model is documented in ``docs/scenario-format.md`` and ``docs/decentralised.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

GRAPHS = ("complete", "range", "edges")
COMMS_KEYS = frozenset({"graph", "radius", "edges", "delay", "loss", "timeout"})


class CommsError(ValueError):
    """A bad communication setting: ``field`` (e.g. ``loss``) and ``problem``."""

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


@dataclass(frozen=True)
class Comms:
    """Who hears whom, and how well.

    ``graph``: ``complete`` (every pair linked), ``range`` (a pair is linked while the UAVs are
    at most ``radius`` metres apart, on their positions when they negotiate) or ``edges``
    (exactly the listed UAV id pairs, undirected). Every hop of a message takes ``delay``
    seconds (a number, or ``(lo, hi)`` drawn uniformly per hop) and is lost with probability
    ``loss``; a UAV waits at most ``timeout`` seconds for a message it expects, then goes on
    with what it has.
    """

    graph: str = "complete"
    radius: float | None = None
    edges: tuple[tuple[str, str], ...] = ()
    delay: float | tuple[float, float] = 0.0
    loss: float = 0.0
    timeout: float = 1.0

    @property
    def delay_bounds(self) -> tuple[float, float]:
        return self.delay if isinstance(self.delay, tuple) else (self.delay, self.delay)

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"graph": self.graph}
        if self.radius is not None:
            doc["radius"] = self.radius
        if self.edges:
            doc["edges"] = [list(e) for e in self.edges]
        doc["delay"] = list(self.delay) if isinstance(self.delay, tuple) else self.delay
        doc["loss"] = self.loss
        doc["timeout"] = self.timeout
        return doc


def _number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CommsError(field, f"must be a number, got {value!r}"[:80])
    number = float(value)
    if not math.isfinite(number):
        raise CommsError(field, f"must be finite, got {value}")
    return number


def read_comms(raw: Any, uav_ids: Sequence[str], base: Comms | None = None) -> Comms:
    """Validate a ``[comms]`` table (or allocator options) against the UAV ids; keys not
    given keep their value in ``base`` (default: :class:`Comms`'s defaults)."""
    if not isinstance(raw, Mapping):
        raise CommsError("", f"must be a table, got {type(raw).__name__}")
    for key in raw:
        if key not in COMMS_KEYS:
            raise CommsError(str(key), f"unknown key (allowed: {', '.join(sorted(COMMS_KEYS))})")
    base = base or Comms()
    graph = raw.get("graph", "edges" if "edges" in raw and "graph" not in raw else base.graph)
    if graph not in GRAPHS:
        raise CommsError("graph", f"must be one of {', '.join(GRAPHS)}, got {graph!r}"[:100])

    radius = base.radius
    if "radius" in raw:
        radius = _number(raw["radius"], "radius")
        if radius <= 0:
            raise CommsError("radius", f"must be positive, got {raw['radius']}")
    if graph == "range" and radius is None:
        raise CommsError("radius", 'missing: graph = "range" needs a radius in metres')

    edges = base.edges
    if "edges" in raw:
        items = raw["edges"]
        if not isinstance(items, list | tuple):
            raise CommsError("edges", "must be an array of [uav id, uav id] pairs")
        known = set(uav_ids)
        pairs = []
        for n, pair in enumerate(items):
            if not isinstance(pair, list | tuple) or len(pair) != 2:
                raise CommsError(f"edges[{n}]", "must be a pair [uav id, uav id]")
            for end in pair:
                if not isinstance(end, str):
                    raise CommsError(f"edges[{n}]", f"a UAV id must be a string, got {end!r}"[:80])
                if end not in known:
                    raise CommsError(f"edges[{n}]", f"unknown UAV id {end!r}"[:80])
            if pair[0] == pair[1]:
                raise CommsError(f"edges[{n}]", f"links {pair[0]!r} to itself")
            pairs.append((str(pair[0]), str(pair[1])))
        edges = tuple(pairs)
    if graph == "edges" and not edges:
        problem = "empty" if "edges" in raw else "missing"
        raise CommsError("edges", f'{problem}: graph = "edges" needs at least one linked pair '
                         '(use graph = "complete" for every pair)')

    delay = base.delay
    if "delay" in raw:
        value = raw["delay"]
        if isinstance(value, list | tuple):
            if len(value) != 2:
                raise CommsError("delay", f"must be a number or [lo, hi], got {len(value)} "
                                 "entries")
            lo, hi = _number(value[0], "delay[0]"), _number(value[1], "delay[1]")
            if not 0 <= lo <= hi:
                raise CommsError("delay", f"must satisfy 0 <= lo <= hi, got [{lo:g}, {hi:g}]")
            delay = (lo, hi)
        else:
            delay = _number(value, "delay")
            if delay < 0:
                raise CommsError("delay", f"must be >= 0, got {value}")

    loss = base.loss
    if "loss" in raw:
        loss = _number(raw["loss"], "loss")
        if not 0 <= loss < 1:
            raise CommsError("loss", f"must be in [0, 1), got {raw['loss']}")

    timeout = base.timeout
    if "timeout" in raw:
        timeout = _number(raw["timeout"], "timeout")
        if timeout <= 0:
            raise CommsError("timeout", f"must be positive, got {raw['timeout']}")
    return Comms(graph=str(graph), radius=radius, edges=edges, delay=delay, loss=loss,
                 timeout=timeout)
