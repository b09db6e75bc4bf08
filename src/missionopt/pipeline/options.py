"""How to solve: a solve's options, their checks before any work, the errors of bad input."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..limits import SizeLimitError, check_obstacles, check_size
from ..registry import (
    ALLOCATORS,
    ESTIMATORS,
    NO_PLANNER,
    PLANNERS,
    Registration,
    backup_planner,
    planner_registration,
)
from ..scenario import Scenario


class SolveInputError(ValueError):
    """The solve cannot start: an unknown method name or an instance beyond a solver's
    documented size limit. Raised before any work is done."""


class SolveSizeError(SolveInputError, SizeLimitError):
    """The instance is beyond a documented size limit (``missionopt.limits``)."""


class ScenarioGeometryError(SolveInputError):
    """The scenario is valid, but its geometry rules out the path-based methods asked for
    (a UAV or target within an obstacle's safety margin, a UAV walled off from a target).
    ``field`` names the scenario field (``""`` when the problem names its own records)."""

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}" if field else problem)


def check_clearance(scenario: Scenario) -> None:
    """Every UAV and target outside the obstacles inflated by the safety margin: the paths
    layer can neither start nor end a path inside one. Every target where a UAV can turn:
    not so deep in a corner of the region that every path through it leaves the region."""
    from ..geometry import World

    world = World.from_scenario(scenario)
    radius = min(u.min_turn_radius for u in scenario.uavs)
    xy = np.array([t.position for t in scenario.targets], dtype=float)
    excess = world.corner_excess(xy, radius)
    if (excess > 1e-9).any():
        n = int(np.argmax(excess))
        raise ScenarioGeometryError(
            f"targets[{n}].position",
            f"{tuple(xy[n].tolist())} lies {excess[n]:.1f} m too deep in a corner of the region: "
            f"every path through it leaves the region (the smallest turning radius, "
            f"{radius:g} m, needs it within the circle of that radius touching both walls; "
            "move it or use --estimator straight --planner none)")
    if not scenario.obstacles:
        return
    import shapely

    margin = scenario.params.safety_margin
    shapes = [o.shape() for o in scenario.obstacles]
    for key, records in (("uavs", scenario.uavs), ("targets", scenario.targets)):
        xy = np.array([r.position for r in records], dtype=float)
        inside = world.collides(xy, respect_region=False)
        if inside.any():
            n = int(np.argmax(inside))
            k = int(np.argmin(shapely.distance(shapes, shapely.Point(xy[n]))))
            raise ScenarioGeometryError(
                f"{key}[{n}].position",
                f"{tuple(xy[n].tolist())} lies within the safety margin ({margin:g} m, "
                f"params.safety_margin) of obstacles[{k}]: no flyable path can start or end "
                "there (move it or use --estimator straight --planner none)")


def check_option_values(options: SolveOptions) -> None:
    """``TypeError`` for an option of the wrong type, ``SolveInputError`` for a bad value
    (the CLI's flags are checked the same way)."""
    if not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a SolveOptions, got {type(options).__name__}")
    for name in ("estimator", "allocator", "planner"):
        if not isinstance(getattr(options, name), str):
            raise TypeError(f"SolveOptions.{name} must be a name (str), got "
                            f"{type(getattr(options, name)).__name__}")
    for name, value, kinds in (("seed", options.seed, "an int >= 0 or None"),
                               ("jobs", options.jobs, "an int >= 1")):
        if value is None and name == "seed":
            continue
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise TypeError(f"SolveOptions.{name} must be {kinds}, got {type(value).__name__}")
    if options.seed is not None and options.seed < 0:
        raise SolveInputError(f"seed must be >= 0, got {options.seed}")
    if options.jobs < 1:
        raise SolveInputError(f"jobs must be at least 1, got {options.jobs}")
    limit = options.time_limit
    if limit is not None:
        if isinstance(limit, bool) or not isinstance(limit, int | float):
            raise TypeError(f"SolveOptions.time_limit must be seconds (a number) or None, got "
                            f"{type(limit).__name__}")
        if not (math.isfinite(limit) and limit > 0):
            raise SolveInputError(f"time_limit must be a finite number of seconds > 0 (None for "
                                  f"no limit), got {limit}")
    if not isinstance(options.follow, bool):
        raise TypeError(f"SolveOptions.follow must be a bool, got {type(options.follow).__name__}")
    if options.follow and options.planner == NO_PLANNER:
        raise SolveInputError("follow needs planned paths to fly: choose a --planner "
                              f"({', '.join(PLANNERS.builtin)}), not none")
    if not isinstance(options.allocator_options, Mapping):
        raise TypeError("SolveOptions.allocator_options must be a mapping, got "
                        f"{type(options.allocator_options).__name__}")


@dataclass(frozen=True)
class Stages:
    """The registrations of a solve's estimator, allocator and planner (None: no planner)."""

    estimator: Registration
    allocator: Registration
    planner: Registration | None

    @classmethod
    def of(cls, options: SolveOptions) -> Stages:
        return cls(ESTIMATORS.get(options.estimator), ALLOCATORS.get(options.allocator),
                   planner_registration(options.planner))


def check_options(scenario: Scenario, options: SolveOptions) -> None:
    """Refuse unknown method names, options outside their solver's schema and oversized
    instances up front."""
    check_option_values(options)
    try:
        stages = Stages.of(options)
        stages.allocator.check_options(options.allocator_options)
        stages.estimator.check_options(options.estimator_options)
        if stages.planner is not None:
            stages.planner.check_options(options.planner_options)
        elif options.planner_options:
            raise ValueError("planner options given, but --planner is none")
        backup_planner(options.planner)
        check_size(scenario, options.allocator, options.estimator, options.planner)
        if stages.estimator.table is None or stages.planner is not None:
            check_obstacles(scenario)
    except SizeLimitError as exc:
        raise SolveSizeError(str(exc)) from None
    except ValueError as exc:
        raise SolveInputError(str(exc)) from None
    if stages.estimator.table is None or stages.planner is not None:
        check_clearance(scenario)


@dataclass(frozen=True)
class SolveOptions:
    """How to solve: which estimator, allocator and planner, with what seed and budget.
    ``planner = "none"`` scores the plan on estimated lengths only."""

    estimator: str = "ph-pso"
    allocator: str = "negotiation"
    planner: str = "cpso"
    seed: int | None = 0
    time_limit: float | None = None
    follow: bool = False
    allocator_options: Mapping[str, Any] = field(default_factory=dict)
    jobs: int = 1  # worker processes for the leg table (the same table for any number)
    estimator_options: Mapping[str, Any] = field(default_factory=dict)
    planner_options: Mapping[str, Any] = field(default_factory=dict)
    # Legs on demand and the free-space table (docs/paths.md); False (or the environment
    # variable MISSIONOPT_FAST_LEGS=0) estimates the eager table of every leg up front.
    fast_legs: bool = True


def fast_legs_enabled(options: SolveOptions) -> bool:
    """Whether the solve uses legs on demand and the free-space table (``fast_legs``, unless
    the environment sets MISSIONOPT_FAST_LEGS=0 to measure the eager path beside it)."""
    return options.fast_legs and os.environ.get("MISSIONOPT_FAST_LEGS", "1") != "0"


def check_start_lengths(scenario: Scenario, start_lengths: Any) -> None:
    """Refuse ``start_lengths`` that are not {uav id: metres >= 0} for the scenario's UAVs:
    ValueError naming the key (TypeError for a value that is not a mapping)."""
    if start_lengths is None:
        return
    if not isinstance(start_lengths, Mapping):
        raise TypeError(f"start_lengths must map UAV ids to metres, got "
                        f"{type(start_lengths).__name__}")
    known = {u.id for u in scenario.uavs}
    for key, value in start_lengths.items():
        if key not in known:
            raise ValueError(f"start_lengths[{key!r}]: no UAV {key!r} in the scenario "
                             f"(UAVs: {', '.join(sorted(known))})")
        if (isinstance(value, bool) or not isinstance(value, int | float | np.integer
                                                      | np.floating)
                or not math.isfinite(value) or value < 0):
            raise ValueError(f"start_lengths[{key!r}]: must be a finite number of metres "
                             f">= 0, got {value!r}")
