"""Following a whole mission: every UAV's flight, its metrics, and the reports.

Metrics (computed on the full-rate track, before any subsampling):

* cross-track error: signed distance from each simulated point to the planned path, by a
  nearest-point search in a `PathTable` (0.25 m samples refined by projection onto the sample
  intervals) restricted to arc lengths within ``window`` of the scheduled point s = V t, so a
  path that passes near itself is never measured against the wrong part. Max and RMS over the
  planned flight, 0 <= t <= length / V (the tail flown past the end is left out).
* heading error: the wrapped difference between the UAV heading and the path tangent at that
  nearest point; max and RMS likewise.
* saturation share: the fraction of controller commands with |omega| on the Eq. 5 bound.
* simulated arrival at a target: the time of closest approach of the track to the target point
  (the end of that leg), interpolated within the integration step by projecting the target on
  the chord between consecutive track points; the search for leg k runs between the midpoints
  of the planned arrival times before and after it. The arrival counts only if the closest
  approach is within ``capture_radius`` (default 5 m); otherwise the target is missed (None).
* obstacle hit: any simulated point strictly inside a raw obstacle (margin 0, the scenario's
  safety margin not applied); leaving the region is reported apart.
* real-time factor: simulated seconds per wall second. ``real_time_factor`` is the mission's
  (the longest flight divided by the wall time to simulate all UAVs one after the other on one
  core); ``uav_real_time_factor`` sums the UAVs' flight times instead.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..geometry import PHPath, World
from ..scenario import Scenario, ScenarioError, scenario_from_dict
from .controllers import Controller, NMPCController, PurePursuitController
from .simulate import DEFAULT_TAIL, Track, simulate

DEFAULT_CAPTURE_RADIUS = 5.0
# Rows per UAV in tracks_json: enough for a smooth figure, small enough for a result file.
DEFAULT_MAX_ROWS = 2000
CONTROLLERS = ("nmpc", "pure-pursuit")


@dataclass(frozen=True)
class Leg:
    """One planned leg of a UAV: the target it ends at, its path and its planned arrival."""

    target: str
    path: PHPath
    planned_arrival: float | None = None


@dataclass
class UavFollow:
    """One UAV's simulated flight and its metrics (module doc)."""

    uav: str
    track: Track
    targets: list[str]
    planned_arrivals: list[float]
    arrivals: list[float | None]
    miss_distances: list[float | None]
    cross_track_max: float
    cross_track_rms: float
    heading_error_max: float
    heading_error_rms: float
    saturation_share: float
    obstacle_hit: bool
    left_region: bool

    def summary_json(self) -> dict[str, Any]:
        return {
            "flight_time": self.track.duration,
            "cross_track_max": self.cross_track_max,
            "cross_track_rms": self.cross_track_rms,
            "heading_error_max": self.heading_error_max,
            "heading_error_rms": self.heading_error_rms,
            "saturation_share": self.saturation_share,
            "arrivals": dict(zip(self.targets, self.arrivals, strict=True)),
            "planned_arrivals": dict(zip(self.targets, self.planned_arrivals, strict=True)),
            "miss_distances": dict(zip(self.targets, self.miss_distances, strict=True)),
            "obstacle_hit": self.obstacle_hit,
            "left_region": self.left_region,
            "wall_time": self.track.wall_time,
            "cpu_time": self.track.cpu_time,
            "real_time_factor": self.track.real_time_factor,
            "controller_stats": dict(self.track.controller_stats),
        }


@dataclass
class TargetFollow:
    """A coalition's simulated arrivals: ``members`` {uav: time or None}, ``planned`` likewise."""

    target: str
    members: dict[str, float | None]
    planned: dict[str, float]

    @property
    def arrived(self) -> bool:
        return all(t is not None for t in self.members.values())

    @property
    def spread(self) -> float | None:
        if not self.arrived:
            return None
        times = [t for t in self.members.values() if t is not None]
        return max(times) - min(times)

    @property
    def planned_spread(self) -> float:
        return max(self.planned.values()) - min(self.planned.values())

    def summary_json(self) -> dict[str, Any]:
        return {"members": dict(self.members), "planned": dict(self.planned),
                "spread": self.spread, "planned_spread": self.planned_spread,
                "arrived": self.arrived}


@dataclass
class FollowReport:
    """All UAVs of a mission flown by one controller."""

    controller: str
    uavs: dict[str, UavFollow]
    targets: dict[str, TargetFollow]
    settings: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0
    cpu_time: float = 0.0

    @property
    def max_cross_track(self) -> float:
        return max((u.cross_track_max for u in self.uavs.values()), default=0.0)

    @property
    def max_spread(self) -> float | None:
        spreads = [t.spread for t in self.targets.values()]
        if any(s is None for s in spreads):
            return None
        return max((s for s in spreads if s is not None), default=0.0)

    @property
    def obstacle_hit(self) -> bool:
        return any(u.obstacle_hit for u in self.uavs.values())

    @property
    def max_arrival_error(self) -> float | None:
        """Largest |simulated - planned| arrival over all legs (None if a target was missed)."""
        errors = [None if a is None else abs(a - p) for u in self.uavs.values()
                  for a, p in zip(u.arrivals, u.planned_arrivals, strict=True)]
        if any(e is None for e in errors):
            return None
        return max((e for e in errors if e is not None), default=0.0)

    @property
    def mission_time(self) -> float:
        return max((u.track.duration for u in self.uavs.values()), default=0.0)

    @property
    def real_time_factor(self) -> float:
        return self.mission_time / max(self.wall_time, 1e-12)

    @property
    def cpu_real_time_factor(self) -> float:
        """As `real_time_factor`, on processor time (insensitive to other loads)."""
        return self.mission_time / max(self.cpu_time, 1e-12)

    @property
    def uav_real_time_factor(self) -> float:
        flown = sum(u.track.duration for u in self.uavs.values())
        return flown / max(self.wall_time, 1e-12)

    def tracks_json(self, max_rows: int = DEFAULT_MAX_ROWS) -> dict[str, list[list[float]]]:
        """{uav id: [[t, x, y, phi, omega], ...]}, every k-th row (k chosen so at most
        ``max_rows`` rows remain) plus the last one."""
        if max_rows < 2:
            raise ValueError(f"max_rows must be at least 2, got {max_rows}")
        out: dict[str, list[list[float]]] = {}
        for uav_id, uav in self.uavs.items():
            rows = uav.track.rows()
            stride = math.ceil(len(rows) / (max_rows - 1))
            keep = np.unique(np.append(np.arange(0, len(rows), stride), len(rows) - 1))
            out[uav_id] = np.round(rows[keep], 5).tolist()
        return out

    def summary_json(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "settings": dict(self.settings),
            "uavs": {k: u.summary_json() for k, u in self.uavs.items()},
            "targets": {k: t.summary_json() for k, t in self.targets.items()},
            "mission": {
                "max_cross_track": self.max_cross_track,
                "max_heading_error": max((u.heading_error_max for u in self.uavs.values()),
                                         default=0.0),
                "max_saturation_share": max((u.saturation_share for u in self.uavs.values()),
                                            default=0.0),
                "max_spread": self.max_spread,
                "max_arrival_error": self.max_arrival_error,
                "all_arrived": all(t.arrived for t in self.targets.values()),
                "obstacle_hit": self.obstacle_hit,
                "left_region": any(u.left_region for u in self.uavs.values()),
                "mission_time": self.mission_time,
                "wall_time": self.wall_time,
                "cpu_time": self.cpu_time,
                "real_time_factor": self.real_time_factor,
                "cpu_real_time_factor": self.cpu_real_time_factor,
                "uav_real_time_factor": self.uav_real_time_factor,
            },
        }


def make_controller(controller: str | Controller) -> Controller:
    """A controller instance from its name (``nmpc``, ``pure-pursuit``) or the instance itself."""
    if not isinstance(controller, str):
        return controller
    if controller == "nmpc":
        return NMPCController()
    if controller == "pure-pursuit":
        return PurePursuitController()
    raise ValueError(f"unknown controller {controller!r}; choose from {', '.join(CONTROLLERS)}")


def closest_approach(t: np.ndarray, xy: np.ndarray, goal: Sequence[float], lo: float,
                     hi: float) -> tuple[float | None, float | None]:
    """When a track (times ``t``, points ``xy``) came nearest ``goal`` between lo and hi,
    interpolated on the chord of two rows by projecting the goal onto it, and how near; (None,
    None) with fewer than two rows in the window."""
    rows = np.flatnonzero((t >= lo) & (t <= hi))
    if rows.size < 2:
        return None, None
    a, b = xy[rows[:-1]], xy[rows[1:]]
    chord = b - a
    u = np.clip(np.sum((np.asarray(goal) - a) * chord, axis=1)
                / np.maximum(np.sum(chord * chord, axis=1), 1e-300), 0.0, 1.0)
    dist = np.hypot(*(a + u[:, None] * chord - np.asarray(goal)).T)
    best = int(np.argmin(dist))
    when = t[rows[best]] + u[best] * (t[rows[best + 1]] - t[rows[best]])
    return float(when), float(dist[best])


def _arrivals(track: Track, planned: Sequence[float], targets_xy: np.ndarray,
              capture_radius: float) -> tuple[list[float | None], list[float | None]]:
    """Closest approach to each target inside its time window (module doc)."""
    bounds = [0.0, *planned, math.inf]
    arrivals: list[float | None] = []
    misses: list[float | None] = []
    for k, goal in enumerate(targets_xy):
        lo = 0.5 * (bounds[k] + bounds[k + 1]) if k > 0 else 0.0
        hi = 0.5 * (bounds[k + 1] + bounds[k + 2])
        when, dist = closest_approach(track.t, track.state[:, :2], goal, lo, hi)
        misses.append(dist)
        arrivals.append(when if dist is not None and dist <= capture_radius else None)
    return arrivals, misses


def evaluate_track(uav_id: str, track: Track, legs: Sequence[Leg], world: World | None,
                   capture_radius: float = DEFAULT_CAPTURE_RADIUS) -> UavFollow:
    """The metrics of one simulated flight against its planned legs (module doc)."""
    table, speed = track.table, track.speed
    flight = track.t <= table.length / speed + 1e-9
    window = 100.0 + 2.0 * speed / track.omega_max
    dist, _, foot_heading = table.project(track.state[flight, :2], speed * track.t[flight],
                                          window)
    heading_err = np.abs(np.angle(np.exp(1j * (track.state[flight, 2] - foot_heading))))
    planned = [leg.planned_arrival if leg.planned_arrival is not None else float(end / speed)
               for leg, end in zip(legs, table.leg_ends, strict=True)]
    goals = np.array([leg.path.end_pose()[:2] for leg in legs])
    arrivals, misses = _arrivals(track, planned, goals, capture_radius)
    hit = left = False
    if world is not None:
        hit = bool(np.any(world.collides(track.state[:, :2], respect_region=False)))
        if world.region is not None:
            xmin, ymin, xmax, ymax = world.region
            x, y = track.state[:, 0], track.state[:, 1]
            left = bool(np.any((x < xmin) | (x > xmax) | (y < ymin) | (y > ymax)))
    return UavFollow(
        uav=uav_id, track=track, targets=[leg.target for leg in legs],
        planned_arrivals=[float(p) for p in planned], arrivals=arrivals, miss_distances=misses,
        cross_track_max=float(np.max(np.abs(dist))),
        cross_track_rms=float(np.sqrt(np.mean(dist**2))),
        heading_error_max=float(np.max(heading_err)),
        heading_error_rms=float(np.sqrt(np.mean(heading_err**2))),
        saturation_share=float(np.mean(track.saturated)) if track.saturated.size else 0.0,
        obstacle_hit=hit, left_region=left)


def _fly(job: tuple[Any, ...]) -> Track:
    """One UAV's flight (a process-pool task)."""
    paths, speed, radius, controller, initial_state, dt, tail = job
    return simulate(paths, speed, radius, controller, initial_state=initial_state, dt=dt,
                    tail=tail)


def follow_legs(scenario: Scenario, legs: Mapping[str, Sequence[Leg]],
                controller: str | Controller = "nmpc", *, dt: float = 0.05,
                capture_radius: float = DEFAULT_CAPTURE_RADIUS,
                tail: float = DEFAULT_TAIL, jobs: int = 1) -> FollowReport:
    """Fly every UAV of ``legs`` ({uav id: legs in flight order}) from its start pose at t = 0.

    The UAVs are independent: with ``jobs > 1`` they are flown in that many worker processes
    (same results; the controller is pickled to each worker, an NMPC rebuilding its NLP there),
    spawned by :func:`missionopt.parallel.spawn_pool`: they never outlive this process, and an
    interrupt stops them at once.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    ctrl = make_controller(controller)
    world = World.from_scenario(scenario, margin=0.0)
    unknown = sorted(set(legs) - {u.id for u in scenario.uavs})
    if unknown:
        raise ScenarioError("result", "paths", f"UAVs not in the scenario: {', '.join(unknown)}")
    flying = [(uav, list(legs[uav.id])) for uav in scenario.uavs if legs.get(uav.id)]
    tasks = [([leg.path for leg in flight], uav.speed, uav.min_turn_radius, ctrl,
              [*uav.position, uav.heading], dt, tail) for uav, flight in flying]
    tic, cpu = time.perf_counter(), time.process_time()
    if jobs > 1 and len(tasks) > 1:
        from ..parallel import spawn_pool

        with spawn_pool(min(jobs, len(tasks))) as pool:
            tracks = list(pool.map(_fly, tasks))
        worker_cpu = sum(track.cpu_time for track in tracks)
    else:
        tracks = [_fly(task) for task in tasks]
        worker_cpu = 0.0
    uavs = {uav.id: evaluate_track(uav.id, track, flight, world, capture_radius)
            for (uav, flight), track in zip(flying, tracks, strict=True)}
    wall, cpu = time.perf_counter() - tic, time.process_time() - cpu + worker_cpu
    targets: dict[str, TargetFollow] = {}
    for target in scenario.targets:
        members = {u: f.arrivals[f.targets.index(target.id)]
                   for u, f in uavs.items() if target.id in f.targets}
        if members:
            planned = {u: f.planned_arrivals[f.targets.index(target.id)]
                       for u, f in uavs.items() if target.id in f.targets}
            targets[target.id] = TargetFollow(target.id, members, planned)
    settings: dict[str, Any] = {"dt": dt, "control_dt": ctrl.dt,
                                "capture_radius": capture_radius, "tail": tail,
                                "table_ds": next(iter(uavs.values())).track.table.ds
                                if uavs else None}
    if isinstance(ctrl, NMPCController):
        settings["horizon"] = ctrl.horizon
    return FollowReport(ctrl.name, uavs, targets, settings, wall, cpu)


def follow_mission(mission: Any, controller: str | Controller = "nmpc",
                   **options: Any) -> FollowReport:
    """Follow a `MissionPlan`'s coalition paths (each UAV's legs in its sequence order)."""
    problem, allocation = mission.problem, mission.allocation
    legs: dict[str, list[Leg]] = {}
    for i, uav_id in enumerate(problem.uav_ids):
        for j in allocation.sequences[i]:
            plan = mission.coalition_plans.get(j)
            if plan is None or i not in plan.paths:
                continue
            legs.setdefault(uav_id, []).append(
                Leg(problem.target_ids[j], plan.paths[i], float(plan.arrival_times[i])))
    return follow_legs(mission.scenario, legs, controller, **options)


def _legs_from_result(result: Mapping[str, Any], source: str) -> dict[str, list[Leg]]:
    paths = result.get("paths")
    if not isinstance(paths, Mapping) or not any(
            isinstance(e, Mapping) and e.get("legs") for e in paths.values()):
        raise ScenarioError(source, "paths",
                            "no planned paths to follow (solve with a path planner)")
    legs: dict[str, list[Leg]] = {}
    for uav_id, entry in paths.items():
        for k, leg in enumerate(entry.get("legs") or []):
            where = f"paths.{uav_id}.legs[{k}]"
            try:
                path = PHPath.from_list(leg["segments"])
                target = str(leg["target"])
                arrival = leg.get("arrival_time")
                planned = None if arrival is None else float(arrival)
            except (KeyError, TypeError, ValueError) as exc:
                raise ScenarioError(source, where, f"not a planned leg ({exc})") from None
            legs.setdefault(str(uav_id), []).append(Leg(target, path, planned))
    return legs


def follow_result(result: Mapping[str, Any], scenario: Scenario | None = None,
                  controller: str | Controller = "nmpc", source: str = "result",
                  **options: Any) -> FollowReport:
    """Follow the paths of a result document (``missionopt solve --json``); the scenario
    defaults to the one embedded in it. ``source`` names the document in error messages."""
    if scenario is None:
        if "scenario" not in result:
            raise ScenarioError(source, "scenario", "no embedded scenario; pass one")
        scenario = scenario_from_dict(result["scenario"], source=source)
    return follow_legs(scenario, _legs_from_result(result, source), controller, **options)


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _fmt_ms(value: float | None) -> str:
    """Milliseconds with three significant digits (spreads range from microseconds up)."""
    return "-" if value is None else f"{value * 1000:.3g}"


def follow_summary(report: FollowReport) -> str:
    """A readable table of the report."""
    s = report.settings
    lines = [f"path following: {report.controller} (RK4 dt {s.get('dt')} s, control every "
             f"{s.get('control_dt')} s" + (f", horizon {s['horizon']}" if "horizon" in s else "")
             + ")",
             f"{'UAV':<8}{'flight s':>9}{'xte max m':>11}{'xte rms m':>11}{'head max':>10}"
             f"{'head rms':>10}{'sat %':>7}{'RTF':>8}"]
    for uav_id, u in report.uavs.items():
        lines.append(f"{uav_id:<8}{u.track.duration:>9.1f}{u.cross_track_max:>11.3f}"
                     f"{u.cross_track_rms:>11.3f}{u.heading_error_max:>10.4f}"
                     f"{u.heading_error_rms:>10.4f}{100 * u.saturation_share:>7.1f}"
                     f"{u.track.real_time_factor:>8.1f}")
    lines.append(f"{'target':<8}{'spread ms':>10}{'planned ms':>11}  simulated arrivals s")
    for target_id, t in report.targets.items():
        times = ", ".join(f"{u} {_fmt(v)}" for u, v in t.members.items())
        lines.append(f"{target_id:<8}{_fmt_ms(t.spread):>10}"
                     f"{_fmt_ms(t.planned_spread):>11}  {times}")
    missed = [f"{u}->{tg}" for u, f in report.uavs.items()
              for tg, a in zip(f.targets, f.arrivals, strict=True) if a is None]
    lines.append(f"mission: max cross-track {report.max_cross_track:.3f} m, max spread "
                 f"{_fmt_ms(report.max_spread)} ms, max arrival error "
                 f"{_fmt_ms(report.max_arrival_error)} ms, obstacle hit "
                 f"{'YES' if report.obstacle_hit else 'no'}, real-time factor "
                 f"{report.real_time_factor:.1f} (on CPU time {report.cpu_real_time_factor:.1f}; "
                 f"{report.uav_real_time_factor:.1f} UAV-s per s)"
                 + (f", missed: {', '.join(missed)}" if missed else ""))
    return "\n".join(lines)
