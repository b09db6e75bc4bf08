"""Flying the written waypoints: each UAV under L1 guidance (:mod:`.l1`) with the unicycle
model of the following layer (Eq. 4, RK4, dt 0.05 s) at its speed and turn limit, from its
start pose at t = 0; then each coalition's arrival spread and each UAV's worst distance from
its planned PH path, measured as ``missionopt follow`` measures them.

The UAVs fly the waypoints at the constant planned speed and nothing else: they arrive together
only because the planned paths have equal flight times, and the polyline and the guidance
shorten or lengthen each path a little. The check passes when every coalition's spread is at
most :data:`SPREAD_BOUND` and every target is reached (closest approach within the capture
radius).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..follow.report import TargetFollow, UavFollow, evaluate_track
from ..follow.simulate import simulate
from ..geometry import World
from .l1 import L1Guidance
from .mission import Mission

SPREAD_BOUND = 1.0  # s


@dataclass
class CheckReport:
    uavs: dict[str, UavFollow]
    targets: dict[str, TargetFollow]
    l1: dict[str, float]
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


def check_mission(mission: Mission, l1_distance: float | None = None) -> CheckReport:
    """Fly every UAV of ``mission`` along its waypoints (module doc)."""
    world = World.from_scenario(mission.scenario, margin=0.0)
    uavs: dict[str, UavFollow] = {}
    l1: dict[str, float] = {}
    for uav in mission.uavs:
        guidance = L1Guidance(uav.xy, l1_distance)
        track = simulate([leg.path for leg in uav.legs], uav.speed, uav.min_turn_radius,
                         guidance, initial_state=[*uav.start, uav.heading])
        uavs[uav.uav] = evaluate_track(uav.uav, track, uav.legs, world)
        l1[uav.uav] = float(track.controller_stats["l1_distance"])
    targets: dict[str, TargetFollow] = {}
    for target in mission.targets:
        members = {u: f.arrivals[f.targets.index(target.id)]
                   for u, f in uavs.items() if target.id in f.targets}
        if members:
            planned = {u: f.planned_arrivals[f.targets.index(target.id)]
                       for u, f in uavs.items() if target.id in f.targets}
            targets[target.id] = TargetFollow(target.id, members, planned)
    return CheckReport(uavs, targets, l1)


def _fmt(value: float | None, digits: int = 3) -> str:
    return "missed" if value is None else f"{value:.{digits}f}"


def check_summary(report: CheckReport) -> str:
    lines = ["check: the waypoints flown under L1 guidance (Park, Deyst and How 2004) with "
             "the unicycle model (RK4, dt 0.05 s) at each UAV's speed and turn limit",
             f"{'UAV':<12}{'L1 m':>7}{'worst distance from planned path m':>36}"
             f"{'obstacle':>10}"]
    for uav_id, u in report.uavs.items():
        lines.append(f"{uav_id:<12}{report.l1[uav_id]:>7.1f}{u.cross_track_max:>36.3f}"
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
