"""Leg tables: every leg an ``AllocationProblem`` needs, estimated once and cached.

``leg_table`` fills ``start_leg[i, j]`` (UAV i's start pose to target j) and ``leg[i, m, j]``
(target m to target j). Target-to-target legs depend on the UAV only through its turning radius,
so they are estimated once per distinct radius and shared.

Start heading at a target. The heading with which a UAV leaves target m is its arrival heading
there, which depends on where it came from - unknown until the allocation fixes the sequence.
The table uses the bearing of the first visibility-graph segment from m towards j (the straight
bearing when the corridor is clear; inside m's entry sector when it has one, clipped to the
nearest sector edge): it is what a UAV heading on to j would choose if its arrival heading at m
were free, and it keeps the table independent of the unknown previous leg. The estimate is
therefore optimistic about the turn at m; the coalition planner plans the real one.
Under a budget with a deadline the legs are estimated in chunks, and once it has expired the
rest get their chord length and straight bearing at once (status ``time-limit``), as legs on
demand do.

Seeds. Each leg's seed is derived from the table seed and the leg's query (positions, headings,
radius, sector, weight), not from its position in a list, so the same leg gets the same answer
in any table or order, and a cache hit returns exactly what a recomputation would.
Estimators that expose ``estimate_seeded(queries, world, seeds)`` (``ph-pso`` does) get all
uncached legs in one call; others are called one leg at a time.

Parallel tables. With ``jobs > 1`` the uncached legs are cut into chunks that spawned worker
processes estimate (each worker gets the estimator and the world once). Because every answer
depends only on its query and its seed, the table is the same for any ``jobs``. A worker costs
a second or two to start and builds its own NLPs (ph-ipopt), so parallel tables pay off for
the PH estimators on tables of a few hundred legs and more.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Mapping, MutableMapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..budget import UNLIMITED, Budget
from ..faults import check_estimates, solver_call
from ..geometry import NoPathError, World
from ..legs import LegRequest, LegsOnDemand, LegTable, straight_legs
from . import get_estimator
from .base import Estimator, LegEstimate, LegQuery
from .estimators import StraightEstimator

if TYPE_CHECKING:
    from ..scenario import Scenario, Target

CacheKey = tuple[str, LegQuery, int]
LegCache = MutableMapping[CacheKey, LegEstimate]


@dataclass
class LegTableResult:
    """The table and the estimates behind it: ``estimates[("start", i, j)]`` and
    ``estimates[("leg", i, m, j)]`` (target legs shared by UAVs of equal turning radius)."""

    table: LegTable
    estimates: dict[tuple[Any, ...], LegEstimate] = field(default_factory=dict)

    def infeasible(self) -> list[tuple[Any, ...]]:
        """Keys of legs whose estimate is not a flyable, obstacle-free path."""
        return [k for k, e in self.estimates.items() if not e.feasible]


def query_seed(seed: int | None, query: LegQuery) -> int:
    """A reproducible seed for one leg from the table seed and the query's data."""
    values = [*query.start, query.start_heading, *query.goal, query.min_turn_radius,
              query.smooth_weight, *(query.goal_sector or (math.nan, math.nan))]
    words = np.frombuffer(struct.pack(f"<{len(values)}d", *values), dtype=np.uint32)
    entropy = [0 if seed is None else int(seed), *words.tolist()]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def estimate_legs(queries: Sequence[LegQuery], estimator: str | Estimator, world: World,
                  seed: int | None = None, cache: LegCache | None = None,
                  jobs: int = 1) -> list[LegEstimate]:
    """Estimates for arbitrary queries, in order, using and filling ``cache``; ``jobs``
    worker processes share the uncached legs (module notes).

    With ``seed=None`` the legs get fresh entropy (different answers each call)."""
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    est = get_estimator(estimator) if isinstance(estimator, str) else estimator
    base = int(np.random.SeedSequence().generate_state(1)[0]) if seed is None else seed
    cache = {} if cache is None else cache
    keys = [(est.name, q, query_seed(base, q)) for q in queries]
    todo = list(dict.fromkeys(k for k in keys if k not in cache))
    if todo:
        todo_queries, todo_seeds = [k[1] for k in todo], [k[2] for k in todo]
        name = str(getattr(est, "name", type(est).__name__))
        with solver_call("estimator", name, est):
            if jobs > 1 and len(todo) >= 2 * MIN_CHUNK:
                answers = _estimate_parallel(est, world, todo_queries, todo_seeds, jobs)
            else:
                answers = _estimate_seeded(est, world, todo_queries, todo_seeds)
        answers = check_estimates(name, est, answers, len(todo))
        for key, answer in zip(todo, answers, strict=True):
            cache[key] = answer
    return [cache[k] for k in keys]


# Legs per parallel chunk: at least MIN_CHUNK (and the estimator's batch size, so ph-pso keeps
# its vectorised batches), about CHUNKS_PER_JOB chunks per worker to even out the load.
MIN_CHUNK = 8
CHUNKS_PER_JOB = 8
_WORKER: tuple[Estimator, World] | None = None


def _estimate_seeded(est: Estimator, world: World, queries: Sequence[LegQuery],
                     seeds: Sequence[int]) -> list[LegEstimate]:
    seeded = getattr(est, "estimate_seeded", None)
    if seeded is not None:
        return list(seeded(queries, world, seeds))
    return [est.estimate_many([q], world, seed=s)[0] for q, s in zip(queries, seeds, strict=True)]


def _init_worker(est: Estimator, world: World) -> None:
    global _WORKER
    _WORKER = (est, world)  # an estimator's budget keeps the parent's instant (its clock)


def _worker_chunk(chunk: tuple[list[LegQuery], list[int]]) -> list[LegEstimate]:
    assert _WORKER is not None
    est, world = _WORKER
    return _estimate_seeded(est, world, *chunk)


def _estimate_parallel(est: Estimator, world: World, queries: list[LegQuery],
                       seeds: list[int], jobs: int) -> list[LegEstimate]:
    from ..parallel import spawn_pool

    size = max(MIN_CHUNK, int(getattr(est, "batch_size", 0)),
               math.ceil(len(queries) / (CHUNKS_PER_JOB * jobs)))
    chunks = [(queries[a:a + size], seeds[a:a + size]) for a in range(0, len(queries), size)]
    with spawn_pool(min(jobs, len(chunks)), _init_worker, (est, world)) as pool:
        return [answer for part in pool.map(_worker_chunk, chunks) for answer in part]


def _sector_heading(bearing: float, sector: tuple[float, float] | None) -> float:
    """``bearing`` if inside ``sector``, else the nearer sector edge (angles wrapped)."""
    if sector is None:
        return bearing
    lo, hi = sector
    rel = (bearing - lo) % (2.0 * math.pi)
    width = (hi - lo) % (2.0 * math.pi) if hi != lo else 0.0
    if rel <= width:
        return bearing
    to_hi = rel - width
    to_lo = 2.0 * math.pi - rel
    return hi if to_hi < to_lo else lo


def arrival_sector(target: Target, world: World, radius: float) -> tuple[float, float] | None:
    """The headings a UAV may arrive at ``target`` with: its entry sector, or else, near a
    region wall, the headings from which it can still turn inside the region
    (``World.escape_sector``); None when any heading will do."""
    if target.entry_sector is not None:
        return target.entry_sector
    return world.escape_sector(target.position, radius)


def target_leg_query(scenario: Scenario, a: int, b: int, heading: float,
                     radius: float, world: World) -> LegQuery:
    """The leg from target ``a``, leaving with ``heading``, to target ``b``."""
    ta, tb = scenario.targets[a], scenario.targets[b]
    return LegQuery(tuple(ta.position), heading, tuple(tb.position), radius,
                    arrival_sector(tb, world, radius), scenario.params.smooth_weight)


def start_leg_query(scenario: Scenario, i: int, j: int, world: World) -> LegQuery:
    """UAV ``i``'s leg from its start pose to target ``j``."""
    u, t = scenario.uavs[i], scenario.targets[j]
    return LegQuery(tuple(u.position), u.heading, tuple(t.position), u.min_turn_radius,
                    arrival_sector(t, world, u.min_turn_radius), scenario.params.smooth_weight)


def bearing_heading(scenario: Scenario, a: int, b: int, radius: float, world: World) -> float:
    """The table's start heading at target ``a`` towards ``b`` (module notes)."""
    ta, tb = scenario.targets[a], scenario.targets[b]
    try:
        _, line = world.shortest_path(ta.position, tb.position)
    except NoPathError as error:
        raise NoPathError(f"targets {ta.id} and {tb.id}: {error}") from None
    d = line[1] - line[0]
    return _sector_heading(math.atan2(d[1], d[0]), arrival_sector(ta, world, radius))


def chord_heading(scenario: Scenario, a: int, b: int, radius: float, world: World) -> float:
    """The straight bearing from target ``a`` towards ``b`` (in ``a``'s sector): the start
    heading of a leg whose estimation its budget cut short."""
    (xa, ya), (xb, yb) = scenario.targets[a].position, scenario.targets[b].position
    return _sector_heading(math.atan2(yb - ya, xb - xa),
                           arrival_sector(scenario.targets[a], world, radius))


# Legs per estimate_legs call of a table built under a deadline (the estimator's batch, when
# larger): the budget is checked between calls.
_DEADLINE_CHUNK = 256


def leg_table(scenario: Scenario, estimator: str | Estimator, seed: int | None = None,
              world: World | None = None, cache: LegCache | None = None,
              jobs: int = 1, budget: Budget = UNLIMITED) -> LegTableResult:
    """The N x M start legs and M x M target legs of a scenario (see the module notes),
    estimated by ``jobs`` processes within ``budget``."""
    world = World.from_scenario(scenario) if world is None else world
    est = get_estimator(estimator) if isinstance(estimator, str) else estimator
    uavs, targets = scenario.uavs, scenario.targets
    n, m = len(uavs), len(targets)
    # A start leg is (i, j); a target leg (radius, a, b), whose query needs its bearing.
    legs: list[tuple[Any, ...]] = []
    keys: list[list[tuple[Any, ...]]] = []
    for i in range(n):
        for j in range(m):
            legs.append((i, j))
            keys.append([("start", i, j)])
    radii = sorted({u.min_turn_radius for u in uavs})
    for radius in radii:
        owners = [i for i, u in enumerate(uavs) if u.min_turn_radius == radius]
        for a in range(m):
            for b in range(m):
                if a == b:
                    continue
                legs.append((radius, a, b))
                keys.append([("leg", i, a, b) for i in owners])

    def query(leg: tuple[Any, ...], late: bool) -> LegQuery:
        if len(leg) == 2:
            return start_leg_query(scenario, *leg, world)
        radius, a, b = leg
        heading = (chord_heading(scenario, a, b, radius, world) if late
                   else bearing_heading(scenario, a, b, radius, world))
        return target_leg_query(scenario, a, b, heading, radius, world)

    if not budget.limited:
        answers = estimate_legs([query(leg, False) for leg in legs], est, world, seed, cache,
                                jobs)
    else:
        # Under a deadline, in chunks: once the budget has expired, the rest get their chord
        # length at once (no bearing search, no estimator), as legs on demand do.
        answers = []
        step = max(_DEADLINE_CHUNK, int(getattr(est, "batch_size", 0)))
        for first in range(0, len(legs), step):
            if budget.expired():
                late = [query(leg, True) for leg in legs[first:]]
                answers += [replace(a, status="time-limit") for a in
                            StraightEstimator().estimate_many(late, world)]
                break
            answers += estimate_legs([query(leg, False) for leg in legs[first:first + step]],
                                     est, world, seed, cache, jobs)
    start_leg = np.zeros((n, m))
    leg = np.zeros((n, m, m))
    estimates: dict[tuple[Any, ...], LegEstimate] = {}
    for group, answer in zip(keys, answers, strict=True):
        for key in group:
            if not math.isfinite(answer.length):
                raise NoPathError(f"no path from {_leg_name(scenario, key)}: "
                                  f"{answer.info.get('message', '')}")
            estimates[key] = answer
            if key[0] == "start":
                start_leg[key[1], key[2]] = answer.length
            else:
                leg[key[1], key[2], key[3]] = answer.length
    return LegTableResult(LegTable(start_leg, leg, est.name), estimates)


def _leg_name(scenario: Scenario, key: tuple[Any, ...]) -> str:
    uavs, targets = scenario.uavs, scenario.targets
    if key[0] == "start":
        return f"UAV {uavs[key[1]].id} to target {targets[key[2]].id}"
    return f"target {targets[key[-2]].id} to target {targets[key[-1]].id}"


# Lower bounds handed to allocators are chords shrunk by this much, so that rounding in a
# path's length can never put it below its bound.
BOUND_SHRINK = 1e-9


class LegsFromPoses:
    """The ``fill`` of a :class:`~missionopt.legs.LegsOnDemand`: estimates requested legs
    ``(i, origin, j)`` in one batched, cached ``estimate_legs`` call.

    From a start: the table's start leg. From target ``origin``: the leg leaving with UAV i's
    real arrival heading there, when ``arrivals[(i, origin)]`` holds one (the coalition
    planner's, Algorithm 1 line 12), else, or when that leg cannot be flown, the table's leg
    (bearing heading, module notes). Each answer is exactly what ``leg_table`` or a
    re-estimation of the same query gives (seeds come from the query). Once ``budget`` (the
    solve's) has expired, requests get their chord length (``late`` counts them and the legs
    whose estimation it cut short)."""

    def __init__(self, scenario: Scenario, estimator: str | Estimator, world: World,
                 seed: int | None, arrivals: Mapping[tuple[int, int], float] | None = None,
                 cache: LegCache | None = None, jobs: int = 1,
                 budget: Budget = UNLIMITED) -> None:
        self.scenario, self.world, self.seed, self.jobs = scenario, world, seed, jobs
        self.budget = budget
        self.est = get_estimator(estimator) if isinstance(estimator, str) else estimator
        self.arrivals = {} if arrivals is None else arrivals
        self.cache: LegCache = {} if cache is None else cache
        self._headings: dict[tuple[int, int, float], float] = {}
        self.seconds = 0.0  # spent estimating
        self.late = 0  # legs whose estimation the budget cut short

    def on_demand(self) -> LegsOnDemand:
        """The LegsOnDemand this fills, with chord lengths as the lower bounds."""
        chords = straight_legs(self.scenario)
        shrink = 1.0 - BOUND_SHRINK
        return LegsOnDemand(chords.start_leg * shrink, chords.leg[0] * shrink, self,
                            self.est.name)

    def _bearing_query(self, i: int, a: int, b: int) -> LegQuery:
        radius = self.scenario.uavs[i].min_turn_radius
        key = (a, b, radius)
        if key not in self._headings:
            self._headings[key] = bearing_heading(self.scenario, a, b, radius, self.world)
        return target_leg_query(self.scenario, a, b, self._headings[key], radius, self.world)

    def __call__(self, requests: list[LegRequest]) -> list[float]:
        tic = time.perf_counter()
        try:
            return self._fill(requests)
        finally:
            self.seconds += time.perf_counter() - tic
            if self.budget.expired():
                self.late += len(requests)

    def _fill(self, requests: list[LegRequest]) -> list[float]:
        scenario, world = self.scenario, self.world
        if self.budget.expired():  # out of time: the chords (lower bounds), at once
            return [math.dist(scenario.targets[j].position, scenario.uavs[i].position
                              if origin is None else scenario.targets[origin].position)
                    for i, origin, j in requests]
        queries = []
        for i, origin, j in requests:
            if origin is None:
                queries.append(start_leg_query(scenario, i, j, world))
            elif (i, origin) in self.arrivals:
                queries.append(target_leg_query(scenario, origin, j, self.arrivals[(i, origin)],
                                                scenario.uavs[i].min_turn_radius, world))
            else:
                queries.append(self._bearing_query(i, origin, j))
        answers = estimate_legs(queries, self.est, world, self.seed, self.cache, self.jobs)
        redo = [k for k, (req, a) in enumerate(zip(requests, answers, strict=True))
                if req[1] is not None and (req[0], req[1]) in self.arrivals
                and not (a.feasible and math.isfinite(a.length))]
        if redo:
            again = estimate_legs([self._bearing_query(*requests[k]) for k in redo], self.est,
                                  world, self.seed, self.cache, self.jobs)
            for k, answer in zip(redo, again, strict=True):
                answers[k] = answer
        for (i, origin, j), answer in zip(requests, answers, strict=True):
            if not math.isfinite(answer.length):
                key = ("start", i, j) if origin is None else ("leg", i, origin, j)
                raise NoPathError(f"no path from {_leg_name(scenario, key)}: "
                                  f"{answer.info.get('message', '')}")
        return [a.length for a in answers]
