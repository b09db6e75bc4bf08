"""Leg-length estimators: ``straight``, ``visgraph`` and ``ph-pso`` (the paper's Section 4.2).

* ``straight``: the Euclidean distance (the paper's baseline); no path.
* ``visgraph``: the shortest obstacle-free polyline around the inflated obstacles; a lower
  bound on any flyable path that ignores turning. Waypoints in ``info["waypoints"]``.
* ``ph-pso``: a PH-quintic path through the visibility-graph waypoints whose moduli and
  headings are chosen by PSO (population 50, c1 = c2 = 2) to minimise Eq. 25 under the
  curvature and clearance constraints (penalty Eq. 26); see :mod:`.shape` for the formulation.
  Legs of the same layout are optimised together in one batched swarm; each leg has its own
  random stream (spawned from the seed by its position in the query list), so a leg's answer
  does not depend on which other legs share its batch. After the PSO the personal bests are
  re-checked with the exact curvature maximum and the best feasible one is returned. A leg with
  no feasible particle (typically a goal close behind the start pose, which needs a loop) is
  solved again with an excursion node (reach ``4 R_min + 2 chord``), and one that is still
  infeasible twice more with fresh seeds derived from its own; if all fail the
  least-violating answer is returned with ``feasible=False`` and its violation. With
  ``freespace`` the free-space table (:mod:`.freespace`) answers the legs it covers first.
  Given a ``budget`` (:class:`missionopt.budget.Budget`), each swarm batch gets an even share
  of what is left of it; a batch that would start after it expired is not optimised: its
  legs get their visibility-graph length (a lower bound) with status ``time-limit``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..geometry import NoPathError, World
from ..legs import straight_legs
from ..limits import PH_PSO_LEGS, SizeLimit, distinct_legs, visgraph_legs
from ..registry import OptionValueError, options_from
from .base import LegEstimate, LegQuery, register_estimator, spawn_seeds
from .freespace import spec_answers, table_answers
from .pso import PSOOptions, minimize
from .shape import LegGroup, LegSpec, leg_spec
from .verify import verify_path


def _no_path(error: Exception) -> LegEstimate:
    return LegEstimate(length=math.inf, feasible=False, status="no-path",
                       info={"message": str(error)})


@dataclass
class StraightEstimator:
    name: str = "straight"

    def estimate_many(self, queries: Sequence[LegQuery], world: World,
                      seed: int | None = None) -> list[LegEstimate]:
        out = []
        for q in queries:
            dx, dy = q.goal[0] - q.start[0], q.goal[1] - q.start[1]
            out.append(LegEstimate(length=math.hypot(dx, dy), arrival_heading=math.atan2(dy, dx),
                                   status="ok"))
        return out


@dataclass
class VisgraphEstimator:
    name: str = "visgraph"

    def estimate_many(self, queries: Sequence[LegQuery], world: World,
                      seed: int | None = None) -> list[LegEstimate]:
        out = []
        for q in queries:
            try:
                length, waypoints = world.shortest_path(q.start, q.goal)
            except NoPathError as error:
                out.append(_no_path(error))
                continue
            last = waypoints[-1] - waypoints[-2]
            out.append(LegEstimate(length=length,
                                   arrival_heading=math.atan2(last[1], last[0]),
                                   status="ok", info={"waypoints": waypoints}))
        return out


@dataclass
class PHPSOEstimator:
    """The ph-pso estimator: one PSO swarm per leg over the PH leg parametrisation (its
    options are documented by its registration's schema; the pipeline's leg estimation turns
    ``freespace`` on). ``budget`` bounds its swarms (the pipeline's estimate share), not an
    option."""

    population: int = 50
    iterations: int = 100
    stall_iterations: int = 10
    samples_per_segment: int = 32
    batch_size: int = 128
    verify: bool = False
    freespace: bool = False
    name: str = "ph-pso"
    budget: Budget = UNLIMITED

    def options(self) -> PSOOptions:
        return PSOOptions(population=self.population, iterations=self.iterations,
                          stall_iterations=self.stall_iterations, budget=self.budget)

    def estimate_many(self, queries: Sequence[LegQuery], world: World,
                      seed: int | None = None) -> list[LegEstimate]:
        return self.estimate_seeded(queries, world, spawn_seeds(seed, len(queries)))

    def estimate_seeded(self, queries: Sequence[LegQuery], world: World,
                        seeds: Sequence[int]) -> list[LegEstimate]:
        """Like ``estimate_many`` with one explicit seed per query."""
        results: list[LegEstimate | None] = [None] * len(queries)
        specs = leg_specs(queries, world)
        for k, q in enumerate(queries):
            if specs[k] is None:
                try:
                    specs[k] = leg_spec(q, world)
                except NoPathError as error:
                    results[k] = _no_path(error)
        if self.freespace:
            for k, answer in enumerate(table_answers(queries, world, specs)):
                # A table curve the 1 m check rejects goes to the full estimator.
                if answer is not None and (not self.verify or self._verified(answer, queries[k],
                                                                             world)):
                    results[k] = answer
        todo = [k for k in range(len(queries)) if results[k] is None]
        solved = solve_specs([specs[k] for k in todo], world,  # type: ignore[misc]
                             [seeds[k] for k in todo], self.options(),
                             self.samples_per_segment, self.batch_size,
                             lower_bound_when_late=True)
        for k, est in zip(todo, solved, strict=True):
            if self.verify and est.path is not None and not self._verified(est, queries[k],
                                                                            world):
                est.feasible, est.status = False, "infeasible"
            results[k] = est
        return [r for r in results if r is not None]

    @staticmethod
    def _verified(est: LegEstimate, query: LegQuery, world: World) -> bool:
        """Re-check ``est``'s path at 1 m spacing (kept in ``info["check"]``)."""
        check = verify_path(est.path, world, query.min_turn_radius)  # type: ignore[arg-type]
        est.info["check"] = check
        return check.ok


def leg_specs(queries: Sequence[LegQuery], world: World) -> list[LegSpec | None]:
    """``leg_spec`` of every query whose chord is its shortest path (one vectorised test),
    exactly as ``leg_spec`` builds it; None for the others."""
    if not queries:
        return []
    ends = np.array([(*q.start, *q.goal) for q in queries], dtype=float).reshape(-1, 4)
    direct = world.direct(ends[:, :2], ends[:, 2:])
    no_waypoints = np.zeros((0, 2))
    return [LegSpec(start=(float(q.start[0]), float(q.start[1])),
                    start_heading=float(q.start_heading),
                    goal=(float(q.goal[0]), float(q.goal[1])),
                    min_turn_radius=float(q.min_turn_radius), waypoints=no_waypoints.copy(),
                    ref_length=max(float(np.linalg.norm(ends[k, 2:] - ends[k, :2])),
                                   float(q.min_turn_radius)),
                    goal_sector=q.goal_sector, smooth_weight=float(q.smooth_weight))
            if direct[k] and q.min_turn_radius > 0 else None
            for k, q in enumerate(queries)]


def solve_specs(specs: Sequence[LegSpec], world: World, seeds: Sequence[int],
                options: PSOOptions, samples_per_segment: int = 32,
                batch_size: int = 128, lower_bound_when_late: bool = False,
                freespace: bool = False) -> list[LegEstimate]:
    """PSO for each leg spec (batched by layout); one LegEstimate per spec, in order.
    Infeasible legs without an excursion node are retried with one (module notes), and legs
    still infeasible with ``RESEEDS`` fresh seeds, unless ``options.budget`` expired.
    ``lower_bound_when_late``: batches after it expired get the visibility-graph length
    instead of a path (module notes). With ``freespace`` the free-space table answers the
    specs it covers (:mod:`.freespace`)."""
    if freespace:
        table = spec_answers(specs, world)
        rest = [k for k, a in enumerate(table) if a is None]
        solved = iter(solve_specs([specs[k] for k in rest], world, [seeds[k] for k in rest],
                                  options, samples_per_segment, batch_size,
                                  lower_bound_when_late))
        return [a if a is not None else next(solved) for a in table]
    out = _solve_looping(specs, world, seeds, options, samples_per_segment, batch_size,
                         lower_bound_when_late)
    # A swarm can miss a tight flyable leg (a turn back near a wall): fresh streams, twice.
    for attempt in range(1, RESEEDS + 1):
        bad = [k for k, e in enumerate(out) if not e.feasible and e.status != "time-limit"]
        if not bad or options.budget.expired():
            break
        again = _solve_looping([specs[k] for k in bad], world,
                               [reseed(seeds[k], attempt) for k in bad], options,
                               samples_per_segment, batch_size, lower_bound_when_late)
        for k, est in zip(bad, again, strict=True):
            if est.status != "time-limit" and (
                    est.feasible or est.info["violation"] < out[k].info["violation"]):
                out[k] = est
    return out


RESEEDS = 2


def reseed(seed: int, attempt: int) -> int:
    """The seed of a leg's ``attempt``-th retry, derived from its own seed."""
    return int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])


def _solve_looping(specs: Sequence[LegSpec], world: World, seeds: Sequence[int],
                   options: PSOOptions, samples_per_segment: int, batch_size: int,
                   lower_bound_when_late: bool) -> list[LegEstimate]:
    """PSO for each spec; infeasible ones without an excursion node are tried with one."""
    out = _solve_batched(specs, world, seeds, options, samples_per_segment, batch_size,
                         lower_bound_when_late)
    retry = [k for k, e in enumerate(out) if not e.feasible and specs[k].excursion_reach == 0.0
             and e.status != "time-limit"]
    if retry and not options.budget.expired():
        wider = [replace(specs[k], excursion_reach=4.0 * specs[k].min_turn_radius
                         + 2.0 * math.dist(specs[k].start, specs[k].goal)) for k in retry]
        again = _solve_batched(wider, world, [seeds[k] for k in retry], options,
                               samples_per_segment, batch_size, lower_bound_when_late)
        for k, est in zip(retry, again, strict=True):
            if est.feasible or est.info["violation"] < out[k].info["violation"]:
                out[k] = est
    return out


def _solve_batched(specs: Sequence[LegSpec], world: World, seeds: Sequence[int],
                   options: PSOOptions, samples_per_segment: int,
                   batch_size: int, lower_bound_when_late: bool = False) -> list[LegEstimate]:
    out: list[LegEstimate | None] = [None] * len(specs)
    by_layout: dict[tuple[int, bool, bool], list[int]] = {}
    for k, spec in enumerate(specs):
        by_layout.setdefault(spec.layout, []).append(k)
    chunks = [members[start : start + batch_size] for members in by_layout.values()
              for start in range(0, len(members), batch_size)]
    for n, chunk in enumerate(chunks):
        if lower_bound_when_late and options.budget.expired():
            for k in chunk:
                out[k] = LegEstimate(length=specs[k].ref_length, feasible=False,
                                     status="time-limit",
                                     info={"message": "not estimated: time limit"})
            continue
        group = LegGroup([specs[k] for k in chunk], world, samples_per_segment)
        rngs = [np.random.default_rng(seeds[k]) for k in chunk]
        share = replace(options, budget=options.budget.share(1.0 / (len(chunks) - n)))
        for k, est in zip(chunk, solve_group(group, rngs, share), strict=True):
            out[k] = est
    return [e for e in out if e is not None]


def solve_group(group: LegGroup, rngs: Sequence[np.random.Generator],
                options: PSOOptions, seeds: np.ndarray | None = None) -> list[LegEstimate]:
    """Optimise every leg of a group; returns the exact-checked best per leg."""
    lower, upper = group.bounds()
    result = minimize(lambda x, idx: group.evaluate(x, idx).fitness, lower, upper, rngs,
                      options, group.seeds() if seeds is None else seeds)
    return [finish(group, p, result.pbest_x[p], {"iterations": int(result.iterations[p]),
                                                  "pso_status": result.status[p],
                                                  "runtime": result.runtime})
            for p in range(len(group))]


def finish(group: LegGroup, p: int, candidates: np.ndarray,
           info: dict[str, Any] | None = None) -> LegEstimate:
    """Re-check candidate vectors (n, dim) of leg ``p`` exactly; the best feasible one (or the
    least-violating one) as a LegEstimate with its decision vector in ``info["x"]``."""
    ev = group.evaluate(candidates[None], np.array([p]), exact=True)
    feasible = ev.feasible[0]
    if feasible.any():
        best = int(np.flatnonzero(feasible)[np.argmin(ev.fitness[0, feasible])])
    else:
        best = int(np.argmin(ev.violation[0]))
    x = candidates[best].copy()
    spec = group.specs[p]
    ok = bool(feasible[best])
    return LegEstimate(
        length=float(ev.length[0, best]),
        path=group.decode(x, p),
        arrival_heading=float(ev.arrival_heading[0, best]),
        cost=float(ev.cost[0, best]),
        feasible=ok,
        status="ok" if ok else "infeasible",
        info={**(info or {}), "x": x, "spec": spec, "ref_length": spec.ref_length,
              "violation": float(ev.violation[0, best]),
              "max_curvature": float(ev.curvature[0, best]),
              "max_curvature_jump": float(ev.join_jump[0, best]) / spec.min_turn_radius,
              "waypoints": spec.waypoints},
    )


@register_estimator("straight", doc="Euclidean leg lengths (the paper's baseline; no geometry)",
                    table=straight_legs, options=())
def make_straight(**options: Any) -> StraightEstimator:
    if options:
        raise OptionValueError(f"straight estimator takes no options, got {sorted(options)}")
    return StraightEstimator()


@register_estimator("visgraph", doc="shortest obstacle-free polyline (visibility graph)",
                    options=(), limits=(
    SizeLimit("shortest-path legs (N*M + M*(M-1))", visgraph_legs, 200_000,
              "use --estimator straight"),))
def make_visgraph(**options: Any) -> VisgraphEstimator:
    if options:
        raise OptionValueError(f"visgraph estimator takes no options, got {sorted(options)}")
    return VisgraphEstimator()


@register_estimator("ph-pso", doc="flyable PH-curve legs by PSO (Section 4.2)", time_budget=True,
                    freespace=True,
                    options=options_from(PHPSOEstimator, "estimator", {
    "population": "particles per leg's swarm",
    "iterations": "PSO iterations at most",
    "stall_iterations": "stop a swarm after this many iterations without a better leg",
    "samples_per_segment": "samples per PH segment of the clearance check",
    "batch_size": "legs per swarm batch",
    "verify": "re-check each path at 1 m spacing with the world",
    "freespace": "answer legs whose chord is clear from the scale-free free-space table when "
                 "its curve passes the exact re-check in this world"}),
                    limits=(SizeLimit("distinct PH legs (N*M + R*M*(M-1))", distinct_legs,
                                      PH_PSO_LEGS, "use --estimator straight or visgraph"),))
def make_ph_pso(**options: Any) -> PHPSOEstimator:
    known = {"population", "iterations", "stall_iterations", "samples_per_segment",
             "batch_size", "verify", "freespace", "budget"}  # budget: from get_estimator
    unknown = set(options) - known
    if unknown:
        raise OptionValueError(f"unknown ph-pso options {sorted(unknown)} (known: {sorted(known)})")
    return PHPSOEstimator(**options)
