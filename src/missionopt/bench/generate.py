"""Random scenario generator: the paper's Monte Carlo distribution and a coalition-forcing one.

Both distributions are documented in ``docs/benchmarks.md``. Instance ``k`` of a call with
seed ``S`` is drawn from ``numpy.random.default_rng(SeedSequence(S, spawn_key=(k,)))``, so the
same seed gives the same files, and the first instances do not depend on ``count``.

Shared layout (both distributions): a square region of ``REGION_SIDE`` metres; ``obstacles``
random circles and rotated rectangles, kept ``OBSTACLE_GAP`` apart from each other and from the
region's border (so the free space is connected and every target is reachable); UAV and target
positions uniform in the region, at least ``POINT_CLEARANCE`` from every obstacle and
``POINT_SEPARATION`` from each other, and not so deep in a corner that a UAV of turning radius
``TURN_RADIUS`` could not turn back inside (``World.corner_excess``; rejection sampling);
headings uniform, except that a UAV closer than ``POINT_CLEARANCE`` to a region wall and
heading towards it is turned away from it (reflected: it could not turn back inside); target
values uniform in [50, 100]; parameters as in the paper's Table 3.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import check_folder
from ..scenario import (
    EVENT_KINDS,
    UAV,
    Event,
    Obstacle,
    Params,
    Rule,
    Scenario,
    Target,
    save_scenario,
)

DISTRIBUTIONS = ("paper-mc", "coalition")
REGION_SIDE = 3200.0
OBSTACLE_GAP = 100.0
POINT_CLEARANCE = 60.0  # the paper's safety margin (10 m) plus one minimum turn radius
TURN_RADIUS = 50.0  # the UAVs' minimum turning radius (the default)
POINT_SEPARATION = 100.0
CIRCLE_RADIUS = (100.0, 250.0)
RECTANGLE_SIDE = (150.0, 500.0)
VALUE_RANGE = (50.0, 100.0)
N_TYPES = 3
# Paper, Section 5.2: targets need 3-5 of each of three types, UAVs carry 20-30 of each.
MC_REQUIREMENT = (3, 5)
MC_CARRY = (20, 30)
# Coalition-forcing: a UAV carries 6-10 of its specialty type and 0-2 of the others; a target
# needs 3-5 of at least two types (0-2 of the rest), so no single UAV ever covers it.
CF_SPECIALTY = (6, 10)
CF_OTHER = (0, 2)
CF_NEED = (3, 5)
_ATTEMPTS = 500
# Random events (--events K): times uniform in this window (seconds; the missions of this
# region last about 40-90 s), pop-up obstacles circles of these radii, moved targets displaced
# up to TARGET_SHIFT metres, changed speeds this fraction of the old one.
EVENT_WINDOW = (5.0, 40.0)
EVENT_RADIUS = (60.0, 150.0)
TARGET_SHIFT = 400.0
SPEED_FACTOR = (0.7, 1.2)
# The kinds drawn by default: every kind but target_window, which is drawn only when asked
# for (--event-kinds), so that the files of a seed stay what they were before it existed.
DEFAULT_EVENT_KINDS = tuple(k for k in EVENT_KINDS if k != "target_window")
# A target_window event moves the target's earliest time to this many seconds after the event.
WINDOW_DELAY = (5.0, 30.0)
# Constrained instances (--constraints): about half the targets get an earliest time this
# factor after the witness plan's arrival, about half a service time, about a third a latest
# time this many seconds after the witness's constrained arrival; precedences have gaps here.
EARLIEST_FACTOR = (1.05, 1.3)
SERVICE_RANGE = (1.0, 5.0)
LATEST_SLACK = (10.0, 30.0)
GAP_RANGE = (2.0, 10.0)
# Largest instances whose unconstrained optimum brute force finds to make the rules cut it.
BRUTE_CHECK = (4, 3)


def _integers(rng: np.random.Generator, bounds: tuple[int, int], size: int | tuple[int, ...]
              ) -> np.ndarray:
    return rng.integers(bounds[0], bounds[1], size=size, endpoint=True)


def _obstacles(rng: np.random.Generator, count: int, region: tuple[float, float, float, float]
               ) -> list[Obstacle]:
    import shapely
    import shapely.affinity

    inner = shapely.box(*region).buffer(-OBSTACLE_GAP)
    placed: list[Obstacle] = []
    shapes: list[shapely.Geometry] = []
    for k in range(count):
        for _ in range(_ATTEMPTS):
            center = (round(float(rng.uniform(region[0], region[2])), 1),
                      round(float(rng.uniform(region[1], region[3])), 1))
            if rng.random() < 0.5:
                radius = round(float(rng.uniform(*CIRCLE_RADIUS)), 1)
                obstacle = Obstacle(center=center, radius=radius, id=f"O{k + 1}")
            else:
                width, height = rng.uniform(*RECTANGLE_SIDE, size=2)
                box = shapely.box(center[0] - width / 2, center[1] - height / 2,
                                  center[0] + width / 2, center[1] + height / 2)
                turned = shapely.affinity.rotate(box, float(rng.uniform(0.0, math.pi)),
                                                 origin=center, use_radians=True)
                corners = tuple((round(x, 1), round(y, 1))
                                for x, y in list(turned.exterior.coords)[:-1])
                obstacle = Obstacle(vertices=corners, id=f"O{k + 1}")
            shape = obstacle.shape()
            # Disjoint convex obstacles away from the border leave the free space connected.
            if inner.contains(shape) and all(shape.distance(s) >= OBSTACLE_GAP for s in shapes):
                placed.append(obstacle)
                shapes.append(shape)
                break
        else:
            raise ValueError(f"cannot place {count} non-overlapping obstacles in a "
                             f"{REGION_SIDE:g} m square region; use fewer (--obstacles)")
    return placed


def _points(rng: np.random.Generator, count: int, region: tuple[float, float, float, float],
            obstacles: Sequence[Obstacle]) -> np.ndarray:
    """``count`` positions clear of obstacles and of each other, drawn one by one."""
    import shapely

    from ..geometry import World

    blocked = shapely.union_all([o.shape() for o in obstacles]) if obstacles else None
    walls = World([], region=region)
    points = np.empty((count, 2))
    for n in range(count):
        for _ in range(_ATTEMPTS):
            xy = np.round(rng.uniform(region[:2], region[2:]), 1)
            if walls.corner_excess(xy, TURN_RADIUS)[0] > 0:
                continue  # so deep in a corner that every path through it leaves the region
            if blocked is not None and shapely.distance(blocked, shapely.Point(xy)) \
                    < POINT_CLEARANCE:
                continue
            if n and np.min(np.hypot(*(points[:n] - xy).T)) < POINT_SEPARATION:
                continue
            points[n] = xy
            break
        else:
            raise ValueError(f"cannot place {count} UAVs and targets {POINT_SEPARATION:g} m "
                             "apart and clear of obstacles; use fewer")
    return points


def _away_from_walls(xy: np.ndarray, headings: np.ndarray,
                     region: tuple[float, float, float, float]) -> np.ndarray:
    """Headings of UAVs closer than ``POINT_CLEARANCE`` to a region wall, reflected off that
    wall when they point towards it: a UAV heading out of the region that close cannot turn
    back inside at its minimum turning radius."""
    dx, dy = np.cos(headings), np.sin(headings)
    near = POINT_CLEARANCE
    dx = np.where(((xy[:, 0] - region[0] < near) & (dx < 0))
                  | ((region[2] - xy[:, 0] < near) & (dx > 0)), -dx, dx)
    dy = np.where(((xy[:, 1] - region[1] < near) & (dy < 0))
                  | ((region[3] - xy[:, 1] < near) & (dy > 0)), -dy, dy)
    return np.arctan2(dy, dx)


def paper_mc_resources(rng: np.random.Generator, uavs: int, targets: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The paper's Section 5.2 draw, conditioned on total resources covering the total
    requirement of every type (so that ``serve_all`` is feasible): rejection sampling."""
    for _ in range(_ATTEMPTS):
        carry = _integers(rng, MC_CARRY, (uavs, N_TYPES))
        need = _integers(rng, MC_REQUIREMENT, (targets, N_TYPES))
        if np.all(carry.sum(axis=0) >= need.sum(axis=0)):
            return carry, need
    raise ValueError(f"the paper's distribution almost never lets {uavs} UAVs carry what "
                     f"{targets} targets need (3-5 of each type vs 20-30); use more UAVs or "
                     "fewer targets")


def coalition_resources(rng: np.random.Generator, uavs: int, targets: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Specialised UAVs and multi-type targets; the specialists' loads are topped up until
    every type's total covers the total requirement, which keeps every target uncoverable
    by one UAV (a UAV holds at most ``CF_OTHER[1]`` of every type but its specialty)."""
    if uavs < 2:
        raise ValueError("the coalition-forcing distribution needs at least 2 UAVs")
    n_types = min(N_TYPES, uavs)
    specialty = rng.permutation(np.arange(uavs) % n_types)
    carry = _integers(rng, CF_OTHER, (uavs, n_types))
    carry[np.arange(uavs), specialty] = _integers(rng, CF_SPECIALTY, uavs)
    need = _integers(rng, CF_OTHER, (targets, n_types))
    for j in range(targets):
        heavy = rng.permutation(n_types)[: int(rng.integers(2, n_types, endpoint=True))]
        need[j, heavy] = _integers(rng, CF_NEED, len(heavy))
    deficit = need.sum(axis=0) - carry.sum(axis=0)
    for k in np.flatnonzero(deficit > 0):
        specialists = np.flatnonzero(specialty == k)
        share, extra = divmod(int(deficit[k]), len(specialists))
        carry[specialists, k] += share
        carry[rng.permutation(specialists)[:extra], k] += 1
    return carry, need


def random_events(rng: np.random.Generator, scenario: Scenario, count: int,
                  coalitions: bool, kinds: Sequence[str] = DEFAULT_EVENT_KINDS
                  ) -> tuple[Event, ...]:
    """``count`` events of ``kinds`` drawn uniformly, at times uniform in EVENT_WINDOW, each valid
    where it happens: it names a UAV still flying (at most a third of the UAVs are lost, so
    the mission stays worth replanning) or a target still there,
    pop-up targets are drawn as the scenario's (coalition-forcing or paper) and placed like
    them, moved targets stay clear of the obstacles present, and a pop-up obstacle (a circle)
    stays clear of every target, UAV start and obstacle."""
    import shapely

    region = scenario.region
    flying = [u.id for u in scenario.uavs]
    speed = {u.id: u.speed for u in scenario.uavs}
    present = {t.id: t.position for t in scenario.targets}
    obstacles = list(scenario.obstacles)
    starts = [u.position for u in scenario.uavs]
    times = np.sort(np.round(rng.uniform(*EVENT_WINDOW, count), 1))
    events = []
    fresh = len(scenario.targets)

    def clear(xy: np.ndarray, gap: float) -> bool:
        inside = (region[0] + gap <= xy[0] <= region[2] - gap
                  and region[1] + gap <= xy[1] <= region[3] - gap)
        return inside and all(o.shape().distance(shapely.Point(xy)) >= POINT_CLEARANCE
                              for o in obstacles)

    for t in times.tolist():
        for _ in range(_ATTEMPTS):
            kind = kinds[int(rng.integers(len(kinds)))]
            if kind == "uav_lost" and 3 * (len(flying) - 1) < 2 * len(scenario.uavs):
                continue
            if kind in ("uav_lost", "speed_change"):
                uav = flying[int(rng.integers(len(flying)))]
                if kind == "uav_lost":
                    flying.remove(uav)
                    events.append(Event(t=t, kind=kind, uav=uav))
                else:
                    speed[uav] = round(speed[uav] * float(rng.uniform(*SPEED_FACTOR)), 1)
                    events.append(Event(t=t, kind=kind, uav=uav, speed=speed[uav]))
                break
            if kind == "target_appears":
                xy = np.round(rng.uniform(region[:2], region[2:]), 1)
                if not clear(xy, 0.0):
                    continue
                _, need = (coalition_resources if coalitions else paper_mc_resources)(
                    rng, max(len(scenario.uavs), 2), 1)
                n_types = len(scenario.uavs[0].resources)
                requirement = tuple(int(a) for a in need[0][:n_types])
                requirement += (0,) * (n_types - len(requirement))
                fresh += 1
                target = Target(id=f"T{fresh}", position=(float(xy[0]), float(xy[1])),
                                requirement=requirement,
                                value=round(float(rng.uniform(*VALUE_RANGE)), 1))
                present[target.id] = target.position
                events.append(Event(t=t, kind=kind, target=target.id, new_target=target))
                break
            if kind in ("target_removed", "target_moves", "target_value",
                        "target_window") and present:
                ids = sorted(present)
                target_id = ids[int(rng.integers(len(ids)))]
                if kind == "target_removed":
                    del present[target_id]
                    events.append(Event(t=t, kind=kind, target=target_id))
                elif kind == "target_value":
                    events.append(Event(t=t, kind=kind, target=target_id,
                                        value=round(float(rng.uniform(*VALUE_RANGE)), 1)))
                elif kind == "target_window":
                    events.append(Event(t=t, kind=kind, target=target_id, earliest=round(
                        t + float(rng.uniform(*WINDOW_DELAY)), 1)))
                else:
                    angle, shift = rng.uniform(0, 2 * math.pi), rng.uniform(0, TARGET_SHIFT)
                    xy = np.round(np.asarray(present[target_id])
                                  + shift * np.array([math.cos(angle), math.sin(angle)]), 1)
                    if not clear(xy, 0.0):
                        continue
                    present[target_id] = (float(xy[0]), float(xy[1]))
                    events.append(Event(t=t, kind=kind, target=target_id,
                                        position=present[target_id]))
                break
            if kind == "obstacle_appears":
                radius = round(float(rng.uniform(*EVENT_RADIUS)), 1)
                center = np.round(rng.uniform(region[:2], region[2:]), 1)
                circle = shapely.Point(center).buffer(radius)
                points = [*present.values(), *starts]
                if not (clear(center, radius + OBSTACLE_GAP) and all(
                        circle.distance(shapely.Point(p)) >= POINT_CLEARANCE for p in points)):
                    continue
                obstacle = Obstacle(center=(float(center[0]), float(center[1])), radius=radius,
                                    id=f"O{len(obstacles) + 1}")
                obstacles.append(obstacle)
                events.append(Event(t=t, kind=kind, obstacle=obstacle))
                break
    return tuple(events)


def generate_scenario(rng: np.random.Generator, *, uavs: int, targets: int, obstacles: int = 4,
                      coalitions: bool = False, name: str = "random",
                      meta: dict[str, str] | None = None, events: int = 0,
                      event_kinds: Sequence[str] = DEFAULT_EVENT_KINDS,
                      constraints: bool = False) -> Scenario:
    """One random scenario from the paper's Monte Carlo (default) or the coalition-forcing
    distribution, with ``events`` random events (drawn after the rest, so the scenario
    itself is the same with or without them) and, with ``constraints``, random windows,
    services and rules (:func:`constrain_scenario`, drawn last)."""
    if uavs < 1 or targets < 1 or obstacles < 0:
        raise ValueError("generate needs uavs >= 1, targets >= 1 and obstacles >= 0")
    region = (0.0, 0.0, REGION_SIDE, REGION_SIDE)
    carry, need = (coalition_resources if coalitions else paper_mc_resources)(rng, uavs, targets)
    placed = _obstacles(rng, obstacles, region)
    xy = _points(rng, uavs + targets, region, placed)
    headings = np.round(_away_from_walls(xy[:uavs], rng.uniform(-math.pi, math.pi, uavs),
                                         region), 4)
    values = np.round(rng.uniform(*VALUE_RANGE, targets), 1)
    distribution = DISTRIBUTIONS[1] if coalitions else DISTRIBUTIONS[0]
    scenario = Scenario(
        name=name,
        params=Params(),
        region=region,
        uavs=tuple(UAV(id=f"U{i + 1}", position=(float(xy[i, 0]), float(xy[i, 1])),
                       heading=float(headings[i]),
                       resources=tuple(int(a) for a in carry[i])) for i in range(uavs)),
        targets=tuple(Target(id=f"T{j + 1}",
                             position=(float(xy[uavs + j, 0]), float(xy[uavs + j, 1])),
                             requirement=tuple(int(a) for a in need[j]),
                             value=float(values[j])) for j in range(targets)),
        obstacles=tuple(placed),
        description=f"random instance, {distribution} distribution (missionopt generate)",
        meta=tuple(sorted({"generator": "missionopt generate", "distribution": distribution,
                           **(meta or {})}.items())),
    )
    from dataclasses import replace

    if events:
        scenario = replace(scenario, events=random_events(rng, scenario, events, coalitions,
                                                          event_kinds))
    return constrain_scenario(rng, scenario) if constraints else scenario


def generate_suite(out: str | os.PathLike[str], *, uavs: int, targets: int, count: int = 1,
                   seed: int = 0, obstacles: int = 4, coalitions: bool = False,
                   events: int = 0, event_kinds: Sequence[str] = DEFAULT_EVENT_KINDS,
                   constraints: bool = False) -> list[Path]:
    """Write ``count`` scenarios to ``out`` (TOML, atomically) and return their paths.

    Files are named ``{mc|cf}-{uavs}x{targets}-s{seed}-{k}.toml`` (``-e{events}`` before the
    index with events, ``-c`` with constraints); each records its generator, distribution,
    seed and index in ``meta``.
    """
    if events < 0:
        raise ValueError(f"generate needs events >= 0, got {events}")
    unknown = sorted(set(event_kinds) - set(EVENT_KINDS))
    if unknown or not event_kinds:
        raise ValueError(f"unknown event kinds {', '.join(unknown) or '(none given)'} "
                         f"(known: {', '.join(EVENT_KINDS)})")
    if count < 1:
        raise ValueError(f"generate needs count >= 1, got {count}")
    if seed < 0:
        raise ValueError(f"generate needs seed >= 0, got {seed}")
    out = Path(out)
    tag = "cf" if coalitions else "mc"
    width = max(3, len(str(count - 1)))
    names = [f"{tag}-{uavs}x{targets}-s{seed}-" + (f"e{events}-" if events else "")
             + ("c-" if constraints else "") + f"{k:0{width}d}" for k in range(count)]
    check_folder(out, [f"{name}.toml" for name in names])  # before the first file is written
    written = []
    for k, name in enumerate(names):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,)))
        scenario = generate_scenario(rng, uavs=uavs, targets=targets, obstacles=obstacles,
                                     coalitions=coalitions, name=name,
                                     meta={"seed": str(seed), "index": str(k)}, events=events,
                                     event_kinds=tuple(event_kinds), constraints=constraints)
        path = out / f"{name}.toml"
        save_scenario(scenario, path)
        written.append(path)
    return written


def constrain_scenario(rng: np.random.Generator, scenario: Scenario) -> Scenario:
    """``scenario`` with random windows, services, precedences and rules that a known plan
    meets, so the instance stays feasible: the *witness*, the negotiation's plan of the
    unconstrained instance on straight legs (``docs/benchmarks.md``, Constrained instances).

    Drawn around the witness W: earliest times after its arrivals (they delay it), services,
    one or two precedences in W's time order (no cycle) with gaps, a ``forbid`` of a UAV W
    does not send there, a ``require`` of one W sends, a ``max_coalition`` and a
    ``max_targets`` at W's own sizes, then latest times after W's constrained arrivals. On
    instances of at most BRUTE_CHECK UAVs x targets the unconstrained optimum (brute force) is
    known too: the forbid is then drawn from its memberships outside W's and the require
    from W's memberships outside its own, where it has any, and the rules are redrawn (up to
    50 times) until the optimum breaks one of them. Raises ``ValueError`` when the witness is
    not feasible."""
    from dataclasses import replace

    from ..allocation import AllocationProblem, allocate, evaluate
    from ..allocation.timing import arrival_times
    from ..pipeline.stages import estimate_legs

    legs = estimate_legs(scenario, "straight", None)
    plain = AllocationProblem.from_scenario(scenario, legs)
    witness = allocate(plain, "negotiation", seed=0).allocation
    if not evaluate(plain, witness).feasible:
        raise ValueError(f"{scenario.name}: the negotiation finds no feasible plan of the "
                         "unconstrained instance to draw constraints around")
    optimum = None
    if plain.n_uavs <= BRUTE_CHECK[0] and plain.n_targets <= BRUTE_CHECK[1]:
        optimum = allocate(plain, "brute").allocation
    plain_times = evaluate(plain, witness).arrival_times
    chosen = None
    for _ in range(50):
        candidate = _draw_rules(rng, scenario, witness, optimum, plain_times)
        problem = AllocationProblem.from_scenario(candidate, legs)
        times = arrival_times(problem, tuple(witness.sequences))
        assert times is not None  # precedences follow the witness's time order
        targets = list(candidate.targets)
        for j, t in sorted(times.items()):
            if rng.random() < 1 / 3:
                targets[j] = replace(targets[j], latest=math.ceil(
                    (t + float(rng.uniform(*LATEST_SLACK))) * 10) / 10)
        candidate = replace(candidate, targets=tuple(targets))
        problem = AllocationProblem.from_scenario(candidate, legs)
        if not evaluate(problem, witness).feasible:
            continue  # e.g. a delay beyond a UAV's range
        chosen = candidate
        if optimum is None or not evaluate(problem, optimum).feasible:
            break
    if chosen is None:
        raise ValueError(f"{scenario.name}: no constraints drawn in 50 tries keep the witness "
                         "plan feasible")
    return replace(chosen, meta=tuple(sorted({**dict(chosen.meta),
                                               "constraints": "witnessed"}.items())))


def _draw_rules(rng: np.random.Generator, scenario: Scenario, witness: Any,
                optimum: Any, plain_times: dict[int, float]) -> Scenario:
    """Windows' earliest times, services and rules met by ``witness`` (see
    :func:`constrain_scenario`); latest times are added by the caller."""
    from dataclasses import replace

    uids = [u.id for u in scenario.uavs]
    tids = [t.id for t in scenario.targets]
    coalitions = {j: set(c) for j, c in witness.coalitions.items()}
    # About half the targets, and at least one, get an earliest time; the same for services.
    served = sorted(plain_times)
    windowed = [j for j in served if rng.random() < 0.5] or [
        served[int(rng.integers(len(served)))]]
    serviced = [j for j in served if rng.random() < 0.5] or [
        served[int(rng.integers(len(served)))]]
    targets = list(scenario.targets)
    for j in windowed:
        targets[j] = replace(targets[j], earliest=round(
            plain_times[j] * float(rng.uniform(*EARLIEST_FACTOR)), 1))
    for j in serviced:
        targets[j] = replace(targets[j], service=round(float(rng.uniform(*SERVICE_RANGE)), 1))
    rules: list[Rule] = []
    order = sorted(plain_times, key=lambda j: (plain_times[j], j))
    pairs = [(a, b) for n, a in enumerate(order) for b in order[n + 1:]
             if plain_times[b] > plain_times[a]]
    for k in rng.permutation(len(pairs))[: 1 if len(order) < 4 else 2].tolist():
        a, b = pairs[k]
        rules.append(Rule("precedence", before=tids[a], after=tids[b],
                          gap=round(float(rng.uniform(*GAP_RANGE)), 1)))
    outside = [(i, j) for j in sorted(coalitions) for i in range(len(uids))
               if i not in coalitions[j]]
    if optimum is not None:
        cut = [(i, j) for j, c in optimum.coalitions.items() for i in c
               if i not in coalitions.get(j, set())]
        outside = cut or outside
    if outside:
        i, j = outside[int(rng.integers(len(outside)))]
        rules.append(Rule("forbid", uav=uids[i], target=tids[j]))
    if served:
        inside = [(i, j) for j in served for i in sorted(coalitions[j])]
        if optimum is not None:
            inside = [(i, j) for i, j in inside
                      if i not in optimum.coalitions.get(j, ())] or inside
        i, j = inside[int(rng.integers(len(inside)))]
        rules.append(Rule("require", uav=uids[i], target=tids[j]))
        if rng.random() < 0.5:
            rules.append(Rule("max_coalition", size=max(len(c) for c in coalitions.values())))
        else:
            j = served[int(rng.integers(len(served)))]
            rules.append(Rule("max_coalition", size=len(coalitions[j]), target=tids[j]))
    counts = [len(seq) for seq in witness.sequences]
    if rng.random() < 0.5:
        rules.append(Rule("max_targets", count=max(max(counts), 1)))
    else:
        i = int(rng.integers(len(uids)))
        rules.append(Rule("max_targets", count=max(counts[i], 1), uav=uids[i]))
    return replace(scenario, targets=tuple(targets), constraints=tuple(rules))
