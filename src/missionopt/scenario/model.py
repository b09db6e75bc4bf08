"""The scenario model: frozen, typed records of UAVs, targets, obstacles and parameters.

Units are SI throughout: metres, seconds, radians (x axis = 0, counter-clockwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .comms import Comms

Point = tuple[float, float]


@dataclass(frozen=True, slots=True)
class UAV:
    """One UAV: initial pose, carried resources and performance limits."""

    id: str
    position: Point
    heading: float
    resources: tuple[int, ...]
    speed: float = 50.0
    min_turn_radius: float = 50.0
    max_range: float = 1e9

    @property
    def max_curvature(self) -> float:
        return 1.0 / self.min_turn_radius


@dataclass(frozen=True, slots=True)
class Target:
    """One stationary target: resource requirement and initial value (Eqs. 1-2).

    ``entry_sector`` optionally limits the arrival heading to ``[lo, hi]`` radians. The time
    window ``[earliest, latest]`` (s) bounds the coalition's arrival, and its members stay
    ``service`` s at the target before flying on (``docs/model.md``).
    """

    id: str
    position: Point
    requirement: tuple[int, ...]
    value: float
    entry_sector: tuple[float, float] | None = None
    earliest: float = 0.0
    latest: float = math.inf
    service: float = 0.0

    @property
    def has_window(self) -> bool:
        return self.earliest > 0.0 or self.latest < math.inf


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A polygon (``vertices``) or a circle (``center`` and ``radius``)."""

    vertices: tuple[Point, ...] | None = None
    center: Point | None = None
    radius: float | None = None
    id: str | None = None

    @property
    def is_circle(self) -> bool:
        return self.center is not None

    def shape(self, margin: float = 0.0):  # -> shapely.Geometry
        """The obstacle as a shapely geometry, grown by ``margin`` metres."""
        import shapely

        if self.is_circle:
            assert self.center is not None and self.radius is not None
            return shapely.Point(self.center).buffer(self.radius + margin, quad_segs=32)
        polygon = shapely.Polygon(self.vertices)
        return polygon.buffer(margin, join_style="mitre") if margin > 0 else polygon

    def planning_shape(self, margin: float, circle_sides: int = 32):  # -> shapely.Polygon
        """The shape paths are planned around: :meth:`shape` grown by ``margin``, a circle
        replaced by the regular polygon of ``circle_sides`` edges circumscribing it (a
        polyline through its corners stays outside the true circle)."""
        import shapely

        if not self.is_circle:
            return self.shape(margin)
        assert self.center is not None and self.radius is not None
        angles = 2.0 * np.pi * (np.arange(circle_sides) + 0.5) / circle_sides
        unit = np.column_stack([np.cos(angles), np.sin(angles)]) / math.cos(math.pi / circle_sides)
        return shapely.Polygon(np.asarray(self.center) + (self.radius + margin) * unit)


@dataclass(frozen=True, slots=True)
class Params:
    """Mission parameters (Table 3 and the settled points of the brief).

    ``length_unit`` is the number of metres per cost unit of path length in Eq. 6;
    ``safety_margin`` inflates every obstacle for path planning.
    """

    beta: float = 0.05
    w1: float = 0.8
    w2: float = 0.2
    length_unit: float = 1000.0
    smooth_weight: float = 0.8
    serve_all: bool = True
    safety_margin: float = 10.0


RULE_KINDS = ("precedence", "forbid", "require", "max_coalition", "max_targets")


@dataclass(frozen=True, slots=True)
class Rule:
    """One ``[[constraints]]`` entry, by ids (``docs/scenario-format.md``, Constraints).

    ``precedence``: ``after`` is reached at least ``gap`` s after ``before``, and serving
    ``after`` requires serving ``before``. ``forbid``: ``uav`` never serves ``target`` (no
    target: serves nothing). ``require``: ``uav`` is a member of ``target``'s coalition.
    ``max_coalition``: at most ``size`` members (at ``target``, or every target).
    ``max_targets``: ``uav`` (or every UAV) serves at most ``count`` targets.
    """

    kind: str
    before: str | None = None
    after: str | None = None
    gap: float = 0.0
    uav: str | None = None
    target: str | None = None
    size: int | None = None
    count: int | None = None


@dataclass(frozen=True, slots=True)
class Geo:
    """Where a scenario's local metre frame lies on the Earth (``[geo]``, ``docs/real-world.md``).

    ``origin`` is the frame's origin as WGS84 (latitude, longitude) in degrees; the frame is the
    transverse Mercator centred there (:mod:`missionopt.geo`), x east and y north. UAV k (in
    file order) flies at ``altitude + k * layer`` metres above its home position.
    """

    origin: tuple[float, float]
    altitude: float
    layer: float = 0.0

    def uav_altitude(self, index: int) -> float:
        return self.altitude + index * self.layer


EVENT_KINDS = ("uav_lost", "target_appears", "target_removed", "target_moves", "target_value",
               "obstacle_appears", "speed_change", "target_window")


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happens ``t`` seconds into the flight (``docs/dynamic.md``).

    ``kind`` is one of :data:`EVENT_KINDS`; the fields it needs are set, the rest are None:
    ``uav`` (uav_lost, speed_change), ``target`` (the id; target_appears also carries the
    full record in ``new_target``), ``position`` (target_moves), ``value`` (target_value),
    ``obstacle`` (obstacle_appears), ``speed`` (speed_change), ``earliest`` and/or ``latest``
    (target_window: the target's new time window; a bound not given stays as it was).
    """

    t: float
    kind: str
    uav: str | None = None
    target: str | None = None
    new_target: Target | None = None
    position: Point | None = None
    value: float | None = None
    obstacle: Obstacle | None = None
    speed: float | None = None
    earliest: float | None = None
    latest: float | None = None


@dataclass(frozen=True, slots=True)
class Scenario:
    """A complete mission-planning instance."""

    name: str
    params: Params
    region: tuple[float, float, float, float]
    uavs: tuple[UAV, ...]
    targets: tuple[Target, ...]
    obstacles: tuple[Obstacle, ...] = ()
    description: str = ""
    meta: tuple[tuple[str, str], ...] = field(default=())
    comms: Comms | None = None  # the [comms] table, for the decentralised negotiation
    events: tuple[Event, ...] = ()  # in the order they apply: by time, then as written
    constraints: tuple[Rule, ...] = ()  # the [[constraints]] rules, as written
    geo: Geo | None = None  # the [geo] table: the frame's place on the Earth, UAV altitudes

    def uav(self, uav_id: str) -> UAV:
        for uav in self.uavs:
            if uav.id == uav_id:
                return uav
        raise KeyError(uav_id)

    def target(self, target_id: str) -> Target:
        for target in self.targets:
            if target.id == target_id:
                return target
        raise KeyError(target_id)

    def total_resources(self) -> np.ndarray:
        return np.sum([u.resources for u in self.uavs], axis=0, dtype=np.int64)

    def total_requirement(self) -> np.ndarray:
        return np.sum([t.requirement for t in self.targets], axis=0, dtype=np.int64)
