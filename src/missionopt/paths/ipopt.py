"""The ``ipopt`` simultaneous-arrival coalition planner (CasADi/IPOPT).

Each member's leg is solved as the NLP of :mod:`missionopt.paths.nlp` (the ``ph-ipopt``
estimator's) for its shortest path, then lengthened to the coalition's arrival time by moduli,
waypoint moves and an excursion node, or by a holding loop (:mod:`missionopt.paths.loiter`);
a joint polish solves every member together with the arrival time free. Every answer is checked
by :func:`~missionopt.paths.verify.verify_path` (strict clearance, G2 joins); see
``docs/paths.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..budget import UNLIMITED, Budget
from ..geometry.angles import unwrap_headings
from ..geometry.ph import PHPath
from ..geometry.world import World
from ..limits import SizeLimit, targets, uavs
from ..registry import options_from
from .base import CoalitionPlan, LegQuery, MemberState, check_members, register_planner, spawn_seeds
from .casadi_ph import Frame, PathBlock, PathSeed
from .loiter import lengthen
from .nlp import (
    ACCEPTED,
    BASE_INFLATION,
    FloatArray,
    LegResult,
    LegSolver,
    cost_multipliers,
    inflated_region_margin,
    ipopt_options,
    leg_cost,
    leg_layout,
    screened_seed,
    solve_opti,
)
from .shape import LegSpec, leg_spec
from .verify import G2_JUMP_TOL, verify_path

# Extra length (fraction of the member's shortest leg) the NLP is asked to add by moduli and
# waypoint moves alone, before an excursion node is inserted.
_SMALL_EXTRA = 0.03
# Lengthening seeds tried per member before it is reported as unable to reach the time.
MAX_LENGTHEN_TRIES = 8
# The joint polish is skipped above this many segments in total (long holding loops make an
# NLP too large to build and solve in a few seconds; the fixed-time plan is kept).
POLISH_MAX_SEGMENTS = 40
# Excursion positions tried along a chord (the ``u`` of shape's excursion node).
_EXCURSION_U = (0.5, 0.3, 0.7, 0.15, 0.85)


def _length_ok(path: PHPath, target: float) -> bool:
    return abs(path.length() - target) <= 1e-6 * max(1.0, target)


def _query(member: MemberState, goal: tuple[float, float],
           goal_sector: tuple[float, float] | None, smooth_weight: float) -> LegQuery:
    return LegQuery(member.position, member.heading, goal, member.min_turn_radius,
                    goal_sector=goal_sector, smooth_weight=smooth_weight)


def _excursion_depth(chord: float, u: float, extra: float) -> float:
    """Offset d of an excursion node at fraction u of a chord that adds ``extra`` metres to
    the polyline: sqrt((u c)^2 + d^2) + sqrt(((1 - u) c)^2 + d^2) = c + extra (bisection)."""
    a, b = u * chord, (1.0 - u) * chord
    lo, hi = 0.0, chord + extra
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if math.hypot(a, mid) + math.hypot(b, mid) < chord + extra:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _excursion_nodes(nodes: FloatArray, chord: int, u: float, depth: float) -> FloatArray:
    """``nodes`` with an excursion node inserted into chord ``chord`` (nodes[chord] to
    nodes[chord + 1]) at fraction u, ``depth`` metres to its left (negative: right)."""
    a, b = nodes[chord], nodes[chord + 1]
    d = b - a
    node = a + u * d + depth * np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return np.vstack([nodes[: chord + 1], node, nodes[chord + 1:]])


def _detour_clear(world: World, pts: FloatArray, chord: int) -> bool:
    """The two chords through the inserted excursion node (index chord + 1) are clear and the
    node lies in free space inside the region."""
    node = pts[chord + 1]
    return world.visible(pts[chord], node) and world.visible(node, pts[chord + 2])


def _excursion_options(nodes: FloatArray) -> list[tuple[int, float, float]]:
    """(chord, u, side) to try, longest chords first."""
    lengths = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    return [(int(k), u, side) for k in np.argsort(-lengths) for u in _EXCURSION_U
            for side in (1.0, -1.0)]


def excursion_seeds(path: PHPath, world: World, extra: float, start_heading: float,
                    goal_sector: tuple[float, float] | None = None) -> list[PathSeed]:
    """Seeds about ``extra`` metres longer than ``path``: its nodes with one excursion node E
    inserted off one of its chords (shape's excursion node, on any chord). A far node makes an
    out-and-back loop whose hairpin the NLP rounds to the turning radius; every seed is a chain
    of PH quintics (bisector headings, chord moduli, least-energy branches)."""
    nodes = PathSeed.from_path(path).waypoints
    goal_heading = path.end_pose()[2]
    seeds = []
    for chord, u, side in _excursion_options(nodes):
        c = float(np.linalg.norm(nodes[chord + 1] - nodes[chord]))
        pts = _excursion_nodes(nodes, chord, u, side * _excursion_depth(c, u, extra))
        if not _detour_clear(world, pts, chord):
            continue
        seeds.append(_polyline_seed(pts, start_heading, goal_heading, goal_sector))
    return seeds


def _polyline_seed(pts: FloatArray, start_heading: float, goal_heading: float,
                   goal_sector: tuple[float, float] | None) -> PathSeed:
    chords = np.diff(pts, axis=0)
    lengths = np.linalg.norm(chords, axis=1)
    unit = chords / lengths[:, None]
    bis = unit[:-1] + unit[1:]
    headings = np.concatenate([[start_heading], np.arctan2(bis[:, 1], bis[:, 0]),
                               [math.atan2(unit[-1, 1], unit[-1, 0])]])
    if goal_sector is not None:
        headings[-1] = goal_heading  # the shortest path's arrival lies in the sector
    headings = unwrap_headings(headings)
    return PathSeed.from_hermite(pts, headings, np.column_stack([lengths, lengths]))


def reachable_extra(path: PHPath, world: World, limit: float = 1e6) -> float:
    """About how much one excursion node can add to ``path``'s node polyline while it stays
    clear (and inside the region): the largest clear depth over the tried chords and
    positions, by doubling then bisection. An estimate of the top of the member's reachable
    length interval (several excursions or loops could reach further)."""
    nodes = PathSeed.from_path(path).waypoints
    best = 0.0
    for chord, u, side in _excursion_options(nodes):
        c = float(np.linalg.norm(nodes[chord + 1] - nodes[chord]))

        def clear(d: float, chord: int = chord, u: float = u, side: float = side) -> bool:
            return _detour_clear(world, _excursion_nodes(nodes, chord, u, side * d), chord)

        lo, hi = 0.0, 50.0
        while hi < limit and clear(hi):
            lo, hi = hi, 2.0 * hi
        if lo == 0.0:
            continue
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if clear(mid) else (lo, mid)
        best = max(best, math.hypot(u * c, lo) + math.hypot((1 - u) * c, lo) - c)
    return best


@dataclass
class _Member:
    state: MemberState
    query: LegQuery
    spec: LegSpec
    shortest: LegResult
    result: LegResult | None = None


class IpoptCoalitionPlanner:
    """Simultaneous arrival (Eq. 28) by IPOPT.

    1. Each member's shortest flyable leg (the ph-ipopt estimate) gives its earliest arrival
       (L_before + L_min) / V; T0 = the latest of them (the reference member's), or
       ``not_before`` (a window's earliest time) when that is later.
    2. Reachable lengths are checked: every other member must reach L_i = V_i T0 - L_before_i.
       It is asked first with its own layout (moduli and waypoints lengthen a path a little),
       then with an excursion node (a detour, or an out-and-back loop when far), solving the
       single-path NLP with the length fixed. A member that cannot is reported.
    3. One NLP over all members polishes the plan: every path flyable and clear, equal arrival
       (L_before_i + L_i) / V_i = T as equality constraints with T a variable, minimising the
       sum of the members' Eq. 25 costs plus ``time_weight`` T / T0. If it fails, the
       fixed-T0 paths of step 2 (already synchronised) are kept.
    """

    name = "ipopt"

    def __init__(self, *, max_iter: int = 500, max_wall_time: float = 10.0, tol: float = 1e-9,
                 max_rounds: int = 4, time_weight: float = 1.0, polish: bool = True,
                 loops: bool = True) -> None:
        self.max_iter, self.max_wall_time, self.tol = max_iter, max_wall_time, tol
        self.loops = loops
        self.time_weight = time_weight
        self.polish = polish
        self._legs = LegSolver(max_iter, max_wall_time, tol, max_rounds)
        self._pso_estimator: Any = None

    def _pso(self) -> Any:
        if self._pso_estimator is None:
            from . import get_estimator

            self._pso_estimator = get_estimator("ph-pso")
        return self._pso_estimator

    def plan(self, target: int, goal: tuple[float, float], members: Sequence[MemberState],
             world: World, *, goal_sector: tuple[float, float] | None = None,
             smooth_weight: float = 0.8, seed: int | None = None,
             budget: Budget = UNLIMITED, not_before: float = 0.0) -> CoalitionPlan:
        check_members(members)
        crew: list[_Member] = []
        streams = spawn_seeds(seed, len(members))
        for m, stream in zip(members, streams, strict=True):
            query = _query(m, goal, goal_sector, smooth_weight)
            spec = leg_spec(query, world, length_before=m.length_before)
            shortest = self._legs.solve(
                query, world, screened_seed(spec, world, np.random.default_rng(stream)),
                spec.ref_length)
            if shortest.status != "optimal":
                # As ph-ipopt does: re-solve from the member's ph-pso leg.
                pso = self._pso().estimate_seeded([query], world, [stream])[0]
                if pso.path is not None:
                    shortest = self._legs.solve(query, world, PathSeed.from_path(pso.path),
                                                spec.ref_length)
            crew.append(_Member(m, query, spec, shortest))
        failed = [c.state.uav for c in crew if c.shortest.path is None
                  or c.shortest.status != "optimal"]
        if failed:
            return self._report(target, crew, "no flyable leg for members " + str(failed))
        earliest = [(c.state.length_before + c.shortest.path.length()) / c.state.speed
                    for c in crew if c.shortest.path is not None]
        t0 = max(*earliest, not_before)  # a window's earliest time can come later
        latest = [t + reachable_extra(c.shortest.path, world) / c.state.speed
                  for c, t in zip(crew, earliest, strict=True)]
        info: dict[str, Any] = {
            "reachable_times": {c.state.uav: (t, t_max)
                                for c, t, t_max in zip(crew, earliest, latest, strict=True)},
            "reference": crew[int(np.argmax(earliest))].state.uav}
        # Members one excursion cannot lengthen enough go straight to a holding loop.
        looped = {c.state.uav for c, t_max in zip(crew, latest, strict=True) if t_max < t0}
        for c in crew:
            if budget.expired():
                return self._report(target, crew, "time limit reached while lengthening", info)
            c.result = self._lengthen(c, world, t0, budget,
                                      excursions=c.state.uav not in looped)
        late = [c.state.uav for c in crew if c.result is None]
        if late:
            return self._report(target, crew, f"members {late} cannot reach the common arrival "
                                f"time {t0:.3f} s (their reachable lengths do not overlap)", info)
        status = "fixed-time"
        segments = sum(len(c.result.path.segments) for c in crew
                       if c.result is not None and c.result.path is not None)
        if self.polish and len(crew) > 1 and segments <= POLISH_MAX_SEGMENTS \
                and not budget.expired():
            polished = self._polish(crew, world, t0, budget, not_before)
            info["polish_status"] = polished
            status = "optimal" if polished == "optimal" else status
        return self._report(target, crew, "", info, status)

    def _lengthen(self, c: _Member, world: World, t0: float, budget: Budget,
                  excursions: bool = True) -> LegResult | None:
        """A verified path of length V T0 - L_before, or None. First the fixed-length NLP from
        the shortest leg (small extras) and from excursion seeds (MAX_LENGTHEN_TRIES at most);
        then a holding loop of PH quintics inserted into the shortest leg
        (:func:`missionopt.paths.loiter.lengthen`), for extras one excursion cannot add."""
        assert c.shortest.path is not None
        target = c.state.speed * t0 - c.state.length_before
        extra = target - c.shortest.path.length()
        if extra <= 1e-9 * max(1.0, target):
            return c.shortest
        seeds = []
        if excursions:
            if extra <= _SMALL_EXTRA * c.shortest.path.length():
                seeds.append(PathSeed.from_path(c.shortest.path))
            seeds += excursion_seeds(c.shortest.path, world, extra, c.state.heading,
                                     c.query.goal_sector)
        for s in seeds[:MAX_LENGTHEN_TRIES]:
            if budget.expired():
                return None
            result = self._legs.solve(c.query, world, s, c.spec.ref_length, target_length=target)
            if result.status == "optimal" and result.path is not None \
                    and _length_ok(result.path, target):
                return result
        if not self.loops or budget.expired():
            return None
        looped = lengthen(c.shortest.path, target, c.state.min_turn_radius, world)
        if looped is None or not _length_ok(looped, target):
            return None
        check = verify_path(looped, world, c.state.min_turn_radius, strict=True,
                                max_jump=G2_JUMP_TOL)
        return LegResult(looped, "optimal", 0, 0, check, {"mechanism": "loop"}) \
            if check.ok else None

    def _polish(self, crew: list[_Member], world: World, t0: float, budget: Budget,
                not_before: float = 0.0) -> str:
        """The joint NLP over all members with the arrival time T free."""
        opti = ca.Opti()
        tau = opti.variable()  # T / T0
        blocks: list[tuple[_Member, PathBlock, Frame]] = []
        total = 0
        for c in crew:
            assert c.result is not None and c.result.path is not None
            seed = PathSeed.from_path(c.result.path)
            frame = Frame(np.asarray(c.state.position, float), c.spec.ref_length)
            structure, keep, walls = leg_layout(seed, world, c.state.min_turn_radius)
            block = PathBlock(opti, structure)
            info = c.result.info
            inflation = float(info.get("inflation", BASE_INFLATION))
            block.set_values(seed, frame, min_turn_radius=c.state.min_turn_radius,
                             keep_outs=keep, walls=walls, inflation=inflation,
                             region_margin=inflated_region_margin(world, c.query, inflation),
                             cost=cost_multipliers(c.query, c.spec.ref_length, frame.scale),
                             goal_sector=c.query.goal_sector,
                             kmax_factor=float(info.get("kmax_factor", 1.0)))
            arrival = (c.state.length_before + frame.scale * block.length) / c.state.speed
            opti.subject_to(arrival / t0 - tau == 0)
            total = total + block.cost
            blocks.append((c, block, frame))
        opti.subject_to(tau >= max(0.5, not_before / t0))
        opti.set_initial(tau, 1.0)
        opti.minimize(total + self.time_weight * tau)
        left = budget.remaining()
        wall = max(0.1, min(self.max_wall_time, math.inf if left is None else left))
        opti.solver("ipopt", *ipopt_options(self.max_iter, wall, self.tol))
        status, _ = solve_opti(opti)
        if status not in ACCEPTED:
            return status
        try:
            paths = [block.extract(frame, opti) for _, block, frame in blocks]
        except ValueError as exc:
            return f"invalid-path: {exc}"
        checks = [verify_path(p, world, c.state.min_turn_radius, strict=True,
                              max_jump=G2_JUMP_TOL)
                  for p, (c, _, _) in zip(paths, blocks, strict=True)]
        if not all(ch.ok for ch in checks):
            return "unverified"
        times = [(c.state.length_before + p.length()) / c.state.speed
                 for p, (c, _, _) in zip(paths, blocks, strict=True)]
        before = [(c.state.length_before + c.result.path.length()) / c.state.speed
                  for c in crew if c.result is not None and c.result.path is not None]
        new_cost = sum(leg_cost(p, c.query, c.spec.ref_length, c.state.length_before)
                       for p, (c, _, _) in zip(paths, blocks, strict=True))
        old_cost = sum(leg_cost(c.result.path, c.query, c.spec.ref_length, c.state.length_before)
                       for c in crew if c.result is not None and c.result.path is not None)
        # Keep the polished plan only when it is synchronised and no worse.
        if max(times) - min(times) > max(max(before) - min(before), 1e-4) or \
                new_cost + self.time_weight * max(times) / t0 > \
                old_cost + self.time_weight * max(before) / t0 + 1e-9:
            return "not-better"
        for p, ch, (c, _, _) in zip(paths, checks, blocks, strict=True):
            c.result = LegResult(p, "optimal", 0, 1, ch,
                                  {"mechanism": c.result.info.get("mechanism", "nlp")})
        return "optimal"

    def _report(self, target: int, crew: list[_Member], message: str,
                info: dict[str, Any] | None = None, status: str = "unsynchronised"
                ) -> CoalitionPlan:
        paths, lengths, times, headings = {}, {}, {}, {}
        feasible = True
        for c in crew:
            result = c.result if c.result is not None else c.shortest
            uav = c.state.uav
            if result.path is None:
                feasible = False
                continue
            if result.check is None or not result.check.ok:
                feasible = False
            paths[uav] = result.path
            lengths[uav] = result.path.length()
            times[uav] = (c.state.length_before + lengths[uav]) / c.state.speed
            headings[uav] = result.path.end_pose()[2]
        # A member without a path makes the spread unbounded, never 0.
        spread = (max(times.values()) - min(times.values())
                  if times and len(times) == len(crew) else math.inf)
        synchronised = not message and len(times) == len(crew) and spread <= 1e-3
        if not synchronised and not message:
            message = f"arrival spread {spread:.3g} s exceeds 1 ms"
        details = dict(info or {})
        details["checks"] = {c.state.uav: (c.result or c.shortest).check for c in crew}
        details["mechanisms"] = {c.state.uav: (c.result or c.shortest).info.get("mechanism", "nlp")
                                 for c in crew}
        return CoalitionPlan(target=target, paths=paths, leg_lengths=lengths,
                             arrival_times=times, arrival_headings=headings, spread=spread,
                             feasible=feasible and len(paths) == len(crew),
                             synchronised=synchronised,
                             status=status if synchronised else "unsynchronised",
                             message=message, info=details)


@register_planner("ipopt", doc="simultaneous-arrival paths by one IPOPT NLP per coalition "
                  "(Eq. 28)", backup="cpso",
                  options=options_from(IpoptCoalitionPlanner, "planner", {
    "max_iter": "IPOPT iterations per solve at most",
    "max_wall_time": "seconds per IPOPT call at most",
    "tol": "IPOPT's convergence tolerance",
    "max_rounds": "solves per leg at most (each retry with the obstacles grown further)",
    "time_weight": "weight of T / T0 in the joint objective",
    "polish": "run the joint NLP over all members",
    "loops": "allow holding loops for members one excursion cannot lengthen enough"}), limits=(
    SizeLimit("coalitions to plan (targets)", targets, 100, "use --planner cpso"),
    SizeLimit("UAVs", uavs, 50, "use --planner cpso")))
def make_ipopt_planner(**options: Any) -> IpoptCoalitionPlanner:
    return IpoptCoalitionPlanner(**options)
