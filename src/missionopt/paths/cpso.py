"""The ``cpso`` coalition planner: cooperative PSO for simultaneous arrival (Section 4.3).

1. *Natural paths.* Each member's own best path to the target (the ph-pso problem, with
   J_length = (L_before + L) / (L_before + L_ref), Eq. 29) gives its earliest arrival
   t_i = (L_before_i + L_i) / V_i. A member cannot arrive earlier than that, so the member
   arriving last is the reference and T = max t_i is the earliest common arrival: member i must
   fly L*_i = V_i T - L_before_i >= L_i. With ``not_before`` (a window's earliest time) later
   than every natural arrival, T = not_before and every member lengthens.
2. *Reachable lengths.* Every member's reachable interval is [L_i, large), reached
   continuously by three mechanisms tried in order, each a 1-D family of decision vectors that
   starts at a feasible path and is scanned for a feasible bracket of L*_i, then bisected
   (to 1e-9 relative) on exact lengths with exact curvature and sampled clearance checks:
   (a) in place, through the natural path: a common scale of the moduli, the waypoint offsets,
   the waypoint and arrival headings (a gentle bend, enough for a few per cent);
   (b) a detour through an *excursion node* off the first chord (see :mod:`.shape`) with reach
   ``extra / 2 + chord + 2 R_min``: the detour, or a loop when E is far out, is made of PH
   quintics under the curvature bound. Its vectors come from the cooperative phase (3);
   the families run from the best candidates towards candidates on the other side of L*_i and
   along the excursion offset, position and moduli;
   (c) the same with twice the reach and a fresh sub-swarm when (b) found no bracket.
   Only when all three fail is the member reported unreachable, with the flyable path found
   nearest L*_i (its reachable interval, as far as the search can tell, misses T): the
   coalition is then reported unsynchronised with its true spread.
3. *CPSO.* The members needing (b) get one sub-swarm each (Eq. 27), the reference's
   representative is its natural path, and every particle pays Eq. 31's penalty
   100 |L_ij - L*_i|^2 with the gap measured in units of the member's R_min (so a gap of a few
   metres still matters against the dimensionless Eq. 25 cost). An infeasible particle also
   pays a constant above any such penalty, so a personal best is flyable whenever the
   sub-swarm has met a flyable particle (the families need flyable anchors). Sub-swarms of
   members with the same layout run as one batched swarm; the final personal bests are
   re-checked exactly and feed step 2's families.

The plan is ``synchronised`` when the arrival spread is within ``sync_tolerance`` seconds, and
``feasible`` when every path passes the exact checks (curvature exactly, clearance at 1 m);
otherwise ``message`` says why.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..geometry import NoPathError, PHPath, World
from ..limits import SizeLimit, targets, uavs
from ..registry import OptionValueError, options_from
from .base import (
    CoalitionPlan,
    LegQuery,
    MemberState,
    check_members,
    register_planner,
    spawn_seeds,
)
from .estimators import reseed, solve_specs
from .loiter import curvature_jump, lengthen, smooth_joins
from .pso import PSOOptions, minimize
from .shape import PENALTY, LegGroup, LegSpec, leg_spec
from .verify import verify_path

# Relative length tolerance of the bisection (about 1e-8 s on a 2 km leg at 50 m/s).
_LENGTH_RTOL = 1e-9
# Points scanned along one 1-D family before bisecting.
_SCAN_POINTS = 33
# Excursion reach of the successive sub-swarm attempts, relative to extra / 2 + chord + 2 R_min
# (the last one a fresh swarm at the first reach).
_REACH_FACTORS = (1.0, 2.0, 1.0)
# Added to the cooperative fitness of an infeasible particle (above any length penalty).
_INFEASIBLE = 1e9
# A member needing this many times its natural length tries a holding loop before detours.
_LOOP_FIRST = 2.0
# Curvature jump (x R_min) below which a path counts as G2 and is not repaired.
_JUMP_DONE = 1e-9
# Candidates used as family anchors, and partners per anchor on the other side of L*.
_ANCHORS = 4
_PARTNERS = 6
# Natural paths still unflyable are searched again by a swarm this many times larger (and
# longer), on streams of this reseed attempt (the estimators' own retries use 1 and 2).
_HARD_SCALE = 4
_HARD_RESEED = 3


@dataclass
class _Leg:
    """A member's chosen path: its group (layout), decision vector and how it was found."""

    group: LegGroup
    x: np.ndarray
    mechanism: str
    reached: bool
    length: float
    path: PHPath | None = None  # set when the path is no longer the decoded ``x`` (loops, G2)

    def decoded(self) -> PHPath:
        return self.group.decode(self.x) if self.path is None else self.path


@dataclass
class CPSOPlanner:
    """The paper's cooperative PSO planner (its options are documented by its registration's
    schema; ``freespace`` is off by default, docs/paths.md)."""

    population: int = 50
    iterations: int = 150
    natural_iterations: int = 100
    sync_tolerance: float = 0.02
    samples_per_segment: int = 32
    freespace: bool = False
    name: str = "cpso"

    def plan(self, target: int, goal: tuple[float, float], members: Sequence[MemberState],
             world: World, *, goal_sector: tuple[float, float] | None = None,
             smooth_weight: float = 0.8, seed: int | None = None,
             budget: Budget = UNLIMITED, not_before: float = 0.0) -> CoalitionPlan:
        check_members(members)
        t0 = time.perf_counter()
        seeds = spawn_seeds(seed, (1 + len(_REACH_FACTORS)) * len(members))
        try:
            specs = [leg_spec(LegQuery(m.position, m.heading, goal, m.min_turn_radius,
                                       goal_sector, smooth_weight), world,
                              length_before=m.length_before) for m in members]
        except NoPathError as error:
            return _failed(target, f"no path into the target: {error}")
        natural = solve_specs(specs, world, seeds[: len(members)],
                              PSOOptions(population=self.population,
                                         iterations=self.natural_iterations,
                                         stall_iterations=15, budget=budget),
                              self.samples_per_segment, freespace=self.freespace)
        hard = [k for k, e in enumerate(natural) if not e.feasible]
        if hard and not budget.expired():
            # A tight turn out of the previous target (an obstacle beside it, or a wall) can
            # escape the default swarm: a larger one, on fresh streams, finds some.
            again = solve_specs([specs[k] for k in hard], world,
                                [reseed(seeds[k], _HARD_RESEED) for k in hard],
                                PSOOptions(population=_HARD_SCALE * self.population,
                                           iterations=_HARD_SCALE * self.natural_iterations,
                                           stall_iterations=_HARD_SCALE * 15,
                                           budget=budget),
                                self.samples_per_segment)
            for k, est in zip(hard, again, strict=True):
                if est.feasible:
                    natural[k] = est
        legs = [_Leg(LegGroup([e.info["spec"]], world, self.samples_per_segment),
                     e.info["x"], "natural", True, e.length) for e in natural]
        if not all(e.feasible for e in natural):
            bad = [m.uav for m, e in zip(members, natural, strict=True) if not e.feasible]
            return self._report(target, members, legs, f"no flyable path for UAVs {bad}",
                                world, time.perf_counter() - t0)
        # A window's earliest time (or a precedence's wait) can come after every member's
        # natural arrival: then the reference lengthens too.
        t_ref = max(max((m.length_before + e.length) / m.speed
                        for m, e in zip(members, natural, strict=True)), not_before)
        needed = [m.speed * t_ref - m.length_before for m in members]

        first = list(legs)
        detour: list[int] = []
        for k, (leg, est, want) in enumerate(zip(legs, natural, needed, strict=True)):
            if want - est.length <= _LENGTH_RTOL * want:
                continue
            x = _match(leg.group, leg.x[None], want, _knob_ends)
            if x is not None:
                legs[k] = replace(leg, x=x, mechanism="in-place")
            elif want >= _LOOP_FIRST * est.length and self._loop(legs, k, first[k],
                                                                   members[k], want, world):
                continue
            else:
                detour.append(k)

        cpso_lengths: dict[int, float] = {}
        for attempt, widen in enumerate(_REACH_FACTORS):
            if not detour or (attempt and budget.expired()):
                break
            reaches = [widen * (0.5 * (needed[k] - natural[k].length)
                                + math.dist(specs[k].start, specs[k].goal)
                                + 2.0 * members[k].min_turn_radius) for k in detour]
            found = self._cooperate([replace(specs[k], excursion_reach=r)
                                     for k, r in zip(detour, reaches, strict=True)],
                                    [needed[k] for k in detour],
                                    [seeds[(attempt + 1) * len(members) + k] for k in detour],
                                    world, budget)
            still = []
            for k, (group, candidates, best) in zip(detour, found, strict=True):
                cpso_lengths[members[k].uav] = best
                x = _match(group, candidates, needed[k], _excursion_ends)
                if x is not None:
                    legs[k] = _Leg(group, x, "excursion", True, needed[k])
                    continue
                # Keep the flyable path nearest the need, so that the spread says how far off.
                best = _nearest(group, candidates, needed[k])
                if best is not None and abs(best[1] - needed[k]) < abs(legs[k].length
                                                                       - needed[k]):
                    legs[k] = _Leg(group, best[0], "excursion", False, best[1])
                else:
                    legs[k] = replace(legs[k], reached=False)
                still.append(k)
            detour = still
        detour = [k for k in detour
                  if not self._loop(legs, k, first[k], members[k], needed[k], world)]

        notes = [f"UAV {members[k].uav}: no flyable path of length {needed[k]:.1f} m found "
                 f"(nearest {legs[k].length:.1f} m) for the coalition's earliest common "
                 f"arrival {t_ref:.3f} s"
                 for k in detour]
        jumps = self._smooth(legs, members, world)
        plan = self._report(target, members, legs, "; ".join(notes), world,
                            time.perf_counter() - t0)
        plan.info["max_curvature_jump_before"] = jumps
        plan.info["cpso_lengths"] = cpso_lengths
        plan.info["natural_lengths"] = {m.uav: e.length
                                        for m, e in zip(members, natural, strict=True)}
        return plan

    # ------------------------------------------------------------------ loops and G2

    @staticmethod
    def _loop(legs: list[_Leg], k: int, natural_leg: _Leg, member: MemberState,
              needed: float, world: World) -> bool:
        """Lengthen member k's natural path (made G2 first when possible) to ``needed`` with
        a holding loop; True when one fits (legs[k] is then the looped path)."""
        natural = natural_leg.decoded()
        base = smooth_joins(natural, member.min_turn_radius, world, natural.length()) or natural
        looped = lengthen(base, needed, member.min_turn_radius, world)
        if looped is None:
            return False
        legs[k] = replace(natural_leg, mechanism="loop", reached=True, length=needed,
                          path=looped)
        return True

    @staticmethod
    def _smooth(legs: list[_Leg], members: Sequence[MemberState], world: World
                ) -> dict[int, float]:
        """Repair the curvature jumps of every path at its own length (``loiter.smooth_joins``);
        a repair is kept only when it verifies. Returns the largest jump before, per UAV."""
        before = {}
        for k, (leg, m) in enumerate(zip(legs, members, strict=True)):
            path = leg.decoded()
            before[m.uav] = curvature_jump(path)
            if before[m.uav] * m.min_turn_radius <= _JUMP_DONE:
                continue
            # Held to the verifier's plain clearance rule, as every CPSO path is.
            fixed = smooth_joins(path, m.min_turn_radius, world, path.length(), strict=False)
            if fixed is not None:
                legs[k] = replace(leg, path=fixed)
        return before

    # ------------------------------------------------------------------ CPSO phase

    def _cooperate(self, specs: Sequence[LegSpec], needed: Sequence[float],
                   seeds: Sequence[int], world: World, budget: Budget
                   ) -> list[tuple[LegGroup, np.ndarray, float]]:
        """One sub-swarm per spec against the reference's arrival (Eq. 31 penalty); members
        of one layout share a batched swarm. Per spec: its one-leg group, the exactly
        feasible final personal bests sorted by penalised fitness (or all of them by
        violation when none is feasible), and the best length."""
        out: list[tuple[LegGroup, np.ndarray, float] | None] = [None] * len(specs)
        by_layout: dict[tuple[int, bool, bool], list[int]] = {}
        for k, spec in enumerate(specs):
            by_layout.setdefault(spec.layout, []).append(k)
        options = PSOOptions(population=self.population, iterations=self.iterations,
                             budget=budget)
        for chunk in by_layout.values():
            group = LegGroup([specs[k] for k in chunk], world, self.samples_per_segment)
            target = np.array([needed[k] for k in chunk])
            scale = group.r_min

            def objective(x: np.ndarray, index: np.ndarray, group: LegGroup = group,
                          target: np.ndarray = target, scale: np.ndarray = scale
                          ) -> np.ndarray:
                ev = group.evaluate(x, index)
                gap = (ev.length - target[index][:, None]) / scale[index][:, None]
                # Feasibility first: a flyable path of the wrong length can be matched by the
                # 1-D families, an unflyable one of the right length cannot.
                return (ev.fitness + PENALTY * gap**2
                        + np.where(ev.feasible, 0.0, _INFEASIBLE))

            lower, upper = group.bounds()
            result = minimize(objective, lower, upper,
                              [np.random.default_rng(seeds[k]) for k in chunk], options,
                              _detour_seeds(group, target))
            for p, k in enumerate(chunk):
                single = LegGroup([specs[k]], world, self.samples_per_segment)
                cand = result.pbest_x[p]
                ev = single.evaluate(cand[None], exact=True)
                gap = (ev.length[0] - needed[k]) / specs[k].min_turn_radius
                score = ev.fitness[0] + PENALTY * gap**2
                ok = ev.feasible[0]
                order = (np.flatnonzero(ok)[np.argsort(score[ok])] if ok.any()
                         else np.argsort(ev.violation[0]))
                out[k] = (single, cand[order], float(ev.length[0, order[0]]))
        return [o for o in out if o is not None]

    # ------------------------------------------------------------------ report

    def _report(self, target: int, members: Sequence[MemberState], legs: Sequence[_Leg],
                note: str, world: World, runtime: float) -> CoalitionPlan:
        paths, lengths, times, headings, checks = {}, {}, {}, {}, {}
        for m, leg in zip(members, legs, strict=True):
            path = leg.decoded()
            paths[m.uav] = path
            lengths[m.uav] = path.length()
            times[m.uav] = (m.length_before + lengths[m.uav]) / m.speed
            headings[m.uav] = path.end_pose()[2]
            checks[m.uav] = verify_path(path, world, m.min_turn_radius)
        spread = max(times.values()) - min(times.values())
        feasible = all(ch.ok for ch in checks.values())
        synchronised = spread <= self.sync_tolerance
        messages = [note] if note else []
        bad = [u for u, ch in checks.items() if not ch.ok]
        if bad:
            messages.append(f"paths of UAVs {bad} violate curvature or clearance")
        if not synchronised:
            messages.append(f"arrival spread {spread:.3f} s exceeds {self.sync_tolerance} s")
        status = ("synchronised" if synchronised and feasible
                  else "infeasible" if not feasible else "unsynchronised")
        info: dict[str, Any] = {
            "checks": checks, "runtime": runtime,
            "mechanism": {m.uav: leg.mechanism for m, leg in zip(members, legs, strict=True)},
            "excursion": {m.uav: bool(leg.group.n_excursion)
                          for m, leg in zip(members, legs, strict=True)},
            "reached": {m.uav: leg.reached for m, leg in zip(members, legs, strict=True)},
            "max_curvature_jump": {u: ch.max_curvature_jump for u, ch in checks.items()},
        }
        return CoalitionPlan(target, paths, lengths, times, headings, spread, feasible,
                             synchronised, status, "; ".join(messages), info)


def _detour_seeds(group: LegGroup, needed: np.ndarray) -> np.ndarray:
    """The layout's generic seeds plus symmetric detours sized to the needed length: E at
    u on the first chord (length c) with offset d makes the first chord's two legs about
    sqrt((u c)^2 + d^2) + sqrt(((1 - u) c)^2 + d^2) = c + extra, solved for d at u = 1/2."""
    base = group.seeds()
    x0 = base[:, 0]
    nodes = group.nodes(x0[:, None], np.arange(len(group)))[:, 0]
    first = nodes[:, 2] - nodes[:, 0]  # start to the node after E
    chord = np.abs(first)
    rest = np.abs(np.diff(nodes[:, 2:], axis=-1)).sum(axis=-1)
    extra = np.maximum(needed - chord - rest, 0.0)
    d = np.minimum(0.5 * np.sqrt(np.maximum((chord + extra) ** 2 - chord**2, 0.0)),
                   group.reach)
    rows = []
    for side in (1.0, -1.0):
        for u in (0.5, 0.3, 0.7):
            x = x0.copy()
            x[:, group.excursion_slice.start] = u
            x[:, group.excursion_slice.start + 1] = side * d
            rows.append(x)
    return np.concatenate([np.stack(rows, axis=1), base], axis=1)


# ---------------------------------------------------------------------- 1-D length matching

def _knob_ends(group: LegGroup, x: np.ndarray) -> list[np.ndarray]:
    """Far ends of the in-place families through ``x``: moduli scaled to their bounds, the
    waypoint offsets, and the interior and arrival headings pushed to either bound."""
    lo, hi = (b[0] for b in group.bounds())
    ends = []
    ratios = group.ratio_slice
    for bound in (hi, lo):
        scale = np.min(bound[ratios] / x[ratios]) if bound is hi else np.max(
            bound[ratios] / x[ratios])
        end = x.copy()
        end[ratios] = np.clip(x[ratios] * scale, lo[ratios], hi[ratios])
        ends.append(end)
    for block in (group.offset_slice, group.heading_slice,
                  slice(group.arrival_index, group.arrival_index + 1)):
        if block.stop > block.start:
            for bound in (hi, lo):
                end = x.copy()
                end[block] = bound[block]
                ends.append(end)
    return ends


def _excursion_ends(group: LegGroup, x: np.ndarray) -> list[np.ndarray]:
    """Families through ``x`` of an excursion layout: the offset d out to its bound on the
    same side and back to 0, the position u to either end, then the in-place families."""
    lo, hi = (b[0] for b in group.bounds())
    u_at, d_at = group.excursion_slice.start, group.excursion_slice.start + 1
    ends = []
    for value in ((hi[d_at] if x[d_at] >= 0 else lo[d_at]), 0.0):
        end = x.copy()
        end[d_at] = value
        ends.append(end)
    for value in (lo[u_at], hi[u_at]):
        end = x.copy()
        end[u_at] = value
        ends.append(end)
    return ends + _knob_ends(group, x)


def _match(group: LegGroup, candidates: np.ndarray, needed: float,
           ends: Any) -> np.ndarray | None:
    """A feasible vector of length ``needed`` (to _LENGTH_RTOL) on a segment from one of the
    best feasible candidates (n, dim) towards a candidate on the other side of ``needed`` or
    the end of one of its 1-D families ``ends(group, x)``; None if no segment brackets it."""
    ev = group.evaluate(candidates[None], exact=True)
    ok, length = ev.feasible[0], ev.length[0]
    feasible = np.flatnonzero(ok)
    if feasible.size == 0:
        return None
    for k in feasible[np.abs(length[feasible] - needed) <= _LENGTH_RTOL * needed]:
        if verify_path(group.decode(candidates[k]), group.world, float(group.r_min[0])).ok:
            return candidates[k].copy()
    lo, hi = (b[0] for b in group.bounds())
    span = np.maximum(hi - lo, 1e-12)
    anchors = feasible[np.argsort(np.abs(length[feasible] - needed))][:_ANCHORS]
    for a in anchors:
        below = length[a] < needed
        other = feasible[(length[feasible] < needed) != below]
        near = other[np.argsort(np.linalg.norm((candidates[other] - candidates[a]) / span,
                                               axis=1))][:_PARTNERS]
        for end in [*candidates[near], *ends(group, candidates[a])]:
            x = _bracket(group, candidates[a], end, needed)
            if x is not None:
                return x
    return None


def _bracket(group: LegGroup, start: np.ndarray, end: np.ndarray, needed: float
             ) -> np.ndarray | None:
    """Scan start + s (end - start), s in [0, 1], along its feasible run from ``start``
    (feasible); bisect each sub-interval whose lengths straddle ``needed`` in turn (one may
    hold a jump of the least-energy Hermite branch rather than a root) and return the first
    root whose path also passes the dense 1 m check."""
    s = np.linspace(0.0, 1.0, _SCAN_POINTS)
    grid = start[None] + s[:, None] * (end - start)[None]
    ev = group.evaluate(grid[None], exact=True)
    ok, length = ev.feasible[0], ev.length[0]
    run = int(np.argmin(ok)) if not ok.all() else ok.size
    above = length[:run] >= needed
    for j in np.flatnonzero(above[:-1] != above[1:]):
        x = _bisect(group, grid[j], grid[j + 1], bool(above[j]), needed)
        if x is not None and verify_path(group.decode(x), group.world,
                                        float(group.r_min[0])).ok:
            return x
    return None


def _bisect(group: LegGroup, a: np.ndarray, b: np.ndarray, a_above: bool, needed: float
            ) -> np.ndarray | None:
    for _ in range(80):
        mid = 0.5 * (a + b)
        e = group.evaluate(mid[None, None], exact=True)
        if not e.feasible[0, 0]:
            return None
        value = float(e.length[0, 0])
        if abs(value - needed) <= _LENGTH_RTOL * needed:
            return mid
        if (value >= needed) == a_above:
            a = mid
        else:
            b = mid
    return None


def _nearest(group: LegGroup, candidates: np.ndarray, needed: float
             ) -> tuple[np.ndarray, float] | None:
    """The flyable candidate (exact check and dense 1 m check) whose length is nearest
    ``needed``, with its length; None if none is flyable."""
    ev = group.evaluate(candidates[None], exact=True)
    ok = np.flatnonzero(ev.feasible[0])
    for k in ok[np.argsort(np.abs(ev.length[0, ok] - needed))]:
        if verify_path(group.decode(candidates[k]), group.world, float(group.r_min[0])).ok:
            return candidates[k].copy(), float(ev.length[0, k])
    return None


def _failed(target: int, message: str) -> CoalitionPlan:
    return CoalitionPlan(target, {}, {}, {}, {}, math.inf, False, False, "no-path", message)


@register_planner("cpso", doc="simultaneous-arrival paths by cooperative PSO (Section 4.3)",
                  options=options_from(CPSOPlanner, "planner", {
    "population": "particles per member's sub-swarm in the cooperative phase",
    "iterations": "iterations of the cooperative phase",
    "natural_iterations": "iterations for each member's natural (shortest) path",
    "sync_tolerance": "arrival spread accepted as synchronised (s)",
    "samples_per_segment": "samples per PH segment of the clearance rule",
    "freespace": "natural paths from the free-space table where it answers"}), limits=(
    SizeLimit("coalitions to plan (targets)", targets, 500, "use --planner none"),
    SizeLimit("UAVs", uavs, 100, "use --planner none")))
def make_cpso(**options: Any) -> CPSOPlanner:
    known = {"population", "iterations", "natural_iterations", "sync_tolerance",
             "samples_per_segment", "freespace"}
    unknown = set(options) - known
    if unknown:
        raise OptionValueError(f"unknown cpso options {sorted(unknown)} (known: {sorted(known)})")
    return CPSOPlanner(**options)
