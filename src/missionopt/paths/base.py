"""The path layer's one interface: leg queries, estimates, coalition plans, and registries.

An *estimator* answers "how long is a flyable, obstacle-free path from this pose to that
target?" (the paper's Section 4.2); a *coalition planner* builds paths for all members of a
coalition that arrive at their target at the same time (Section 4.3).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .. import registry
from ..budget import UNLIMITED, Budget
from ..geometry import PHPath, World


@dataclass(frozen=True)
class LegQuery:
    """One leg: from a pose to a goal point. ``goal_sector`` limits the arrival heading to
    ``[lo, hi]`` radians; None leaves it free. ``smooth_weight`` is w of Eq. 25."""

    start: tuple[float, float]
    start_heading: float
    goal: tuple[float, float]
    min_turn_radius: float
    goal_sector: tuple[float, float] | None = None
    smooth_weight: float = 0.8


@dataclass
class LegEstimate:
    """An estimator's answer. ``path`` is None for estimators without one (straight,
    visgraph gives a polyline in ``info["waypoints"]``). ``feasible`` says whether the path
    meets the curvature and clearance constraints; ``status`` names how it was obtained
    (e.g. ``optimal``, ``fallback-pso``, ``penalised``)."""

    length: float
    path: PHPath | None = None
    arrival_heading: float | None = None
    cost: float | None = None
    feasible: bool = True
    status: str = "ok"
    info: dict[str, Any] = field(default_factory=dict)


class Estimator(Protocol):
    """``estimate_many`` answers a batch of queries in one world; ``seed`` makes it
    reproducible (each query gets its own stream spawned from the seed)."""

    name: str

    def estimate_many(self, queries: Sequence[LegQuery], world: World,
                      seed: int | None = None) -> list[LegEstimate]: ...


@dataclass(frozen=True)
class MemberState:
    """A coalition member about to fly to the target: its current pose (start, or previous
    target's arrival pose), the planned length flown so far ``length_before`` (L_before of
    Eq. 29: with service times, V times the moment it leaves its previous target, so the
    loiter while serving counts as flown), its speed and turning radius."""

    uav: int
    position: tuple[float, float]
    heading: float
    length_before: float
    speed: float
    min_turn_radius: float


@dataclass
class CoalitionPlan:
    """Paths into one target for every member. ``arrival_times[uav]`` = (L_before + leg
    length) / V; ``spread`` = max - min arrival time. A coalition that could not be
    synchronised has ``synchronised = False`` and says why in ``message``."""

    target: int
    paths: dict[int, PHPath]
    leg_lengths: dict[int, float]
    arrival_times: dict[int, float]
    arrival_headings: dict[int, float]
    spread: float
    feasible: bool
    synchronised: bool
    status: str
    message: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def arrival_time(self) -> float:
        return max(self.arrival_times.values())


class CoalitionPlanner(Protocol):
    """Plans simultaneous-arrival paths for a coalition into ``goal``. ``not_before`` (s, on
    the members' clock (L_before + L) / V) is the earliest common arrival allowed: a target's
    window, or a precedence's wait; the pipeline passes it only when it is above 0, so a
    planner for the paper's model alone need not take it. ``budget`` is the coalition's share
    of the solve's (:class:`missionopt.budget.Budget`): stop once it has expired."""

    name: str

    def plan(self, target: int, goal: tuple[float, float], members: Sequence[MemberState],
             world: World, *, goal_sector: tuple[float, float] | None = None,
             smooth_weight: float = 0.8, seed: int | None = None,
             budget: Budget = UNLIMITED, not_before: float = 0.0) -> CoalitionPlan: ...


# Planner is the name the registries and the top-level package use.
Planner = CoalitionPlanner

def register_estimator(name: str, factory: Callable[..., Estimator] | None = None,
                       **capabilities: Any) -> Any:
    """Register a factory ``(**options) -> Estimator`` under ``name`` (decorator or call).
    Capabilities (see :class:`missionopt.registry.Registration`): ``table``,
    ``time_budget``, ``freespace``, ``limits``, ``options`` (default: read off the factory's
    parameters), ``doc``."""
    return registry.registrar(registry.ESTIMATORS, name, factory, capabilities)


def register_planner(name: str, factory: Callable[..., CoalitionPlanner] | None = None,
                     **capabilities: Any) -> Any:
    """Register a factory ``(**options) -> CoalitionPlanner`` under ``name`` (decorator or
    call). Capabilities: ``backup`` (the planner tried when this one finds no flyable paths;
    default none), ``limits``, ``options``, ``doc``."""
    return registry.registrar(registry.PLANNERS, name, factory, capabilities)


def check_members(members: Sequence[MemberState]) -> None:
    """The planners' common precondition: at least one member, each UAV once."""
    if not members:
        raise ValueError("a coalition needs at least one member")
    if len({m.uav for m in members}) != len(members):
        raise ValueError("coalition members must have distinct uav ids")


def spawn_seeds(seed: int | None, count: int) -> list[int]:
    """Independent, reproducible integer seeds for ``count`` sub-problems."""
    sequence = np.random.SeedSequence(seed)
    return [int(child.generate_state(1)[0]) for child in sequence.spawn(count)]
