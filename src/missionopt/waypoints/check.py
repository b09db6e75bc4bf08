"""Flying the written waypoints, to measure how far they keep the plan.

Each UAV flies under L1 guidance (:mod:`.l1`) with the unicycle model of the following layer
(Eq. 4, RK4, dt 0.05 s) at its speed and turn limit, from its start pose at t = 0; then each
coalition's arrival spread and each UAV's worst distance from its planned PH path.

The UAVs fly the waypoints at the constant planned speed and nothing else: they arrive together
only because the planned paths have equal flight times, and the polyline and the guidance
shorten or lengthen each path a little. The check passes when every coalition's spread is at
most :data:`SPREAD_BOUND` and every target is reached.

Measurements follow the UAV's own progress, not the schedule (a waypoint flight keeps no
clock): the guidance's reference point lies L1 ahead along the path, so the UAV is near arc
length ``progress - L1``. The distance from the planned path is the nearest point of the curve
within ``L1 + 50 m`` of that place (a path looping over itself is not measured against another
lap), while the UAV is on the path (up to its end). The arrival at a target is the closest
approach to it while the UAV is within ``L1 + 50 m`` of the target's arc length, interpolated
inside the integration step; it counts within the capture radius (5 m), as for
``missionopt follow``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..follow.reference import PathTable
from ..follow.report import DEFAULT_CAPTURE_RADIUS, TargetFollow, closest_approach
from ..follow.simulate import simulate
from ..geometry import World
from .l1 import L1Guidance
from .mission import Mission, UavMission

SPREAD_BOUND = 1.0  # s
WINDOW_MARGIN = 50.0  # m added to L1 around the UAV's estimated place on its path
# The flight lasts the planned flight time plus this share of it plus TAIL, so a UAV that is
# slower along its waypoints than planned still reaches its last target.
SLACK, TAIL = 0.1, 5.0


@dataclass
class UavCheck:
    uav: str
    l1: float
    worst_distance: float
    targets: list[str]
    planned: list[float]
    arrivals: list[float | None]
    misses: list[float | None]
    obstacle_hit: bool
    waypoints: int
    track: np.ndarray = field(repr=False)  # (n, 3): t, x, y


@dataclass
class CheckReport:
    uavs: dict[str, UavCheck]
    targets: dict[str, TargetFollow]
    bound: float = SPREAD_BOUND

    @property
    def max_spread(self) -> float | None:
        spreads = [t.spread for t in self.targets.values()]
        return None if any(s is None for s in spreads) else max(
            (s for s in spreads if s is not None), default=0.0)

    @property
    def passed(self) -> bool:
        spread = self.max_spread
        return spread is not None and spread <= self.bound


def fly_uav(uav: UavMission, world: World | None, l1_distance: float | None = None,
            capture_radius: float = DEFAULT_CAPTURE_RADIUS) -> UavCheck:
    """One UAV's flight along its waypoints and its measurements (module doc)."""
    paths = [leg.path for leg in uav.legs]
    table = PathTable.from_paths(paths)
    guidance = L1Guidance(uav.xy, l1_distance, vertex_s=uav.polyline.s)
    planned_time = table.length / uav.speed
    track = simulate(table, uav.speed, uav.min_turn_radius, guidance,
                     initial_state=[*uav.start, uav.heading],
                     duration=planned_time * (1.0 + SLACK) + TAIL)
    l1 = float(track.controller_stats["l1_distance"])
    command_t = guidance.dt * np.arange(len(guidance.progress))
    place = np.interp(track.t, command_t, guidance.progress) - l1
    window = l1 + WINDOW_MARGIN
    xy = track.state[:, :2]
    on_path = place <= table.length
    dist, _, _ = table.project(xy[on_path], np.clip(place[on_path], 0.0, None), window)
    arrivals: list[float | None] = []
    misses: list[float | None] = []
    for leg_end, leg in zip(table.leg_ends, uav.legs, strict=True):
        near = np.flatnonzero(np.abs(place - leg_end) <= window)
        when = miss = None
        if near.size:
            goal = leg.path.segments[-1].end_point
            when, miss = closest_approach(track.t, xy, goal, float(track.t[near[0]]),
                                          float(track.t[near[-1]]))
        misses.append(miss)
        arrivals.append(when if miss is not None and miss <= capture_radius else None)
    # Past the end of its path the UAV flies on straight (the tail): not part of the mission.
    hit = world is not None and bool(np.any(world.collides(xy[on_path], respect_region=False)))
    return UavCheck(uav=uav.uav, l1=l1, worst_distance=float(np.max(np.abs(dist))),
                    targets=list(uav.targets), planned=list(uav.arrivals), arrivals=arrivals,
                    misses=misses, obstacle_hit=hit, waypoints=len(uav.xy),
                    track=np.column_stack([track.t, xy]))


def check_mission(mission: Mission, l1_distance: float | None = None) -> CheckReport:
    """Fly every UAV of ``mission`` along its waypoints (module doc)."""
    world = World.from_scenario(mission.scenario, margin=0.0)
    uavs = {uav.uav: fly_uav(uav, world, l1_distance) for uav in mission.uavs}
    targets: dict[str, TargetFollow] = {}
    for target in mission.targets:
        members = {u: c.arrivals[c.targets.index(target.id)]
                   for u, c in uavs.items() if target.id in c.targets}
        if members:
            planned = {u: c.planned[c.targets.index(target.id)]
                       for u, c in uavs.items() if target.id in c.targets}
            targets[target.id] = TargetFollow(target.id, members, planned)
    return CheckReport(uavs, targets)


def _fmt(value: float | None, digits: int = 3) -> str:
    return "missed" if value is None else f"{value:.{digits}f}"


def check_summary(report: CheckReport) -> str:
    lines = ["check: the waypoints flown under L1 guidance (Park, Deyst and How 2004) with "
             "the unicycle model (RK4, dt 0.05 s) at each UAV's speed and turn limit",
             f"{'UAV':<12}{'L1 m':>7}{'worst distance from planned path m':>36}"
             f"{'obstacle':>10}"]
    for uav_id, u in report.uavs.items():
        lines.append(f"{uav_id:<12}{u.l1:>7.1f}{u.worst_distance:>36.3f}"
                     f"{'HIT' if u.obstacle_hit else 'clear':>10}")
    lines.append(f"{'target':<12}{'spread s':>10}{'planned s':>11}  arrivals s (planned)")
    for target_id, t in report.targets.items():
        times = ", ".join(f"{u} {_fmt(v, 2)} ({t.planned[u]:.2f})"
                          for u, v in t.members.items())
        lines.append(f"{target_id:<12}{_fmt(t.spread):>10}{t.planned_spread:>11.3f}  {times}")
    spread = report.max_spread
    verdict = "pass" if report.passed else "FAIL"
    lines.append(f"check: {verdict}: max arrival spread {_fmt(spread)} s "
                 f"(bound {report.bound:g} s)"
                 + ("" if spread is not None else ", a target was not reached")
                 + (", a track enters an obstacle" if any(u.obstacle_hit for u in
                                                          report.uavs.values()) else ""))
    return "\n".join(lines)
