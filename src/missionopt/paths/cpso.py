"""The ``cpso`` coalition planner: cooperative PSO for simultaneous arrival (Section 4.3).

1. *Natural paths.* Each member's own best path to the target (the ph-pso problem, with
   J_length = (L_before + L) / (L_before + L_ref), Eq. 29) gives its earliest arrival
   t_i = (L_before_i + L_i) / V_i.
2. *Reachable lengths.* The latest natural arrival T is the first reference. A member that must
   fly more than ``lengthen_threshold`` (relative) beyond its natural path gets an *excursion
   node* off its first chord (see :mod:`.shape`): the path detours through it, every segment
   still a PH quintic under the curvature bound. Its reach is set so that the reachable
   interval [L_i, ~2 reach + chord] contains the needed V_i T - L_before_i; so the intervals of
   all members overlap at T before the cooperative search starts.
3. *CPSO.* One sub-swarm per member (Eq. 27). Each iteration every sub-swarm's global best is
   its representative; the representative arriving last is the reference p_ref, and every
   particle of the other sub-swarms pays Eq. 31's penalty 100 |L_ij - L_ref|^2 in the cost's
   own units: the length gap V_i t_ref - (L_before_i + L_ij), in metres of flight at the
   member's speed, divided by the member's J_length scale L_before_i + L_ref,i. Personal bests
   are rescored whenever the reference changes.
4. *Exact refinement.* Lengths are closed-form, so each non-reference member's arrival is then
   matched to the reference by a 1-D search: the excursion offset d (or, without an excursion,
   a common scale of its moduli) is scanned for a feasible bracket of the needed length and
   bisected to 1e-9 relative. Candidates are checked with the exact curvature maximum and the
   sampled clearance rule of :mod:`.shape`; the final paths are re-checked at 1 m spacing.

The plan is ``synchronised`` when the arrival spread is within ``sync_tolerance`` seconds, and
``feasible`` when every path passes the exact checks; otherwise ``message`` says why.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..geometry import NoPathError, PHPath, World
from .base import CoalitionPlan, LegQuery, MemberState, register_planner, spawn_seeds
from .estimators import solve_specs
from .pso import PSOOptions, Swarm
from .shape import PENALTY, LegGroup, check_path, leg_spec


@dataclass
class _Member:
    state: MemberState
    group: LegGroup
    swarm: Swarm
    pbest_raw: np.ndarray
    pbest_len: np.ndarray
    scale: float


@dataclass
class CPSOPlanner:
    """Options: sub-swarm ``population`` and ``iterations`` of the cooperative phase,
    ``natural_iterations`` for the natural paths, ``lengthen_threshold``, ``sync_tolerance``
    (seconds) and ``samples_per_segment`` of the clearance rule."""

    population: int = 50
    iterations: int = 150
    natural_iterations: int = 100
    lengthen_threshold: float = 0.03
    sync_tolerance: float = 0.02
    samples_per_segment: int = 32
    name: str = "cpso"

    def plan(self, target: int, goal: tuple[float, float], members: Sequence[MemberState],
             world: World, *, goal_sector: tuple[float, float] | None = None,
             smooth_weight: float = 0.8, seed: int | None = None,
             time_limit: float | None = None) -> CoalitionPlan:
        if not members:
            raise ValueError("a coalition needs at least one member")
        if len({m.uav for m in members}) != len(members):
            raise ValueError("coalition members must have distinct uav ids")
        t0 = time.perf_counter()
        seeds = spawn_seeds(seed, 3 * len(members))
        try:
            specs = [leg_spec(LegQuery(m.position, m.heading, goal, m.min_turn_radius,
                                       goal_sector, smooth_weight), world,
                              length_before=m.length_before) for m in members]
        except NoPathError as error:
            return _failed(target, f"no path into the target: {error}")
        natural = solve_specs(specs, world, seeds[: len(members)],
                              PSOOptions(population=self.population,
                                         iterations=self.natural_iterations,
                                         stall_iterations=15),
                              self.samples_per_segment)
        arrival = [(m.length_before + e.length) / m.speed for m, e in zip(members, natural,
                                                                          strict=True)]
        t_ref = max(arrival)
        crew: list[_Member] = []
        for k, (m, spec, est) in enumerate(zip(members, specs, natural, strict=True)):
            needed = m.speed * t_ref - m.length_before
            extra = needed - est.length
            if extra > self.lengthen_threshold * est.length:
                reach = 0.5 * extra + math.dist(spec.start, spec.goal) + 2.0 * m.min_turn_radius
                spec = replace(spec, excursion_reach=reach)
                group = LegGroup([spec], world, self.samples_per_segment)
                start = group.seeds()
            else:
                group = LegGroup([spec], world, self.samples_per_segment)
                start = np.concatenate([est.info["x"][None, None], group.seeds()], axis=1)
            lower, upper = group.bounds()
            options = PSOOptions(population=self.population, iterations=self.iterations)
            swarm = Swarm(lower, upper, np.random.default_rng(seeds[len(members) + k]), options,
                          start)
            crew.append(_Member(m, group, swarm, np.full(self.population, np.inf),
                                np.zeros(self.population), spec.length_before + spec.ref_length))
        self._cooperate(crew, t0, time_limit)
        paths, xs = self._finish(crew)
        refined, note = self._refine(crew, xs)
        return self._report(target, crew, refined, note, world, paths,
                            time.perf_counter() - t0)

    # ------------------------------------------------------------------ CPSO phase

    def _penalties(self, crew: Sequence[_Member], lengths: Sequence[np.ndarray],
                   ref: int) -> list[np.ndarray]:
        t_ref = (crew[ref].state.length_before + crew[ref].pbest_len[
            np.argmin(crew[ref].pbest_raw)]) / crew[ref].state.speed
        out = []
        for i, (c, length) in enumerate(zip(crew, lengths, strict=True)):
            if i == ref:
                out.append(np.zeros_like(length))
                continue
            gap = c.state.speed * t_ref - (c.state.length_before + length)
            out.append(PENALTY * (gap / c.scale) ** 2)
        return out

    def _reference(self, crew: Sequence[_Member]) -> int:
        times = [(c.state.length_before + c.pbest_len[np.argmin(c.pbest_raw)]) / c.state.speed
                 for c in crew]
        return int(np.argmax(times))

    def _cooperate(self, crew: Sequence[_Member], t0: float, time_limit: float | None) -> None:
        one = np.array([0])
        for it in range(self.iterations + 1):
            if time_limit is not None and time.perf_counter() - t0 > time_limit:
                break
            evals = [c.group.evaluate(c.swarm.x, one) for c in crew]
            if it == 0:
                for c, ev in zip(crew, evals, strict=True):
                    c.pbest_raw, c.pbest_len = ev.fitness[0].copy(), ev.length[0].copy()
                    c.swarm.pbest_x[0] = c.swarm.x[0]
            ref = self._reference(crew)
            pen_now = self._penalties(crew, [ev.length[0] for ev in evals], ref)
            pen_best = self._penalties(crew, [c.pbest_len for c in crew], ref)
            for c, ev, pn, pb in zip(crew, evals, pen_now, pen_best, strict=True):
                now = ev.fitness[0] + pn
                best = c.pbest_raw + pb
                take = now < best
                c.pbest_raw = np.where(take, ev.fitness[0], c.pbest_raw)
                c.pbest_len = np.where(take, ev.length[0], c.pbest_len)
                c.swarm.pbest_x[0] = np.where(take[:, None], c.swarm.x[0], c.swarm.pbest_x[0])
                c.swarm.pbest_f[0] = np.minimum(now, best)
                c.swarm.refresh_gbest(one)
                if it < self.iterations:
                    c.swarm.step(one)

    def _finish(self, crew: Sequence[_Member]) -> tuple[list[PHPath], list[np.ndarray]]:
        """Per member the best exactly-feasible personal best under the final penalty."""
        ref = self._reference(crew)
        evals = [c.group.evaluate(c.swarm.pbest_x, np.array([0]), exact=True) for c in crew]
        pens = self._penalties(crew, [ev.length[0] for ev in evals], ref)
        xs = []
        for c, ev, pen in zip(crew, evals, pens, strict=True):
            score = np.where(ev.feasible[0], ev.fitness[0] + pen, np.inf)
            best = int(np.argmin(score)) if np.isfinite(score).any() else int(
                np.argmin(ev.violation[0]))
            xs.append(c.swarm.pbest_x[0, best].copy())
        return [c.group.decode(x) for c, x in zip(crew, xs, strict=True)], xs

    # ------------------------------------------------------------------ exact refinement

    def _refine(self, crew: Sequence[_Member], xs: list[np.ndarray]
                ) -> tuple[list[np.ndarray], str]:
        lengths = [float(c.group.evaluate(x[None, None]).length[0, 0])
                   for c, x in zip(crew, xs, strict=True)]
        times = [(c.state.length_before + L) / c.state.speed
                 for c, L in zip(crew, lengths, strict=True)]
        ref = int(np.argmax(times))
        t_ref = times[ref]
        notes = []
        out = list(xs)
        for i, c in enumerate(crew):
            if i == ref:
                continue
            needed = c.state.speed * t_ref - c.state.length_before
            found = None
            for knob in _knobs(c.group, xs[i]):
                found = _match_length(c.group, knob, needed)
                if found is not None:
                    break
            if found is None:
                notes.append(f"UAV {c.state.uav}: no flyable path of length {needed:.1f} m")
            else:
                out[i] = found
        return out, "; ".join(notes)

    def _report(self, target: int, crew: Sequence[_Member], xs: Sequence[np.ndarray],
                note: str, world: World, cpso_paths: Sequence[PHPath],
                runtime: float) -> CoalitionPlan:
        paths, lengths, times, headings, checks = {}, {}, {}, {}, {}
        for c, x in zip(crew, xs, strict=True):
            path = c.group.decode(x)
            uav = c.state.uav
            paths[uav] = path
            lengths[uav] = path.length()
            times[uav] = (c.state.length_before + lengths[uav]) / c.state.speed
            headings[uav] = path.end_pose()[2]
            checks[uav] = check_path(path, world, c.state.min_turn_radius)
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
        info: dict[str, Any] = {"checks": checks, "runtime": runtime,
                                "cpso_lengths": {c.state.uav: p.length()
                                                 for c, p in zip(crew, cpso_paths, strict=True)},
                                "excursion": {c.state.uav: bool(c.group.n_excursion)
                                              for c in crew}}
        return CoalitionPlan(target, paths, lengths, times, headings, spread, feasible,
                             synchronised, status, "; ".join(messages), info)


def _knobs(group: LegGroup, x: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """1-D families x(s) for the refinement: (grid of vectors (n, dim), parameter grid)."""
    lower, upper = group.bounds()
    lo, hi = lower[0], upper[0]
    families = []
    if group.n_excursion:
        k = group.excursion_slice.start + 1
        sign = 1.0 if x[k] >= 0 else -1.0
        d = np.linspace(0.0, hi[k], 257) * sign
        grid = np.repeat(x[None], d.size, axis=0)
        grid[:, k] = d
        families.append((grid, d))
    scale = np.linspace(0.3, 3.0, 257)
    grid = np.repeat(x[None], scale.size, axis=0)
    grid[:, group.ratio_slice] = np.clip(x[group.ratio_slice] * scale[:, None],
                                         lo[group.ratio_slice], hi[group.ratio_slice])
    families.append((grid, scale))
    return families


def _match_length(group: LegGroup, knob: tuple[np.ndarray, np.ndarray], needed: float
                  ) -> np.ndarray | None:
    """Scan a family for neighbouring feasible vectors whose lengths bracket ``needed`` and
    bisect between them (linear interpolation of the vectors, which is what the families are)."""
    grid, _ = knob
    ev = group.evaluate(grid[None], exact=True)
    length, ok = ev.length[0], ev.feasible[0]
    above = length >= needed
    pairs = np.flatnonzero(ok[:-1] & ok[1:] & (above[:-1] != above[1:]))
    for j in pairs:
        a, b = grid[j].copy(), grid[j + 1].copy()
        fa_above = bool(above[j])
        for _ in range(60):
            mid = 0.5 * (a + b)
            e = group.evaluate(mid[None, None], exact=True)
            if not e.feasible[0, 0]:
                break
            if (e.length[0, 0] >= needed) == fa_above:
                a = mid
            else:
                b = mid
            if abs(e.length[0, 0] - needed) <= 1e-9 * needed:
                return mid
        else:
            return 0.5 * (a + b)
    return None


def _failed(target: int, message: str) -> CoalitionPlan:
    return CoalitionPlan(target, {}, {}, {}, {}, math.inf, False, False, "no-path", message)


@register_planner("cpso")
def make_cpso(**options: Any) -> CPSOPlanner:
    known = {"population", "iterations", "natural_iterations", "lengthen_threshold",
             "sync_tolerance", "samples_per_segment"}
    unknown = set(options) - known
    if unknown:
        raise ValueError(f"unknown cpso options {sorted(unknown)} (known: {sorted(known)})")
    return CPSOPlanner(**options)
