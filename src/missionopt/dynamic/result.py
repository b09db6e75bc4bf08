"""A flown dynamic mission: what was achieved, the hindsight plan, and the result document."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..allocation import UnsupportedModel
from ..jsonsafe import finite
from ..pipeline import SolveInputError, SolveOptions, plan
from ..registry import NO_PLANNER, PLANNERS
from ..scenario import UAV, Event, Obstacle, Scenario, Target, write_atomic
from ..scenario.io import MAX_VALUE
from .engine import TRACKING, Engine, FlightError

# Kinds a static plan made at t = 0 can know exactly when they happen after the start: a lost
# UAV is a UAV whose range ends where it is lost, a pop-up target one known from t = 0 (valid
# while the plan reaches it no earlier than it appears).
_FORESEEABLE = frozenset({"uav_lost", "target_appears"})
# Instances up to this size also get the MILP's hindsight plan.
_MILP_SIZE = (6, 6)


@dataclass
class DynamicResult:
    """The simulated flight (``simulate_mission``): the initial plan, events, replans,
    tracks and ``achieved``."""

    engine: Engine
    tracks: dict[str, np.ndarray]
    achieved: dict[str, Any]

    @property
    def initial(self):  # -> MissionPlan
        assert self.engine.initial is not None
        return self.engine.initial

    def to_json(self) -> dict[str, Any]:
        doc = self.initial.to_json()
        doc["events"] = list(self.engine.applied)
        doc["replans"] = [r.to_json() for r in self.engine.replans]
        doc["tracks"] = {u: np.round(rows, 5).tolist() for u, rows in self.tracks.items()}
        doc["tracking"] = self.engine.tracking
        doc["flown"] = self.flown_json()
        doc["achieved"] = self.achieved
        return doc

    def flown_json(self) -> dict[str, Any]:
        """What was flown, shaped as a solve result (``coalitions``, ``sequences``,
        ``arrival_times``, ``paths``), so the mission figures draw it; a leg an event cut
        short has ``cut`` true."""
        engine = self.engine
        paths = {}
        for uav, route in engine.state.routes.items():
            legs = [{"target": p.target, "segments": p.path.to_list(), "length": p.length,
                     "t0": p.t0, "arrival_time": p.t1, "speed": p.speed, "cut": p.cut,
                     "planned_at": p.planned_at}
                    for p in route]
            paths[uav] = {"legs": legs, "length": float(sum(leg["length"] for leg in legs))}
        served = self.achieved["targets"]
        return {"coalitions": {t: list(v["members"]) for t, v in served.items()},
                "sequences": engine.sequences(),
                "arrival_times": {t: v["time"] for t, v in served.items()},
                "paths": paths}

    def write_json(self, path: str | os.PathLike[str]) -> None:
        write_atomic(path, json.dumps(finite(self.to_json()), indent=1) + "\n")


def simulate_mission(scenario: Scenario, options: SolveOptions | None = None, *,
                     tracking: str = "replay", clairvoyant: bool = True) -> DynamicResult:
    """Plan ``scenario`` at t = 0, fly it, replan at each of its events (``docs/dynamic.md``).

    ``tracking``: ``replay`` (the plan's exact kinematics) or ``nmpc`` (the following
    layer's controller). ``clairvoyant``: also plan with all events known in advance, for
    ``achieved.clairvoyant_utility`` and ``regret``. A replan that cannot be made raises
    :class:`FlightError`, whose ``partial`` is the result of the flight until then.
    """
    if options is not None and not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a SolveOptions, e.g. SolveOptions(allocator="
                        f"'negotiation'), got {type(options).__name__} {options!r:.40}")
    options = options or SolveOptions()
    if options.planner == NO_PLANNER:
        raise SolveInputError("simulate flies planned paths: choose a path planner "
                              f"({', '.join(PLANNERS.builtin)}), not none")
    if tracking not in TRACKING:
        raise SolveInputError(f"unknown tracking {tracking!r} (one of {', '.join(TRACKING)})")
    engine = Engine(scenario, replace(options, follow=False), tracking)
    try:
        engine.run()
    except FlightError as exc:
        tracks = engine.tracks()
        achieved = _achieved(engine, tracks)
        achieved.update(clairvoyant_utility=None, regret=None,
                        clairvoyant_notes=[f"the flight stopped at t = {exc.t:g} s"],
                        stopped={"t": exc.t, "problem": exc.problem})
        exc.partial = DynamicResult(engine, tracks, achieved)
        raise
    tracks = engine.tracks()
    achieved = _achieved(engine, tracks)
    best, notes = (None, ["not asked for"]) if not clairvoyant else _clairvoyant(scenario,
                                                                                options)
    achieved["clairvoyant_utility"] = best
    achieved["clairvoyant_notes"] = notes
    achieved["regret"] = None if best is None else best - achieved["utility"]
    return DynamicResult(engine, tracks, achieved)


def _achieved(engine: Engine, tracks: dict[str, np.ndarray]) -> dict[str, Any]:
    state = engine.state
    targets: dict[str, Any] = {}
    unserved = dict(state.reasons)
    utility = 0.0
    for tid, arrivals in engine.arrivals(tracks).items():
        members = list(state.served[tid].members)
        if any(t is None for t in arrivals.values()):
            missed = [u for u, t in arrivals.items() if t is None]
            unserved[tid] = (f"{', '.join(missed)} passed farther than "
                             f"{engine.capture_radius:g} m from it")
            continue
        times = [float(t) for t in arrivals.values() if t is not None]
        flown = {u: state.flown(u, float(arrivals[u] or 0.0)) for u in members}
        term = state.term(tid, members, max(times), flown)
        utility += term
        targets[tid] = {"arrivals": arrivals, "spread": max(times) - min(times),
                        "members": members, "time": max(times), "utility": term,
                        "consumption": {u: list(c) for u, c in
                                        state.served[tid].consumption.items()}}
    for tid in state.appeared:
        if tid not in targets and tid not in unserved:
            unserved[tid] = "not served"
    spreads = [t["spread"] for t in targets.values()]
    return {"targets": targets, "unserved": dict(sorted(unserved.items())),
            "utility": float(utility), "max_spread": max(spreads, default=0.0),
            "replans": len(engine.replans),
            "replan_runtime": float(sum(r.runtime for r in engine.replans)),
            "max_replan_runtime": max((r.runtime for r in engine.replans), default=0.0),
            "lost": dict(state.lost)}


def apply_event(uavs: dict[str, UAV], targets: dict[str, Target], obstacles: list[Obstacle],
                event: Event) -> None:
    """Change the records as ``event`` does (a lost UAV is removed)."""
    if event.kind == "uav_lost":
        uavs.pop(event.uav or "", None)
    elif event.kind == "speed_change":
        uavs[event.uav or ""] = replace(uavs[event.uav or ""], speed=float(event.speed or 1.0))
    elif event.kind == "target_appears" and event.new_target is not None:
        targets[event.new_target.id] = event.new_target
    elif event.kind == "target_removed":
        targets.pop(event.target or "", None)
    elif event.kind == "target_moves":
        targets[event.target or ""] = replace(targets[event.target or ""],
                                              position=event.position)
    elif event.kind == "target_value":
        targets[event.target or ""] = replace(targets[event.target or ""],
                                              value=float(event.value or 0.0))
    elif event.kind == "obstacle_appears" and event.obstacle is not None:
        obstacles.append(event.obstacle)
    elif event.kind == "target_window" and (event.target or "") in targets:
        old = targets[event.target or ""]
        targets[old.id] = replace(
            old, earliest=old.earliest if event.earliest is None else float(event.earliest),
            latest=old.latest if event.latest is None else float(event.latest))


def scenario_at(scenario: Scenario, t: float, *, keep_lost: bool = True) -> Scenario:
    """The mission as it stands at time t: the events up to t applied (lost UAVs kept at
    their start when ``keep_lost``, for drawing)."""
    uavs = {u.id: u for u in scenario.uavs}
    targets = {x.id: x for x in scenario.targets}
    obstacles = list(scenario.obstacles)
    for event in scenario.events:
        if event.t <= t and not (keep_lost and event.kind == "uav_lost"):
            apply_event(uavs, targets, obstacles, event)
    return replace(scenario, uavs=tuple(uavs.values()), targets=tuple(targets.values()),
                   obstacles=tuple(obstacles), events=())


def hindsight_scenario(scenario: Scenario) -> tuple[Scenario | None, str]:
    """The mission with its events known at t = 0, or None (and why) when a static plan
    cannot represent them: lost UAVs keep the range they fly before they are lost, pop-up
    targets are there from the start with their value at t = 0 (so that it decays to the
    given value when they appear)."""
    beta = scenario.params.beta
    uavs = {u.id: u for u in scenario.uavs}
    targets = {t.id: t for t in scenario.targets}
    obstacles = list(scenario.obstacles)
    for event in scenario.events:
        if event.t > 0 and event.kind not in _FORESEEABLE:
            return None, (f"a {event.kind} event after the start cannot be known by a plan "
                          "made at t = 0")
        if event.kind == "uav_lost" and event.t > 0:
            u = uavs[event.uav or ""]
            uavs[u.id] = replace(u, max_range=min(u.max_range, u.speed * event.t))
        elif event.kind == "target_appears" and event.new_target is not None:
            t = event.new_target
            if t.value > 0 and math.log(t.value) + beta * event.t > math.log(MAX_VALUE):
                return None, (f"pop-up {t.id} would be worth more than {MAX_VALUE:g} at t = 0 "
                              f"(its value {t.value:g} grown by e^(beta t) for t = "
                              f"{event.t:g} s)")
            targets[t.id] = replace(t, value=t.value * math.exp(beta * event.t))
        else:
            apply_event(uavs, targets, obstacles, event)
    if not uavs or not targets:
        return None, "no UAV or no target is left with the events known"
    return replace(scenario, uavs=tuple(uavs.values()), targets=tuple(targets.values()),
                   obstacles=tuple(obstacles), events=(),
                   params=replace(scenario.params, serve_all=False)), ""


def released_utility(mission: Any, release: dict[str, float]) -> tuple[float, list[str]]:
    """Eq. 6 of a plan flown so that no coalition arrives before its target appears
    (``release``: target id -> time) nor before the model allows (windows, services,
    precedence waits): its members hold (flying) until then, and their later targets shift.
    Also the UAVs whose range that breaks (the utility then means nothing)."""
    from ..allocation import term_utility
    from ..pipeline import flight_order, planned_problem

    problem = planned_problem(mission.problem, mission.allocation, mission.coalition_plans)
    allocation = mission.allocation
    times: dict[int, float] = {}
    for j in flight_order(allocation, mission.planned.arrival_times, problem.waits):
        ready = []
        for i in allocation.coalitions[j]:
            seq = allocation.sequences[i]
            k = seq.index(j)
            previous = seq[k - 1] if k else None
            ready.append(problem.ready_time(i, previous, times[previous] if k else 0.0, j))
        if problem.timed:  # windows and precedence waits delay it as in the evaluator
            ready += [float(problem.earliest[j]), *(times[a] + gap for a, b, gap in problem.waits
                                                    if b == j and a in times)]
        times[j] = max(release.get(problem.target_ids[j], 0.0), *ready)
    broken = [problem.uav_ids[i] for i, seq in enumerate(allocation.sequences)
              if seq and problem.speed[i] * (times[seq[-1]] + float(problem.service[seq[-1]]))
              > problem.max_range[i] * (1 + 1e-9)]
    return float(sum(term_utility(problem, j, t, allocation.coalitions[j])
                     for j, t in times.items())), broken


def _clairvoyant(scenario: Scenario, options: SolveOptions) -> tuple[float | None, list[str]]:
    """The best planned utility of the chosen allocator (and, on small instances, the MILP)
    on the hindsight scenario, flown with the pop-ups' release times; None where that is not
    meaningful (the notes say why). A plan that uses a UAV lost before a pop-up appears to
    serve it early cannot wait for it: the plan is made again without that UAV (a valid plan
    that knew the events, so still a fair reference, if no longer the best one)."""
    if not scenario.events:
        return None, ["no events"]
    hindsight, why = hindsight_scenario(scenario)
    if hindsight is None:
        return None, [why]
    appears = {e.target: e.t for e in scenario.events if e.kind == "target_appears"}
    lost = {e.uav for e in scenario.events if e.kind == "uav_lost"}
    allocators = [options.allocator]
    if len(hindsight.uavs) <= _MILP_SIZE[0] and len(hindsight.targets) <= _MILP_SIZE[1]:
        allocators.append("milp")
    best: float | None = None
    notes = []
    for name in dict.fromkeys(allocators):
        world, left_out = hindsight, []
        while True:
            try:
                # The user's allocator options are its own; the MILP takes its defaults.
                own = options.allocator_options if name == options.allocator else {}
                mission = plan(world, replace(options, allocator=name, follow=False,
                                              allocator_options=own))
            except (SolveInputError, UnsupportedModel) as exc:  # e.g. the MILP on rules
                notes.append(f"{name}: {exc}")
                break
            if mission.planned is None or mission.planned.utility is None or mission.failed:
                notes.append(f"{name}: no feasible hindsight plan")
                break
            utility, broken = released_utility(mission, appears)
            if broken and set(broken) <= lost and len(world.uavs) > len(broken):
                left_out += broken
                world = replace(world, uavs=tuple(u for u in world.uavs if u.id not in broken))
                continue
            if broken:
                notes.append(f"{name}: its plan cannot wait for the pop-up targets within "
                             f"the range of {', '.join(broken)}")
                break
            notes.append(f"{name}: {utility:.4f}" + (f" (without {', '.join(left_out)}, "
                                                    "lost before the pop-ups they would serve)"
                                                    if left_out else ""))
            best = utility if best is None else max(best, utility)
            break
    return best, notes


def summary_text(result: DynamicResult) -> str:
    """What ``missionopt simulate`` prints after the initial plan's summary."""
    a = result.achieved
    lines = ["", f"flight ({result.engine.tracking}): {len(result.engine.applied)} events, "
             f"{a['replans']} replans"]
    for r in result.engine.replans:
        changes = "; ".join(f"{k} {', '.join(v)}" for k, v in r.policy.items() if v)
        lines.append(f"  t = {r.t:g} s  {r.trigger}: {changes or 'nothing to change'} "
                     f"(planned utility {r.planned_utility:.3f}, {r.runtime:.2f} s)")
        lines.extend(f"    note: {n}" for n in r.notes)
    lines.append("achieved:")
    for tid, t in a["targets"].items():
        lines.append(f"  {tid}: {', '.join(t['members'])} at {t['time']:.3f} s, spread "
                     f"{t['spread'] * 1000:.3g} ms")
    for tid, why in a["unserved"].items():
        lines.append(f"  {tid}: unserved ({why})")
    clairvoyant = a["clairvoyant_utility"]
    lines.append(f"utility achieved {a['utility']:.3f}, clairvoyant "
                 + ("n/a" if clairvoyant is None else f"{clairvoyant:.3f}")
                 + ("" if a["regret"] is None else f", regret {a['regret']:.3f}")
                 + f"; replanning {a['replan_runtime']:.2f} s in all")
    if clairvoyant is None:
        lines.append(f"clairvoyant: {'; '.join(a['clairvoyant_notes'])}")
    return "\n".join(lines)
