"""Documented size limits of every built-in solver, checked before any work starts.

A solve whose instance is beyond a limit is refused at once with a one-line ``ValueError``
(the CLI turns it into exit status 2) rather than left to run for days or to exhaust memory.
The limits are generous: each sits where the solver's run time or memory stops being
practical on a small machine, not where it stops being fast. ``N`` is the number of UAVs, ``M``
the number of targets, ``R`` the number of distinct minimum turning radii; "leg cells" are
``N * M * M``, the size of the per-UAV leg table. Estimators are charged the *distinct* legs
there are to estimate: ``N * M`` start legs and ``R * M * (M - 1)`` target-to-target legs, which
UAVs of equal turning radius share (``N*M + M*(M-1)`` for a homogeneous swarm). The pipeline
estimates fewer where it can (legs on demand, the free-space table: docs/paths.md); the limit
is the worst case, the eager table.

Each solver declares its limits where it registers (``limits=`` of
:class:`missionopt.registry.Registration`), so a registration is the one statement of them;
``docs/reliability.md`` tables the built-in ones.

Path-based methods (any estimator but ``straight``, any planner but ``none``) also need the
obstacles' visibility graph: at most :data:`MAX_OBSTACLE_VERTICES` obstacle vertices (polygon
corners, 32 per circle; at 4,000 the graph takes about 10 s and 0.5 GB), checked by
:func:`check_obstacles`.

User solvers declare theirs the same way; a solver declaring none (``straight``,
``negotiation``, ``lns``) is held only to the leg-table limit. The brute-force oracle
additionally refuses more than 2e6 joint plans itself (``missionopt.allocation.brute``).
"""

from __future__ import annotations

from .registry import ALLOCATORS, ESTIMATORS, Size, SizeLimit, planner_registration


class SizeLimitError(ValueError):
    """An instance beyond a solver's documented size limit: refused before any work."""


def cells(s: Size) -> int:
    return s.uavs * s.targets * s.targets


def targets(s: Size) -> int:
    return s.targets


def uavs(s: Size) -> int:
    return s.uavs


def consensus_hops(s: Size) -> int:
    return s.targets * s.uavs ** 3  # M rounds, N - 1 iterations, N (N - 1) hops each


def visgraph_legs(s: Size) -> int:
    return s.uavs * s.targets + s.targets * (s.targets - 1)


def distinct_legs(s: Size) -> int:
    """Start legs plus target-to-target legs, shared by UAVs of equal turning radius."""
    return s.uavs * s.targets + s.radii * s.targets * (s.targets - 1)


# Where ph-pso stops being practical (measured in docs/benchmarks.md, "Swarm scale").
PH_PSO_LEGS = 250_000

LEG_TABLE = SizeLimit("leg-table cells (UAVs x targets x targets)", cells, 20_000_000,
                      "split the mission into smaller scenarios")


def instance_size(problem_or_scenario: object) -> Size:
    """UAVs, targets and turning radii of a Scenario, or of an AllocationProblem (which has
    no radii: it counts as one)."""
    if hasattr(problem_or_scenario, "n_uavs"):
        return Size(int(problem_or_scenario.n_uavs),  # type: ignore[attr-defined]
                    int(problem_or_scenario.n_targets))  # type: ignore[attr-defined]
    fleet = problem_or_scenario.uavs  # type: ignore[attr-defined]
    return Size(len(fleet), len(problem_or_scenario.targets),  # type: ignore[attr-defined]
                len({u.min_turn_radius for u in fleet}))


def check_size(problem_or_scenario: object, allocator: str, estimator: str = "straight",
               planner: str = "none") -> None:
    """Raise :class:`SizeLimitError` (a one-line ``ValueError``) if any stage's declared
    limit is exceeded."""
    size = instance_size(problem_or_scenario)
    check_limit(LEG_TABLE, size, "any solver")
    planning = planner_registration(planner)
    for entry in (ESTIMATORS.get(estimator), ALLOCATORS.get(allocator), planning):
        for limit in () if entry is None else entry.limits:
            check_limit(limit, size, f"{entry.kind} {entry.name!r}")


MAX_OBSTACLE_VERTICES = 4_000
CIRCLE_SIDES = 32  # the polygon that replaces a circle in the visibility graph


def check_obstacles(scenario: object) -> None:
    """Raise :class:`SizeLimitError` (one line) when the obstacles have more vertices than
    the visibility graph of the path-based methods is built for."""
    obstacles = scenario.obstacles  # type: ignore[attr-defined]
    vertices = sum(CIRCLE_SIDES if o.is_circle else len(o.vertices) for o in obstacles)
    if vertices > MAX_OBSTACLE_VERTICES:
        raise SizeLimitError(f"instance too large for the path-based methods: {len(obstacles)} "
                         f"obstacles give {vertices:,} vertices ({CIRCLE_SIDES} per circle), the "
                         f"documented limit is {MAX_OBSTACLE_VERTICES:,} (see missionopt.limits); "
                         "simplify the polygons or use --estimator straight --planner none")


def check_limit(limit: SizeLimit, s: Size, solver: str) -> None:
    size = limit.measure(s)
    if size > limit.limit:
        advice = f"; {limit.advice}" if limit.advice else ""
        raise SizeLimitError(f"instance too large for {solver}: {s.uavs} UAVs and {s.targets} "
                             f"targets give {size:,} {limit.what}, the documented limit is "
                             f"{limit.limit:,} (see missionopt.limits){advice}")
