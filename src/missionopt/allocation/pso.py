"""PSO task allocation, the paper's first baseline (Section 5.3, Eq. 32).

A particle is an N x M matrix: entry ``x[i, s]`` in {0, ..., M} is the target UAV i attacks s-th
(0 = none, value v means target index v - 1). Decoding: UAV i's task sequence is the nonzero
entries of row i in slot order, keeping only the first occurrence of a repeated target.
Coalitions are read off the sequences, the consumption is :func:`assign_consumption`'s.

Positions are continuous in [0, M] and rounded to the nearest integer to decode. Fitness is the
utility of Eq. 6 for a feasible plan and -100 otherwise (Eqs. 8-13 violated), as in the paper.
The whole population is scored at once (:func:`particle_fitness`), with the evaluator's
arithmetic so the numbers agree with :func:`evaluate`; the returned plan is scored by
:func:`evaluate` itself. Beyond the paper's model (windows, services, rules) a particle passing
the batch checks is scored by the :class:`~missionopt.allocation.scoring.Scorer`, the
evaluator's recursion and rules, so every feature is honoured through the fitness.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_flow

from ..budget import UNLIMITED, Budget
from ..limits import SizeLimit, cells
from ..registry import ALL_FEATURES, OptionValueError
from ..results import SolutionStatus, Termination
from .evaluate import evaluate
from .problem import (
    RANGE_TOLERANCE,
    Allocation,
    AllocationProblem,
    AllocatorResult,
    register_allocator,
)
from .scoring import Scorer, batch_terms

INFEASIBLE_FITNESS = -100.0


@dataclass(frozen=True)
class DecodedSwarm:
    """A population decoded to plans, indexed by target.

    ``member[p, i, j]``: UAV i serves target j in particle p; ``pred[p, i, j]``: the target i
    serves just before j (-1 = its start); ``last[p, i]``: i's last target (-1 = idle).
    """

    member: np.ndarray
    pred: np.ndarray
    last: np.ndarray


def round_positions(positions: np.ndarray, n_targets: int) -> np.ndarray:
    """Continuous particle positions -> integer entries in {0, ..., M}."""
    return np.rint(np.clip(positions, 0, n_targets)).astype(np.int64)


def _kept_slots(entries: np.ndarray) -> np.ndarray:
    """Slots holding a target that did not occur earlier in the same row."""
    n_slots = entries.shape[-1]
    earlier = np.tri(n_slots, k=-1, dtype=bool)  # earlier[s, r]: slot r comes before slot s
    repeated = ((entries[..., :, None] == entries[..., None, :]) & earlier).any(axis=-1)
    return (entries > 0) & ~repeated


def decode_sequences(entries: np.ndarray) -> tuple[tuple[int, ...], ...]:
    """One particle's integer entries (N, M) -> the UAVs' task sequences (target indices)."""
    kept = _kept_slots(entries)
    return tuple(tuple(int(v) - 1 for v in row[keep])
                 for row, keep in zip(entries, kept, strict=True))


def decode_swarm(entries: np.ndarray) -> DecodedSwarm:
    """Integer entries (P, N, M) -> membership and predecessor tables for every particle."""
    n_particles, n_uavs, n_slots = entries.shape
    kept = _kept_slots(entries)
    target = entries - 1
    slot_index = np.where(kept, np.arange(n_slots), -1)
    last_kept = np.maximum.accumulate(slot_index, axis=-1)
    previous_slot = np.concatenate([np.full((n_particles, n_uavs, 1), -1), last_kept[..., :-1]],
                                   axis=-1)
    previous_target = np.where(previous_slot >= 0,
                               np.take_along_axis(target, np.maximum(previous_slot, 0), axis=-1),
                               -1)
    member = np.zeros((n_particles, n_uavs, n_slots), dtype=bool)
    pred = np.full((n_particles, n_uavs, n_slots), -1, dtype=np.int64)
    p, i, s = np.nonzero(kept)
    member[p, i, target[p, i, s]] = True
    pred[p, i, target[p, i, s]] = previous_target[p, i, s]
    final = last_kept[..., -1]
    last = np.where(final >= 0, np.take_along_axis(target, np.maximum(final, 0)[..., None],
                                                   axis=-1)[..., 0], -1)
    return DecodedSwarm(member, pred, last)


def swarm_arrival_times(problem: AllocationProblem, swarm: DecodedSwarm
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Synchronised arrival times (P, M) for every particle and a per-particle deadlock flag.

    Kahn's algorithm run on all particles at once: a served target is timed once every member's
    previous target is timed, t_j = max over members (t_prev + leg / V_i) as in the evaluator.
    """
    member, pred = swarm.member, swarm.pred
    n_particles, n_uavs, m = member.shape
    rows = np.arange(n_particles)[:, None, None]
    uavs = np.arange(n_uavs)[None, :, None]
    cols = np.arange(m)[None, None, :]
    pred_index = np.maximum(pred, 0)
    from_start = problem.start_leg / problem.speed[:, None]
    from_target = problem.leg / problem.speed[:, None, None]
    travel = np.where(pred < 0, from_start[None], from_target[uavs, pred_index, cols])
    served = member.any(axis=1)
    timed = ~served
    times = np.zeros((n_particles, m))
    for _ in range(m):
        waiting = member & (pred >= 0) & ~timed[rows, pred_index]
        ready = ~timed & ~waiting.any(axis=1)
        if not ready.any():
            break
        start = np.where(pred < 0, 0.0, times[rows, pred_index])
        candidate = np.where(member, start + travel, -np.inf).max(axis=1)
        times = np.where(ready, candidate, times)
        timed |= ready
    return times, (served & ~timed).any(axis=1)


def _consumption_exists(problem: AllocationProblem, member: np.ndarray, k: int) -> bool:
    """Type-k transportation problem (UAVs supply, served targets demand) by integer max flow."""
    n, m = member.shape
    need = problem.requirement[:, k]
    uavs, targets = np.nonzero(member & (need > 0)[None, :])
    if len(targets) == 0:
        return True
    sink = n + m + 1
    heads = np.concatenate([1 + np.arange(n), 1 + n + targets, np.full(m, sink)])
    tails = np.concatenate([np.zeros(n, dtype=np.int64), 1 + uavs, 1 + n + np.arange(m)])
    capacity = np.concatenate([problem.resources[:, k], need[targets], need])
    graph = csr_matrix((capacity.astype(np.int32), (tails, heads)), shape=(sink + 1, sink + 1))
    demand = int(need[np.unique(targets)].sum())
    return int(maximum_flow(graph, 0, sink).flow_value) >= demand


def particle_fitness(problem: AllocationProblem, entries: np.ndarray,
                     infeasible_fitness: float = INFEASIBLE_FITNESS,
                     flow_cache: dict[tuple[int, bytes], bool] | None = None,
                     scorer: Scorer | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fitness (P,) and feasibility (P,) of integer particles (P, N, M): the evaluator's utility
    where the decoded plan is feasible, ``infeasible_fitness`` elsewhere. ``flow_cache`` keeps
    max-flow verdicts between calls (a converging swarm keeps meeting the same coalitions).
    Beyond the paper's model the batch recursion (legs only) is a relaxation: the particles
    passing its checks are timed and scored by ``scorer`` (made here if not given)."""
    cache = {} if flow_cache is None else flow_cache
    swarm = decode_swarm(entries)
    member = swarm.member
    served = member.any(axis=1)
    times, deadlock = swarm_arrival_times(problem, swarm)
    feasible = ~deadlock
    if problem.serve_all:
        feasible &= served.all(axis=1)
    rows = np.arange(len(entries))[:, None]
    flown = problem.speed[None, :] * times[rows, np.maximum(swarm.last, 0)]
    over_range = (swarm.last >= 0) & (flown > problem.max_range[None, :] * (1 + RANGE_TOLERANCE))
    feasible &= ~over_range.any(axis=1)
    # Each served target's members must hold enough of every type (necessary); when one UAV's
    # type-k stock is claimed by two targets the exact max-flow check decides.
    supply = np.einsum("pij,ik->pjk", member.astype(np.int64), problem.resources)
    feasible &= ~(served[..., None] & (supply < problem.requirement[None])).any(axis=(1, 2))
    needs = problem.requirement > 0
    claims = np.einsum("pij,jk->pik", member.astype(np.int64), needs.astype(np.int64))
    shared = (claims >= 2) & (problem.resources[None] > 0)
    for p in np.nonzero(feasible & shared.any(axis=1).any(axis=1))[0]:
        for k in np.nonzero(shared[p].any(axis=0))[0]:
            key = (int(k), np.packbits(member[p][:, needs[:, k]]).tobytes())
            if key not in cache:
                cache[key] = _consumption_exists(problem, member[p], int(k))
            if not cache[key]:
                feasible[p] = False
                break

    if not problem.plain:
        scorer = Scorer(problem) if scorer is None else scorer
        utility = np.zeros(len(entries))
        for p in np.nonzero(feasible)[0]:
            value = scorer.sequences(decode_sequences(entries[p]))
            if value is None:
                feasible[p] = False
            else:
                utility[p] = value
        return np.where(feasible, utility, infeasible_fitness), feasible
    speed_sum = np.zeros(times.shape)
    for i in range(problem.n_uavs):
        speed_sum = np.where(member[:, i, :], speed_sum + problem.speed[i], speed_sum)
    terms = batch_terms(problem, times, speed_sum)
    utility = np.zeros(len(entries))
    for j in range(problem.n_targets):  # the evaluator's summation order
        utility = np.where(served[:, j], utility + terms[:, j], utility)
    return np.where(feasible, utility, infeasible_fitness), feasible


def _initial_positions(rng: np.random.Generator, shape: tuple[int, ...], n_targets: int,
                       density: float) -> np.ndarray:
    """Entries nonzero with probability ``density`` (target uniform), jittered within the
    rounding cell so the decoded start is exactly that plan."""
    target = rng.integers(1, n_targets + 1, size=shape)
    value = np.where(rng.random(shape) < density, target, 0)
    return np.clip(value + rng.uniform(-0.5, 0.5, size=shape), 0, n_targets)


def _check_pso_options(options: Mapping[str, Any]) -> None:
    if options.get("population", 1) < 1 or options.get("iterations", 0) < 0:
        raise OptionValueError("pso needs population >= 1 and iterations >= 0")
    if options.get("v_max") is not None and not options["v_max"] > 0:
        raise OptionValueError(f"pso needs v_max > 0, got {options['v_max']}")
    if options.get("init_density") is not None and not 0 <= options["init_density"] <= 1:
        raise OptionValueError(f"pso needs init_density in [0, 1], got "
                               f"{options['init_density']}")


@register_allocator("pso", doc="the paper's PSO allocation (Eq. 32)", fallback="negotiation",
                    validate=_check_pso_options,
                    honours=ALL_FEATURES, options={
    "population": "particles",
    "iterations": "iterations of the swarm",
    "c1": "cognitive coefficient (pull to a particle's own best)",
    "c2": "social coefficient (pull to the swarm's best)",
    "inertia": "inertia at the first and at the last iteration (falls linearly)",
    "v_max": "velocities clamped to +-v_max per entry (none: max(1, 0.2 M))",
    "init_density": "probability that an initial entry is nonzero (none: min(0.5, 2 / M))",
    "infeasible_fitness": "fitness of a plan the evaluator rejects"}, limits=(
    SizeLimit("particle cells (UAVs x targets x targets)", cells, 200_000,
              "use --allocator negotiation"),))
def pso_allocate(problem: AllocationProblem, *, seed: int | None = None,
                 budget: Budget = UNLIMITED,
                 population: int = 50, iterations: int = 200, c1: float = 2.0, c2: float = 2.0,
                 inertia: tuple[float, float] = (0.9, 0.4), v_max: float | None = None,
                 init_density: float | None = None,
                 infeasible_fitness: float = INFEASIBLE_FITNESS) -> AllocatorResult:
    """The paper's PSO allocation (Eq. 32).

    Inertia falls linearly from ``inertia[0]`` to ``inertia[1]`` over the iterations; velocities
    are clamped to +-``v_max`` (default max(1, 0.2 M)); initial entries are nonzero with
    probability ``init_density`` (default min(0.5, 2 / M)). ``budget`` stops the loop early
    once expired (then the result depends on the machine's speed, not only on ``seed``). The
    plan returned is the best feasible particle seen, else the best particle.
    """
    started = time.perf_counter()
    n, m = problem.n_uavs, problem.n_targets
    _check_pso_options({"population": population, "iterations": iterations, "v_max": v_max,
                        "init_density": init_density})
    short = problem.shortfall() if problem.serve_all else {}
    if m == 0 or short.get("short_types") or short.get("unservable_targets"):
        allocation = Allocation.empty(problem)
        served = evaluate(problem, allocation).feasible
        return AllocatorResult(allocation, "pso",
                               termination=Termination.OPTIMAL if served
                               else Termination.INFEASIBLE,
                               solution_status=SolutionStatus.FEASIBLE if served
                               else SolutionStatus.NONE, seed=seed,
                               timings={"allocate": time.perf_counter() - started},
                               info={"best_fitness": [], "iterations": 0},
                               message="" if served else f"resources short: {short}")

    rng = np.random.default_rng(seed)
    speed_cap = max(1.0, 0.2 * m) if v_max is None else float(v_max)
    density = min(0.5, 2.0 / m) if init_density is None else float(init_density)
    shape = (population, n, m)
    positions = _initial_positions(rng, shape, m, density)
    velocity = rng.uniform(-speed_cap, speed_cap, size=shape)
    entries = round_positions(positions, m)
    flow_cache: dict[tuple[int, bytes], bool] = {}
    scorer = None if problem.plain else Scorer(problem)
    fitness, feasible = particle_fitness(problem, entries, infeasible_fitness, flow_cache,
                                         scorer)
    personal, personal_fitness = positions.copy(), fitness.copy()
    leader = int(np.argmax(personal_fitness))
    best_entries, best_feasible = entries[leader].copy(), bool(feasible[leader])
    best_fitness = float(fitness[leader])
    trajectory = [(0, best_fitness)]
    stopped, done = "iterations", 0

    for iteration in range(1, iterations + 1):
        if budget.expired():
            stopped = "time_limit"
            break
        weight = inertia[0] - (inertia[0] - inertia[1]) * (iteration - 1) / max(iterations - 1, 1)
        r1, r2 = rng.random((2, *shape))
        velocity = (weight * velocity + c1 * r1 * (personal - positions)
                    + c2 * r2 * (personal[leader] - positions))
        velocity = np.clip(velocity, -speed_cap, speed_cap)
        positions = np.clip(positions + velocity, 0, m)
        entries = round_positions(positions, m)
        fitness, feasible = particle_fitness(problem, entries, infeasible_fitness, flow_cache,
                                             scorer)
        better = fitness > personal_fitness
        personal[better], personal_fitness[better] = positions[better], fitness[better]
        leader = int(np.argmax(personal_fitness))
        # Keep the best feasible plan apart: a feasible utility below -100 still beats any
        # infeasible particle as an answer.
        feasible_now = np.nonzero(feasible)[0]
        pool = feasible_now if feasible_now.size else np.arange(len(fitness))
        top = int(pool[np.argmax(fitness[pool])])
        if (feasible[top] and not best_feasible) or (
                bool(feasible[top]) == best_feasible and fitness[top] > best_fitness):
            best_entries, best_fitness = entries[top].copy(), float(fitness[top])
            best_feasible = bool(feasible[top])
            trajectory.append((iteration, best_fitness))
        done = iteration

    allocation = Allocation.from_sequences(problem, decode_sequences(best_entries))
    verdict = evaluate(problem, allocation)
    return AllocatorResult(
        allocation, "pso",
        termination=(Termination.TIME_LIMIT if stopped == "time_limit"
                     else Termination.ITERATION_LIMIT),
        solution_status=SolutionStatus.FEASIBLE if verdict.feasible else SolutionStatus.NONE,
        seed=seed, timings={"allocate": time.perf_counter() - started},
        info={"best_fitness": trajectory, "iterations": done, "stopped": stopped,
              "population": population},
        message="" if verdict.feasible else "no feasible particle found",
    )
