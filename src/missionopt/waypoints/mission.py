"""A result as a geographic mission, ready for the file writers.

Each UAV's sampled waypoints in latitude, longitude and altitude, its planned legs, and the
targets and obstacles.

The frame comes from the scenario's ``[geo]`` table, or from an origin given for a result of a
metre scenario (at :data:`DEFAULT_ALTITUDE`, one layer for all). Coordinates are rounded to
1e-7 degree, the precision of MAVLink's integer mission items, once, here: every writer and
the check use the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..follow.report import Leg
from ..geo import LocalFrame, projection_string
from ..geometry import PHPath
from ..scenario import Geo, Scenario, ScenarioError
from .sampling import Polyline, sample_legs

DEFAULT_ALTITUDE = 100.0  # m above home, for a metre scenario placed with an origin
DIGITS = 7  # decimal places of written degrees
CIRCLE_SIDES = 64  # vertices of a circle drawn as a polygon (KML and GeoJSON have no circles)


@dataclass(frozen=True)
class UavMission:
    """One UAV's waypoints: ``latlon`` (n, 2) degrees, ``xy`` (n, 2) the same points in the frame
    (from the rounded degrees), ``times`` (n,) planned seconds at each, ``targets`` the target
    each leg ends at, with ``target_index`` its vertex."""

    uav: str
    speed: float
    min_turn_radius: float
    altitude: float
    start: tuple[float, float]
    heading: float
    latlon: np.ndarray
    xy: np.ndarray
    times: np.ndarray
    targets: tuple[str, ...]
    target_index: tuple[int, ...]
    arrivals: tuple[float, ...]
    legs: tuple[Leg, ...]
    polyline: Polyline


@dataclass(frozen=True)
class TargetInfo:
    id: str
    latlon: tuple[float, float]
    value: float
    coalition: tuple[str, ...]
    arrival: float | None


@dataclass(frozen=True)
class ObstacleInfo:
    """``ring`` the outline in degrees (a circle as a polygon); ``center`` and ``radius`` for a
    circle."""

    id: str
    ring: tuple[tuple[float, float], ...]
    center: tuple[float, float] | None = None
    radius: float | None = None


@dataclass(frozen=True)
class Mission:
    name: str
    source: str
    geo: Geo
    tolerance: float
    uavs: tuple[UavMission, ...]
    targets: tuple[TargetInfo, ...]
    obstacles: tuple[ObstacleInfo, ...]
    scenario: Scenario
    idle: tuple[str, ...]  # UAVs without a path (they stay at base)

    @property
    def frame(self) -> LocalFrame:
        return LocalFrame(self.geo.origin)

    @property
    def projection(self) -> str:
        return projection_string(self.geo.origin)

    def metadata(self) -> dict[str, Any]:
        """What every file records about where its numbers come from."""
        return {"generator": "missionopt waypoints", "result": self.source,
                "scenario": self.name, "tolerance_m": self.tolerance,
                "origin": list(self.geo.origin), "projection": self.projection,
                "base_altitude_m": self.geo.altitude, "layer_m": self.geo.layer}


def _rounded(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    return np.column_stack([np.round(lat, DIGITS), np.round(lon, DIGITS)])


def build_mission(result: Mapping[str, Any], scenario: Scenario, source: str,
                  tolerance: float, origin: tuple[float, float] | None = None) -> Mission:
    """The mission of a result document (``missionopt solve --json``) and its scenario.

    ``origin`` places a metre scenario on the Earth; a geographic scenario's own ``[geo]``
    is used otherwise (giving both is refused, as is giving neither)."""
    if scenario.geo is not None and origin is not None:
        raise ScenarioError(source, "scenario.geo", f"the scenario is already geographic "
                            f"(origin {list(scenario.geo.origin)}); drop --origin")
    if scenario.geo is None and origin is None:
        raise ScenarioError(source, "scenario", "the scenario is in metres without [geo]: "
                            "give --origin LAT,LON to place it")
    geo = scenario.geo or Geo(origin=origin, altitude=DEFAULT_ALTITUDE)  # type: ignore[arg-type]
    frame = LocalFrame(geo.origin)
    paths = result.get("paths") or {}
    if not any(isinstance(e, Mapping) and e.get("legs") for e in paths.values()):
        raise ScenarioError(source, "paths", "no planned paths to turn into waypoints (solve "
                            "with a path planner)")
    uavs, idle = [], []
    for index, uav in enumerate(scenario.uavs):
        entry = paths.get(uav.id) or {}
        legs = [Leg(str(leg["target"]), PHPath.from_list(leg["segments"]),
                    float(leg["arrival_time"])) for leg in entry.get("legs") or []]
        if not legs:
            idle.append(uav.id)
            continue
        polyline = sample_legs([leg.path for leg in legs], tolerance)
        lat, lon = frame.to_latlon(polyline.xy[:, 0], polyline.xy[:, 1])
        latlon = _rounded(lat, lon)
        x, y = frame.to_local(latlon[:, 0], latlon[:, 1])
        uavs.append(UavMission(
            uav=uav.id, speed=uav.speed, min_turn_radius=uav.min_turn_radius,
            altitude=geo.uav_altitude(index), start=uav.position, heading=uav.heading,
            latlon=latlon,
            xy=np.column_stack([x, y]), times=polyline.s / uav.speed,
            targets=tuple(leg.target for leg in legs), target_index=polyline.leg_ends,
            arrivals=tuple(leg.planned_arrival or 0.0 for leg in legs), legs=tuple(legs),
            polyline=polyline))
    planned = (result.get("planned") or {}).get("arrival_times") or result.get(
        "arrival_times") or {}
    coalitions = result.get("coalitions") or {}
    targets = []
    for target in scenario.targets:
        lat, lon = frame.to_latlon(*target.position)
        arrival = planned.get(target.id)
        targets.append(TargetInfo(target.id, (round(float(lat), DIGITS),
                                              round(float(lon), DIGITS)), target.value,
                                  tuple(coalitions.get(target.id) or ()),
                                  None if arrival is None else float(arrival)))
    obstacles = []
    for n, obstacle in enumerate(scenario.obstacles):
        ident = obstacle.id or f"obstacle-{n + 1}"
        if obstacle.is_circle:
            assert obstacle.center is not None and obstacle.radius is not None
            angles = 2.0 * math.pi * np.arange(CIRCLE_SIDES) / CIRCLE_SIDES
            ring_xy = np.asarray(obstacle.center) + obstacle.radius * np.column_stack(
                [np.cos(angles), np.sin(angles)])
            clat, clon = frame.to_latlon(*obstacle.center)
            center: tuple[float, float] | None = (round(float(clat), DIGITS),
                                                  round(float(clon), DIGITS))
        else:
            ring_xy = np.asarray(obstacle.vertices, dtype=float)
            center = None
        lat, lon = frame.to_latlon(ring_xy[:, 0], ring_xy[:, 1])
        ring = tuple((float(a), float(b)) for a, b in _rounded(lat, lon))
        obstacles.append(ObstacleInfo(ident, ring, center, obstacle.radius))
    return Mission(name=scenario.name, source=source, geo=geo, tolerance=tolerance,
                   uavs=tuple(uavs), targets=tuple(targets), obstacles=tuple(obstacles),
                   scenario=scenario, idle=tuple(idle))
