"""The replanning engine: fly the t = 0 plan, and at each event replan from the state then.

The policy (``docs/dynamic.md``), applied at an event instant tau to the coalitions committed
but not yet arrived, in the order of their arrival times:

* target removed: the coalition is *dropped*;
* every member still flying, target in place, no member's speed changed, no new obstacle
  across a member's remaining path: *kept*, paths and arrival time untouched;
* a member lost (or freed by an earlier change of its own chain), the others' resources
  still covering the requirement: *repaired*, the others keep their synchronised paths;
  otherwise *released* to the residual problem;
* target moved, a member's speed changed or a new obstacle across a remaining path: the same
  members are *re-timed*: the planner plans them anew from their poses to a common arrival.

A member's commitments after one that was re-timed, released or dropped are released (its
pose and time at them would change). Then every open target (appeared, released, or left over)
and every UAV (free at the end of its kept commitments) go to the chosen allocator and planner
as a residual problem: UAVs at their poses then, with the resources and range they have left,
time measured from tau (a busy UAV counts its committed metres as flown before its first new
leg, ``plan(start_lengths=...)``), values discounted to tau, ``serve_all`` false.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..budget import Budget, stage_budget
from ..faults import check_coalition_plan, solver_call
from ..geometry import World
from ..limits import SizeLimitError
from ..pipeline import MissionPlan, SolveInputError, SolveOptions, plan
from ..pipeline.options import ScenarioGeometryError
from ..registry import backup_planner
from ..scenario import UAV, Event, Obstacle, Rule, Scenario, ScenarioError, Target
from ..scenario.io import unreachable_targets
from .flight import Piece

TRACKING = ("replay", "nmpc")
# The flight horizon, as a multiple of the time the slowest UAV (at its speed at t = 0) takes
# to fly the region's diagonal, and at least HORIZON_MIN seconds: no replan sends a UAV to
# arrive later, so a UAV slowed to a crawl costs neither holding loops for its partners nor
# track rows in proportion to the inverse of its speed.
HORIZON_CROSSINGS = 10.0
HORIZON_MIN = 3600.0


class FlightError(ValueError):
    """A replan met a state it cannot plan (input the checks on load could not rule out):
    ``t``, the ``events`` applied then, the ``problem``, and ``partial``, the result of the
    flight until t (set by ``simulate_mission``)."""

    def __init__(self, t: float, events: Sequence[Event], problem: str) -> None:
        self.t = t
        self.events = tuple(events)
        self.problem = problem
        self.partial: Any = None
        super().__init__(problem)


def flight_horizon(scenario: Scenario) -> float:
    """Seconds from t = 0 past which no replan schedules an arrival (``docs/dynamic.md``)."""
    xmin, ymin, xmax, ymax = scenario.region
    slowest = min(u.speed for u in scenario.uavs)
    return max(HORIZON_MIN, HORIZON_CROSSINGS * math.hypot(xmax - xmin, ymax - ymin) / slowest)


@dataclass
class Commitment:
    """A coalition on its way: members, what each gives, and the planned arrival."""

    target: str
    members: tuple[str, ...]
    consumption: dict[str, tuple[int, ...]]
    arrival: float


@dataclass
class Served:
    target: str
    members: tuple[str, ...]
    arrivals: dict[str, float]
    consumption: dict[str, tuple[int, ...]]

    @property
    def time(self) -> float:
        return max(self.arrivals.values())


@dataclass
class MissionState:
    """Everything true at an instant: who flies where, what is left, what is promised."""

    scenario: Scenario
    uavs: dict[str, UAV]  # flying UAVs, with their current speed
    lost: dict[str, float] = field(default_factory=dict)
    targets: dict[str, Target] = field(default_factory=dict)  # present, current position/value
    appeared: dict[str, float] = field(default_factory=dict)  # t_a of every target ever seen
    values: dict[str, float] = field(default_factory=dict)  # value of every target ever seen
    removed: dict[str, float] = field(default_factory=dict)
    obstacles: list[Obstacle] = field(default_factory=list)
    routes: dict[str, list[Piece]] = field(default_factory=dict)
    pending: dict[str, Commitment] = field(default_factory=dict)
    served: dict[str, Served] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)  # why a target is not served (now)

    @classmethod
    def initial(cls, scenario: Scenario) -> MissionState:
        return cls(scenario=scenario, uavs={u.id: u for u in scenario.uavs},
                   targets={t.id: t for t in scenario.targets},
                   appeared={t.id: 0.0 for t in scenario.targets},
                   values={t.id: t.value for t in scenario.targets},
                   obstacles=list(scenario.obstacles),
                   routes={u.id: [] for u in scenario.uavs})

    def current_scenario(self, uavs: Sequence[UAV], targets: Sequence[Target],
                         serve_all: bool) -> Scenario:
        s = self.scenario
        return Scenario(name=s.name, params=replace(s.params, serve_all=serve_all),
                        region=s.region, uavs=tuple(uavs), targets=tuple(targets),
                        obstacles=tuple(self.obstacles), description=s.description)

    def resources_left(self, uav: str) -> np.ndarray:
        """Carried minus given at served targets minus promised to pending coalitions."""
        left = np.array(self.scenario.uav(uav).resources, dtype=np.int64)
        for record in [*self.served.values(), *self.pending.values()]:
            if uav in record.consumption:
                left -= np.asarray(record.consumption[uav], dtype=np.int64)
        return left

    def service(self, target: str) -> float:
        """Seconds a coalition stays at ``target`` (its window's record as it stands)."""
        record = self.targets.get(target)
        if record is None:
            record = next((t for t in self.scenario.targets if t.id == target), None)
        return 0.0 if record is None else float(record.service)

    def flown(self, uav: str, until: float) -> float:
        """Metres of ``uav``'s route flown by time ``until``; members fly (loiter) while they
        serve a target, so a service counts too."""
        total = 0.0
        for piece in self.routes[uav]:
            if piece.t0 >= until:
                break
            total += piece.speed * (min(until, piece.t1) - piece.t0)
            service = self.service(piece.target) if not piece.cut else 0.0
            if service > 0 and until > piece.t1:
                total += piece.speed * (min(until, piece.t1 + service) - piece.t1)
        return total

    def rules_from(self, tau: float, uavs: Sequence[UAV], targets: Sequence[Target],
                   notes: list[str]) -> tuple[list[Target], tuple[Rule, ...]]:
        """The residual problem's windows and rules at tau (its time origin): windows shifted
        by tau (a target whose latest time has passed is left out, with its reason), each
        precedence whose ``before`` is served or committed turned into an earliest time of
        ``after`` (t_before + gap - tau), one whose ``before`` can no longer be served
        leaving ``after`` out, and the other rules kept where they name only UAVs and
        targets of the residual problem (``max_targets`` counts less what a UAV has served
        or committed to)."""
        uav_ids = {u.id for u in uavs}
        done = {**{t: s.time for t, s in self.served.items()},
                **{t: c.arrival for t, c in self.pending.items()}}
        shifted: dict[str, Target] = {}
        for t in targets:
            if t.latest < tau:
                self.reasons[t.id] = f"its latest arrival time {t.latest:g} s passed"
                continue
            shifted[t.id] = replace(t, earliest=max(0.0, t.earliest - tau),
                                    latest=t.latest - tau)
        rules: list[Rule] = []
        precedences = [r for r in self.scenario.constraints if r.kind == "precedence"]
        changed = True
        while changed:  # leaving out an ``after`` can leave out its own successors
            changed = False
            for r in precedences:
                if r.after in shifted and r.before not in shifted and r.before not in done:
                    self.reasons[r.after] = f"needs {r.before} served first, which can no " \
                                            "longer be"
                    del shifted[r.after]
                    changed = True
        for r in precedences:
            if r.after not in shifted:
                continue
            if r.before in done:
                t = shifted[r.after]
                wait = done[r.before] + r.gap - tau
                if wait > t.earliest:
                    if wait > t.latest:
                        self.reasons[r.after] = (f"must follow {r.before} by {r.gap:g} s, "
                                                 "after its latest arrival time")
                        del shifted[r.after]
                        continue
                    shifted[r.after] = replace(t, earliest=wait)
            else:
                rules.append(r)
        busy = {u: sum(u in record.members for record in [*self.served.values(),
                                                          *self.pending.values()])
                for u in uav_ids}
        capped: dict[str, int] = {}
        for r in self.scenario.constraints:
            if r.kind == "max_targets":
                for u in ([r.uav] if r.uav is not None else sorted(uav_ids)):
                    if u in uav_ids:
                        left = int(r.count or 0) - busy[u]
                        capped[u] = min(capped[u], left) if u in capped else left
        required: dict[str, int] = {}  # requires kept per UAV, within what it may still serve
        for r in self.scenario.constraints:
            if r.kind == "forbid" and r.uav in uav_ids and (r.target is None
                                                            or r.target in shifted):
                rules.append(r)
            elif r.kind == "require" and r.target in shifted:
                if r.uav in uav_ids and required.get(r.uav, 0) < capped.get(r.uav, len(shifted)):
                    required[r.uav] = required.get(r.uav, 0) + 1
                    rules.append(r)
                else:
                    notes.append(f"{r.target}: {r.uav} can no longer be a member, as a "
                                 "require rule asked")
            elif r.kind == "max_coalition" and (r.target is None or r.target in shifted):
                rules.append(r)
        for u, left in sorted(capped.items()):
            rules.append(Rule("max_targets", count=left, uav=u) if left >= 1
                         else Rule("forbid", uav=u))
        return list(shifted.values()), tuple(rules)

    def pose(self, uav: str, t: float) -> tuple[float, float, float]:
        """Where ``uav`` is at t on its route (holding at the end of its last piece)."""
        route = self.routes[uav]
        for piece in route:
            if piece.t0 - 1e-9 <= t <= piece.t1 + 1e-9:
                return piece.pose_at(t)
        before = [p for p in route if p.t1 <= t]
        if before:
            return before[-1].end_pose()
        start = self.scenario.uav(uav)
        return (*start.position, start.heading)

    def term(self, target: str, members: Sequence[str], arrival: float,
             flown: Mapping[str, float]) -> float:
        """Eq. 6's term of ``target`` reached at ``arrival`` by ``members`` having flown
        ``flown`` metres each: w1 value e^(-beta (t - t_a)) - w2 sum flown / length_unit."""
        p = self.scenario.params
        reward = p.w1 * self.values[target] * math.exp(-p.beta * (arrival - self.appeared[target]))
        return float(reward - p.w2 * sum(flown[i] for i in members) / p.length_unit)


@dataclass
class Replan:
    t: float
    trigger: str
    coalitions: dict[str, list[str]]
    sequences: dict[str, list[str]]
    runtime: float
    planned_utility: float
    policy: dict[str, list[str]]
    notes: list[str]

    def to_json(self) -> dict[str, Any]:
        return {"t": self.t, "trigger": self.trigger, "coalitions": self.coalitions,
                "sequences": self.sequences, "runtime": self.runtime,
                "planned_utility": self.planned_utility, "policy": self.policy,
                "notes": self.notes}


def _member_legs(mission: MissionPlan, offset: float, speeds: Mapping[str, float]
                 ) -> tuple[dict[str, list[Piece]], dict[str, Commitment]]:
    """A plan's coalitions as commitments and pieces, on the absolute clock (``offset`` is
    the plan's t = 0). A coalition is committed only if every member has a flyable path into
    it and all its members' earlier targets are committed too."""
    problem, allocation = mission.problem, mission.allocation
    plans = {j: p for j, p in mission.coalition_plans.items() if j not in mission.failed}
    ok = {j for j, p in plans.items() if set(allocation.coalitions[j]) <= set(p.paths)}
    while True:
        cut = set()
        for seq in allocation.sequences:
            broken = False
            for j in seq:
                broken = broken or j not in ok
                if broken:
                    cut.add(j)
        if not cut & ok:
            break
        ok -= cut
    pieces: dict[str, list[Piece]] = {}
    commitments: dict[str, Commitment] = {}
    for i, seq in enumerate(allocation.sequences):
        uav = problem.uav_ids[i]
        for j in seq:
            if j not in ok:
                break
            p = plans[j]
            speed = speeds[uav]
            t0 = offset + float(p.arrival_times[i]) - float(p.leg_lengths[i]) / speed
            pieces.setdefault(uav, []).append(Piece(p.paths[i], t0, speed, problem.target_ids[j],
                                                    planned_at=offset))
    for j in sorted(ok):
        tid = problem.target_ids[j]
        members = tuple(problem.uav_ids[i] for i in allocation.coalitions[j])
        consumption = {problem.uav_ids[i]: tuple(int(a) for a in c)
                       for i, c in allocation.consumption.get(j, {}).items()}
        arrival = max(next(pc.t1 for pc in pieces[u] if pc.arrives(tid)) for u in members)
        commitments[tid] = Commitment(tid, members, consumption, arrival)
    return pieces, commitments


def _cover(requirement: np.ndarray, members: Sequence[str], left: Mapping[str, np.ndarray],
           given: Mapping[str, tuple[int, ...]]) -> dict[str, tuple[int, ...]] | None:
    """What ``members`` give to a target needing ``requirement``: first what they gave
    before, then the shortfall from their spare resources (``left``: what each has beyond
    its other commitments); None if they cannot cover it."""
    out = {i: np.minimum(np.asarray(given.get(i, np.zeros_like(requirement)), dtype=np.int64),
                         requirement) for i in members}
    short = requirement - sum(out.values(), np.zeros_like(requirement))
    for i in members:
        spare = left[i] - out[i]
        extra = np.clip(np.minimum(spare, short), 0, None)
        out[i] = out[i] + extra
        short = short - extra
    if np.any(short > 0):
        return None
    return {i: tuple(int(a) for a in v) for i, v in out.items()}


def _trigger(events: Sequence[Event]) -> str:
    return ", ".join(
        f"{e.kind} {e.uav or e.target or (e.obstacle and e.obstacle.id) or ''}".strip()
        for e in events)


class Engine:
    """Runs one dynamic mission (``simulate_mission`` is the public face)."""

    def __init__(self, scenario: Scenario, options: SolveOptions, tracking: str = "replay",
                 capture_radius: float = 5.0) -> None:
        if tracking not in TRACKING:
            raise ValueError(f"unknown tracking {tracking!r} (one of {', '.join(TRACKING)})")
        self.scenario = scenario
        self.options = options
        self.tracking = tracking
        self.capture_radius = capture_radius
        self.state = MissionState.initial(scenario)
        self.horizon = flight_horizon(scenario)
        self.replans: list[Replan] = []
        self.applied: list[dict[str, Any]] = []
        self.initial: MissionPlan | None = None
        # NMPC: actual (x, y, heading) of each UAV at the last event, and its flown rows.
        self.actual: dict[str, tuple[float, float, float]] = {}
        self.rows: dict[str, list[np.ndarray]] = {u.id: [] for u in scenario.uavs}
        self.flown_until = 0.0

    # ------------------------------------------------------------------ the run

    def run(self) -> None:
        tic = time.perf_counter()
        self.initial = plan(self.scenario, self.options)
        state = self.state
        speeds = {u.id: u.speed for u in self.scenario.uavs}
        pieces, commitments = _member_legs(self.initial, 0.0, speeds)
        for uav, route in pieces.items():
            state.routes[uav] = route
        state.pending = commitments
        for tid in state.targets:
            if tid not in commitments:
                state.reasons[tid] = "left unserved by the initial plan"
        self.initial_runtime = time.perf_counter() - tic
        groups: dict[float, list[Event]] = {}
        for event in self.scenario.events:
            groups.setdefault(event.t, []).append(event)
        for tau, events in groups.items():
            self._fly_until(tau)
            self._serve_until(tau)
            try:
                self._replan(tau, events)
            except (ScenarioError, SolveInputError, SizeLimitError) as exc:
                self._stop(tau)
                problem = exc.problem if isinstance(exc, ScenarioError) else str(exc)
                raise FlightError(tau, events, f"the replan at t = {tau:g} s "
                                  f"({_trigger(events)}) failed: {problem}") from None
        self._fly_until(math.inf)
        self._serve_until(math.inf)

    # ------------------------------------------------------------------ flying

    def _fly_until(self, t_end: float) -> None:
        """NMPC: fly every UAV from its actual state along its route up to ``t_end``."""
        if self.tracking != "nmpc":
            return
        from ..follow import make_controller
        from .flight import nmpc_rows

        t_start = self.flown_until
        for uav, route in self.state.routes.items():
            ahead = [p for p in route if p.t1 > t_start + 1e-9 and p.t0 < t_end]
            if not ahead:
                continue
            first = ahead[0]
            begin = max(t_start, first.t0)
            _, rest = first.split(begin)
            head = [replace(first, path=rest, t0=begin)] if rest is not None else []
            flight = head + ahead[1:]
            contiguous = [flight[0]]
            for p in flight[1:]:
                if abs(p.t0 - contiguous[-1].t1) > 1e-6 or p.speed != flight[0].speed:
                    break
                contiguous.append(p)
            state = self.actual.get(uav) or first.pose_at(begin)
            radius = self.state.scenario.uav(uav).min_turn_radius
            rows = nmpc_rows(contiguous, state, begin, t_end, radius, make_controller("nmpc"))
            if len(rows):
                self.rows[uav].append(rows)
                self.actual[uav] = (float(rows[-1, 1]), float(rows[-1, 2]), float(rows[-1, 3]))
        self.flown_until = t_end

    def _serve_until(self, t: float) -> None:
        """Coalitions whose members have all arrived by t are served."""
        state = self.state
        for tid, c in sorted(state.pending.items(), key=lambda kv: kv[1].arrival):
            if c.arrival > t + 1e-9:
                continue
            arrivals = {u: next(p.t1 for p in state.routes[u] if p.arrives(tid))
                        for u in c.members}
            state.served[tid] = Served(tid, c.members, arrivals, dict(c.consumption))
            del state.pending[tid]
            state.reasons.pop(tid, None)

    # ------------------------------------------------------------------ events

    def _apply(self, tau: float, events: Sequence[Event]) -> dict[str, set[str]]:
        from ..scenario.io import event_to_dict

        state = self.state
        changed: dict[str, set[str]] = {"moved": set(), "sped": set(), "caught": set()}
        new_obstacles = []
        for event in events:
            self.applied.append(event_to_dict(event))
            if event.kind == "uav_lost" and event.uav in state.uavs:
                del state.uavs[event.uav]
                state.lost[event.uav] = tau
            elif event.kind == "speed_change" and event.uav in state.uavs:
                state.uavs[event.uav] = replace(state.uavs[event.uav], speed=float(event.speed))
                changed["sped"].add(event.uav)
                self._depart(event.uav, tau)  # an uncommitted flight ends: it was at the old speed
            elif event.kind == "target_appears" and event.new_target is not None:
                state.targets[event.target] = event.new_target
                state.appeared[event.target] = tau
                state.values[event.target] = event.new_target.value
            elif event.kind == "target_removed" and event.target in state.targets:
                del state.targets[event.target]
                state.removed[event.target] = tau
                if event.target not in state.served:
                    state.reasons[event.target] = f"removed at t = {tau:g} s before service"
            elif event.kind == "target_moves" and event.target in state.targets:
                state.targets[event.target] = replace(state.targets[event.target],
                                                      position=event.position)
                changed["moved"].add(event.target)
            elif event.kind == "target_value" and event.target in state.targets:
                state.targets[event.target] = replace(state.targets[event.target],
                                                      value=float(event.value))
                state.values[event.target] = float(event.value)
            elif event.kind == "obstacle_appears" and event.obstacle is not None:
                state.obstacles.append(event.obstacle)
                new_obstacles.append(event.obstacle)
            elif event.kind == "target_window" and event.target in state.targets:
                old = state.targets[event.target]
                new = replace(old, earliest=old.earliest if event.earliest is None
                              else float(event.earliest),
                              latest=old.latest if event.latest is None else float(event.latest))
                state.targets[event.target] = new
                pending = state.pending.get(event.target)
                if pending is not None and not (new.earliest - 1e-9 <= pending.arrival
                                                <= new.latest + 1e-9):
                    changed["moved"].add(event.target)  # re-timed into the new window
        if new_obstacles:
            changed["blocked"] = self._blocked(tau, new_obstacles)
        return changed

    def _blocked(self, tau: float, obstacles: Sequence[Obstacle]) -> set[str]:
        """Targets whose coalition has a member path crossing a new (inflated) obstacle after
        tau; UAVs caught inside one are lost."""
        margin = self.scenario.params.safety_margin
        world = World(list(obstacles), margin=margin)
        blocked = set()
        state = self.state
        for uav in list(state.uavs):
            x, y, _ = self._pose(uav, tau)
            if world.collides(np.array([[x, y]]), respect_region=False)[0]:
                del state.uavs[uav]
                state.lost[uav] = tau
            for piece in state.routes[uav]:
                if piece.t1 <= tau:
                    continue
                s0 = max(0.0, piece.speed * (tau - piece.t0))
                xy = piece.path.sample_by_arclength(2.0)
                s = np.linspace(0.0, piece.length, len(xy))
                if world.collides(xy[s >= s0], respect_region=False).any():
                    blocked.add(piece.target)
                    if piece.cut:  # uncommitted: hold where it is rather than fly into it
                        self._depart(uav, tau)
        return blocked

    def _pose(self, uav: str, t: float) -> tuple[float, float, float]:
        if self.tracking == "nmpc" and uav in self.actual:
            return self.actual[uav]
        return self.state.pose(uav, t)

    # ------------------------------------------------------------------ replanning

    def _replan(self, tau: float, events: Sequence[Event]) -> None:
        tic = time.perf_counter()
        state = self.state
        changed = self._apply(tau, events)
        policy: dict[str, list[str]] = {k: [] for k in ("kept", "repaired", "retimed",
                                                         "released", "dropped", "new")}
        notes: list[str] = []
        broken: set[str] = set()
        keep_chain: dict[str, list[str]] = {u: [] for u in state.routes}
        retime: list[Commitment] = []
        for tid, c in sorted(state.pending.items(), key=lambda kv: kv[1].arrival):
            del state.pending[tid]  # re-added below when it stays
            if tid not in state.targets:
                policy["dropped"].append(tid)
                broken.update(c.members)
                continue
            alive = [u for u in c.members if u in state.uavs and u not in broken]
            needs_retime = (tid in changed["moved"] or tid in changed.get("blocked", set())
                            or any(u in changed["sped"] for u in alive))
            if not alive:
                policy["released"].append(tid)
                broken.update(c.members)
                continue
            consumption = dict(c.consumption)
            if len(alive) < len(c.members):
                left = {u: state.resources_left(u) for u in alive}
                requirement = np.asarray(state.targets[tid].requirement, dtype=np.int64)
                covered = _cover(requirement, alive, left, c.consumption)
                if covered is None:
                    gone = [u for u in c.members if u not in alive]
                    notes.append(f"{tid}: without {', '.join(gone)} the members cannot cover "
                                 f"{requirement.tolist()}: re-negotiated")
                    policy["released"].append(tid)
                    broken.update(c.members)
                    continue
                consumption = covered
            kept = Commitment(tid, tuple(alive), consumption, c.arrival)
            state.pending[tid] = kept
            for u in alive:
                keep_chain[u].append(tid)
            if needs_retime:
                retime.append(kept)
                broken.update(alive)
            else:
                policy["repaired" if len(alive) < len(c.members) else "kept"].append(tid)
        self._trim_routes(tau, keep_chain, retime)
        # One budget of the limit for the whole replan: the re-timings share their part of
        # it as a solve's coalitions do, the residual problem's plan() gets what they leave.
        budget = Budget.seconds(self.options.time_limit)
        retiming = stage_budget(budget, "retime")
        for n, c in enumerate(retime):
            why = self._retime(tau, c, stage_budget(retiming, "plan", left=len(retime) - n))
            if why is None:
                policy["retimed"].append(c.target)
            else:
                notes.append(f"{c.target}: {why}: re-negotiated")
                del state.pending[c.target]
                policy["released"].append(c.target)
                for u in c.members:
                    if u in changed["sped"]:  # its path was planned at the old speed
                        self._depart(u, tau)
        policy["new"] = self._residual(tau, notes, budget)
        self.replans.append(Replan(
            t=tau, trigger=_trigger(events), coalitions=self.coalitions(),
            sequences=self.sequences(),
            runtime=time.perf_counter() - tic, planned_utility=self.planned_utility(),
            policy=policy, notes=notes))

    def _stop(self, tau: float) -> None:
        """End the flight at tau: every route cut there, nothing left committed."""
        state = self.state
        for uav, route in state.routes.items():
            out: list[Piece] = []
            for piece in route:
                if piece.t1 <= tau + 1e-9:
                    out.append(piece)
                    continue
                before, _ = piece.split(tau)
                if before is not None:
                    out.append(before)
                break
            state.routes[uav] = out
        for tid in state.targets:
            if tid not in state.served:
                state.reasons[tid] = f"the flight stopped at t = {tau:g} s"
        state.pending.clear()

    def _trim_routes(self, tau: float, keep_chain: Mapping[str, list[str]],
                     retime: Sequence[Commitment]) -> None:
        """Each route: the past, then the pieces into the targets it keeps. A UAV flying at
        tau towards a target it no longer keeps (or re-timed) flies on along that path,
        uncommitted (``cut``), until a plan gives it new legs (a fixed wing cannot stop);
        a lost UAV's flight ends at tau."""
        state = self.state
        retimed = {c.target for c in retime}
        for uav, route in state.routes.items():
            kept = [t for t in keep_chain.get(uav, []) if t not in retimed]
            out: list[Piece] = []
            for piece in route:
                if piece.t1 <= tau + 1e-9 or (not piece.cut and piece.target in kept
                                              and uav in state.uavs):
                    out.append(piece)
                    continue
                if piece.t0 < tau and uav in state.uavs:
                    out.append(replace(piece, cut=True))
                elif piece.t0 < tau:
                    before, _ = piece.split(tau)
                    if before is not None:
                        out.append(before)
                break
            state.routes[uav] = out

    def _depart(self, uav: str, tau: float) -> None:
        """End an uncommitted flight at tau: the UAV is about to fly new legs from there."""
        route = self.state.routes[uav]
        if route and route[-1].cut and route[-1].t1 > tau + 1e-9:
            before, _ = route[-1].split(tau)
            route[-1:] = [before] if before is not None else []

    def _free_at(self, uav: str, tau: float) -> tuple[tuple[float, float, float], float]:
        """Pose and time at which ``uav`` has flown its route as it stands (its kept
        commitments): the end of its last piece, or where it is at tau."""
        route = self.state.routes[uav]
        if route and not route[-1].cut:
            free = route[-1].t1 + self.state.service(route[-1].target)
            if free > tau + 1e-9:  # still flying to it, or serving it
                return route[-1].end_pose(), free
        return self._pose(uav, tau), tau

    def _member_states(self, tau: float, members: Sequence[str]):
        from ..paths import MemberState

        uav_index = {u.id: k for k, u in enumerate(self.scenario.uavs)}
        states = []
        for u in sorted(members, key=uav_index.__getitem__):
            (x, y, heading), t_free = self._free_at(u, tau)
            uav = self.state.uavs[u]
            states.append(MemberState(uav=uav_index[u], position=(x, y), heading=heading,
                                      length_before=uav.speed * (t_free - tau),
                                      speed=uav.speed, min_turn_radius=uav.min_turn_radius))
        return states

    def _retime(self, tau: float, c: Commitment, budget: Budget) -> str | None:
        """Plan ``c``'s members anew from their poses to a common arrival within ``budget``
        (a planner it cuts short finds no flyable paths); None when done,
        else why not (no planner finds flyable paths, or a member cannot arrive within the
        flight horizon)."""
        from ..paths import get_planner, spawn_seeds
        from ..paths.tables import arrival_sector

        state = self.state
        target = state.targets[c.target]
        world = World.from_scenario(state.current_scenario(list(state.uavs.values()), [target],
                                                           False))
        members = self._member_states(tau, c.members)
        starts = {m.uav: self._free_at(self.scenario.uavs[m.uav].id, tau)[1] for m in members}
        for m in members:  # the straight line is the shortest any path can be
            earliest = starts[m.uav] + math.dist(m.position, target.position) / m.speed
            if earliest > self.horizon:
                return (f"{self.scenario.uavs[m.uav].id} at {m.speed:g} m/s cannot arrive "
                        f"before t = {earliest:.4g} s, past the flight horizon "
                        f"({self.horizon:g} s)")
        radius = max(m.min_turn_radius for m in members)
        seed = spawn_seeds(self._seed(tau), 1)[0]
        not_before = self._not_before(tau, c.target)
        timed = {"not_before": not_before} if not_before > 0 else {}
        backup = backup_planner(self.options.planner)
        for name in [self.options.planner, *(() if backup is None else (backup,))]:
            planner = get_planner(name)
            try:
                with solver_call("planner", name, planner):
                    result = planner.plan(
                        0, target.position, members, world,
                        goal_sector=arrival_sector(target, world, radius),
                        smooth_weight=self.scenario.params.smooth_weight, seed=seed,
                        budget=budget, **timed)
            except ValueError:
                continue
            check_coalition_plan(name, planner, result, 0, [m.uav for m in members])
            if result.feasible and all(m.uav in result.paths for m in members):
                break
        else:
            return "no flyable re-timed paths"
        arrival = max(tau + float(t) for t in result.arrival_times.values())
        if arrival > target.latest + 1e-9:
            return (f"its re-timed arrival t = {arrival:.4g} s is after its latest arrival "
                    f"time ({target.latest:g} s)")
        if arrival > self.horizon:
            return (f"its re-timed arrival t = {arrival:.4g} s is past the flight horizon "
                    f"({self.horizon:g} s)")
        for m in members:
            uav = self.scenario.uavs[m.uav].id
            self._depart(uav, tau)
            self.state.routes[uav].append(Piece(result.paths[m.uav], starts[m.uav], m.speed,
                                                c.target, planned_at=tau))
        c.arrival = arrival
        return None

    def _not_before(self, tau: float, tid: str) -> float:
        """The earliest arrival at ``tid`` the model allows, from tau: its window, and each
        precedence after a target served or committed (t_before + gap)."""
        state = self.state
        done = {**{t: s.time for t, s in state.served.items()},
                **{t: c.arrival for t, c in state.pending.items() if t != tid}}
        return max([state.targets[tid].earliest - tau,
                    *(done[r.before] + r.gap - tau for r in self.scenario.constraints
                      if r.kind == "precedence" and r.after == tid and r.before in done), 0.0])

    def _seed(self, tau: float) -> int | None:
        if self.options.seed is None:
            return None
        return int(self.options.seed) * 1_000_003 + len(self.replans) * 7919 + int(tau * 1000)

    def _residual(self, tau: float, notes: list[str], budget: Budget) -> list[str]:
        """Open targets and free UAVs through the allocator and planner, within what the
        replan's ``budget`` has left: the new commitments' targets."""
        state = self.state
        committed = set(state.pending) | set(state.served)
        open_targets = [t for tid, t in state.targets.items() if tid not in committed]
        if not open_targets:
            return []
        p = self.scenario.params
        scenario_now = state.current_scenario(list(state.uavs.values()), open_targets, False)
        world = World.from_scenario(scenario_now)
        clear_targets = []
        for t in open_targets:
            if world.collides(np.array([t.position]), respect_region=False)[0]:
                state.reasons[t.id] = "within the safety margin of an obstacle"
            else:
                clear_targets.append(replace(t, value=t.value * math.exp(
                    -p.beta * (tau - state.appeared[t.id]))))
        uavs: list[UAV] = []
        start_lengths: dict[str, float] = {}
        late = False  # a UAV with resources left is free only after the horizon
        for uav in state.uavs.values():
            left = state.resources_left(uav.id)
            (x, y, heading), t_free = self._free_at(uav.id, tau)
            if not left.any() or world.collides(np.array([[x, y]]), respect_region=False)[0]:
                continue
            committed_length = uav.speed * (t_free - tau)
            range_left = uav.max_range - state.flown(uav.id, t_free)
            if range_left <= 0 or t_free >= self.horizon:
                late = late or t_free >= self.horizon
                continue
            # No new arrival past the horizon: the range caps the time, as for Eq. 8.
            uavs.append(replace(uav, position=(x, y), heading=heading,
                                resources=tuple(int(a) for a in left),
                                max_range=min(range_left + committed_length,
                                              uav.speed * (self.horizon - tau))))
            start_lengths[uav.id] = committed_length
        if not clear_targets or not uavs:
            for t in clear_targets:
                state.reasons[t.id] = (f"no UAV with resources left is free before the flight "
                                       f"horizon ({self.horizon:g} s)" if late
                                       else "no UAV with resources left")
            return []
        residual = state.current_scenario(uavs, clear_targets, False)
        walled = dict(unreachable_targets(residual))
        if walled:  # where the UAVs are now, obstacles cut them off from these targets
            for n, why in walled.items():
                state.reasons[clear_targets[n].id] = f"at t = {tau:g} s it {why}"
            clear_targets = [t for n, t in enumerate(clear_targets) if n not in walled]
            if not clear_targets:
                return []
        rules: tuple[Rule, ...] = ()
        if self.scenario.constraints or any(t.earliest > 0 or t.latest < math.inf
                                            for t in clear_targets):
            clear_targets, rules = state.rules_from(tau, uavs, clear_targets, notes)
            if not clear_targets:
                return []
        residual = replace(state.current_scenario(uavs, clear_targets, False),
                           constraints=rules)
        options = replace(self.options, seed=self._seed(tau), follow=False)
        try:
            mission = plan(residual, options, start_lengths=start_lengths, budget=budget)
        except ScenarioGeometryError as exc:
            notes.append(f"residual problem not planned: {exc}")
            for t in clear_targets:
                state.reasons[t.id] = f"no flyable path ({exc})"
            return []
        notes.extend(mission.warnings)
        pieces, commitments = _member_legs(mission, tau, {u.id: u.speed for u in uavs})
        for uav, new in pieces.items():
            self._depart(uav, tau)
            state.routes[uav].extend(new)
        state.pending.update(commitments)
        short = mission.problem.shortfall()
        lacking = set(short["unservable_targets"]) | set(short["out_of_range_targets"])
        failed = {mission.problem.target_ids[j]: why for j, why in mission.failed.items()}
        for t in clear_targets:
            if t.id in commitments:
                state.reasons.pop(t.id, None)
            elif t.id in lacking:
                state.reasons[t.id] = "the UAVs left cannot cover its requirement"
            elif t.id in failed:
                state.reasons[t.id] = f"no flyable path: {failed[t.id]}"
            else:
                state.reasons[t.id] = ("left unserved by the allocator (its reward does not "
                                       "pay for the flight, or its resources serve others)")
        return sorted(commitments)

    # ------------------------------------------------------------------ reporting

    def coalitions(self) -> dict[str, list[str]]:
        state = self.state
        out = {t: list(s.members) for t, s in state.served.items()}
        out.update({t: list(c.members) for t, c in state.pending.items()})
        return dict(sorted(out.items()))

    def sequences(self) -> dict[str, list[str]]:
        return {u.id: [p.target for p in self.state.routes[u.id] if not p.cut]
                for u in self.scenario.uavs}

    def flown_at(self, uav: str, t: float) -> float:
        return self.state.flown(uav, t)

    def planned_utility(self) -> float:
        """Eq. 6 over what was served and what is committed, at the planned times."""
        state = self.state
        total = 0.0
        for tid, s in state.served.items():
            total += state.term(tid, s.members, s.time,
                                {u: state.flown(u, s.arrivals[u]) for u in s.members})
        for tid, c in state.pending.items():
            arrivals = {u: next(p.t1 for p in state.routes[u] if p.arrives(tid))
                        for u in c.members}
            total += state.term(tid, c.members, c.arrival,
                                {u: state.flown(u, arrivals[u]) for u in c.members})
        return float(total)

    def tracks(self) -> dict[str, np.ndarray]:
        from .flight import replay_rows

        if self.tracking == "replay":
            return {u: replay_rows(route) for u, route in self.state.routes.items() if route}
        return {u: np.concatenate(parts) for u, parts in self.rows.items() if parts}

    def arrivals(self, tracks: Mapping[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
        """Per served target, each member's arrival: planned (replay) or the closest approach
        of its track (nmpc, None when it passed farther than the capture radius)."""
        from ..follow.report import closest_approach

        state = self.state
        out: dict[str, dict[str, float | None]] = {}
        for tid, s in sorted(state.served.items(), key=lambda kv: kv[1].time):
            if self.tracking == "replay":
                out[tid] = dict(s.arrivals)
                continue
            out[tid] = {}
            for u in s.members:
                piece = next(p for p in state.routes[u] if p.arrives(tid))
                goal = piece.end_pose()[:2]
                rows = tracks[u]
                when, dist = closest_approach(rows[:, 0], rows[:, 1:3], goal, piece.t0 - 1.0,
                                              piece.t1 + 2.0)
                near = dist is not None and dist <= self.capture_radius
                out[tid][u] = when if near else None
        return out
