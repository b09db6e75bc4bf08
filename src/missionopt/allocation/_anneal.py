"""Simulated annealing over per-UAV sequences, for small instances (lns's restarts).

Small coalition-forcing instances have deep local optima whose coalitions differ at most
targets from the optimum's; a destroy-repair of a few targets cannot leave them. Annealing
with thousands of cheap moves per second (scored by lns's fast objective, resources checked
exactly by :class:`ResourceCheck`) crosses those basins; lns then polishes what it finds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from .problem import AllocationProblem

# Instances up to this size get annealing restarts: the resource check walks all 2^M target
# subsets and tabulates all 2^N UAV subsets.
MAX_UAVS = 12
MAX_TARGETS = 8

_STOP_EVERY = 500

Sequences = tuple[tuple[int, ...], ...]


def small_enough(problem: AllocationProblem) -> bool:
    """Whether :class:`ResourceCheck` (and so annealing) takes this instance."""
    return problem.n_uavs <= MAX_UAVS and problem.n_targets <= MAX_TARGETS


class ResourceCheck:
    """Whether coalitions admit a consumption meeting every requirement.

    Per resource type this is a transportation problem with uncapacitated member -> target
    arcs, which is feasible exactly when every set S of served targets requires no more than
    the members of S hold together (Hall's condition, Gale's supply-demand theorem). All 2^M
    sets are walked, each from its subset without the lowest target."""

    def __init__(self, problem: AllocationProblem) -> None:
        if not small_enough(problem):
            raise ValueError(f"ResourceCheck is for at most {MAX_UAVS} UAVs and {MAX_TARGETS} "
                             f"targets, got {problem.n_uavs} x {problem.n_targets}")
        n, self.n_types = problem.n_uavs, problem.n_types
        resources = problem.resources.tolist()
        self.requirement = problem.requirement.tolist()
        self.held = [[0] * self.n_types]
        for mask in range(1, 1 << n):
            low = (mask & -mask).bit_length() - 1
            rest = self.held[mask & (mask - 1)]
            self.held.append([a + b for a, b in zip(rest, resources[low], strict=True)])

    def feasible(self, member_masks: Sequence[int]) -> bool:
        """``member_masks[j]``: bit i set when UAV i is a member of target j (0: unserved)."""
        requirement, held, types = self.requirement, self.held, range(self.n_types)
        size = 1 << len(member_masks)
        union = [0] * size
        demand = [[0] * self.n_types] * size
        for subset in range(1, size):
            low = (subset & -subset).bit_length() - 1
            rest = subset & (subset - 1)
            union[subset] = union[rest] | member_masks[low]
            need = demand[rest]
            if member_masks[low]:
                need = [a + b for a, b in zip(need, requirement[low], strict=True)]
            demand[subset] = need
            have = held[union[subset]]
            for k in types:
                if need[k] > have[k]:
                    return False
        return True


def member_masks(seqs: Sequence[Sequence[int]], n_targets: int) -> list[int]:
    masks = [0] * n_targets
    for i, seq in enumerate(seqs):
        for j in seq:
            masks[j] |= 1 << i
    return masks


def exchange_targets(seqs: Sequences, a: int, b: int) -> Sequences:
    """Targets a and b trade coalitions: every member flies to the other target where it flew
    to its own."""
    return tuple(tuple(b if t == a else a if t == b else t for t in seq) for seq in seqs)


def trade_members(seqs: Sequences, j: int, giver: int, k: int, taker: int) -> Sequences:
    """Member ``giver`` of j and member ``taker`` of k trade places: each flies to the other's
    target where it flew to its own."""
    new = list(seqs)
    new[giver] = tuple(k if t == j else t for t in seqs[giver])
    new[taker] = tuple(j if t == k else t for t in seqs[taker])
    return tuple(new)


def anneal(seqs: Sequences, score: Callable[[Sequences], float | None],
           check: ResourceCheck, candidates: np.ndarray, rng: np.random.Generator,
           steps: int, t_start: float, t_end: float, stop: Callable[[], bool]
           ) -> tuple[float, Sequences] | None:
    """The best plan (utility by ``score``, sequences) met while annealing from ``seqs`` for
    ``steps`` moves (fewer if ``stop()`` says so, asked every ``_STOP_EVERY``), the
    temperature falling geometrically from ``t_start`` to ``t_end``; None if ``seqs`` itself
    cannot be scored.

    A move, on a random served target j: swap a member for a candidate outsider (inserted at a
    random position), add one, drop one, move j within a member's sequence, exchange j's
    coalition with another target's, or trade a member with another target's. Metropolis
    acceptance on the score; a move whose coalitions no consumption can cover is refused."""
    n, m = candidates.shape
    current = tuple(tuple(s) for s in seqs)
    value = score(current)
    if value is None:
        return None
    best = (value, current)
    masks = member_masks(current, m)
    cooling = (t_end / t_start) ** (1.0 / max(steps, 1))
    temperature = t_start
    for step in range(steps):
        if step % _STOP_EVERY == 0 and stop():
            break
        temperature *= cooling
        served = [j for j in range(m) if masks[j]]
        if not served:
            break
        j = served[int(rng.integers(len(served)))]
        members = [i for i in range(n) if masks[j] >> i & 1]
        outsiders = [i for i in range(n) if not masks[j] >> i & 1 and candidates[i, j]]
        moved = _random_move(current, j, members, outsiders, served, masks, candidates, rng)
        if moved is None:
            continue
        new_value = score(moved)
        if new_value is None:
            continue
        if new_value < value and rng.random() >= math.exp((new_value - value) / temperature):
            continue
        moved_masks = member_masks(moved, m)
        if not check.feasible(moved_masks):
            continue
        current, value, masks = moved, new_value, moved_masks
        if value > best[0]:
            best = (value, current)
    return best


def _random_move(seqs: Sequences, j: int, members: list[int], outsiders: list[int],
                 served: list[int], masks: list[int], candidates: np.ndarray,
                 rng: np.random.Generator) -> Sequences | None:
    """One random move of :func:`anneal` on target j (None when the drawn kind does not
    apply)."""
    new = [list(s) for s in seqs]

    def pick(options: Sequence[int]) -> int:
        return options[int(rng.integers(len(options)))]

    kind = rng.random()
    if kind < 0.45:  # swap (0.30) or add (0.15) a member
        if not outsiders:
            return None
        joining = pick(outsiders)
        if kind < 0.30:
            new[pick(members)].remove(j)
        new[joining].insert(int(rng.integers(len(new[joining]) + 1)), j)
    elif kind < 0.60:  # drop a member
        if len(members) < 2:
            return None
        new[pick(members)].remove(j)
    elif kind < 0.80:  # move j within a member's sequence
        i = pick(members)
        if len(new[i]) < 2:
            return None
        new[i].remove(j)
        new[i].insert(int(rng.integers(len(new[i]) + 1)), j)
    else:
        other = pick(served)
        if other == j:
            return None
        if kind < 0.90:
            return exchange_targets(seqs, j, other)
        givers = [i for i in members if not masks[other] >> i & 1 and candidates[i, other]]
        takers = [i for i in range(len(seqs)) if masks[other] >> i & 1
                  and not masks[j] >> i & 1 and candidates[i, j]]
        if not givers or not takers:
            return None
        return trade_members(seqs, j, pick(givers), other, pick(takers))
    return tuple(tuple(s) for s in new)
