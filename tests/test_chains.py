"""The shortest target chains (compiled Floyd-Warshall) and the per-problem derived tables."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from instances import random_problem

from missionopt.allocation._chains import floyd_warshall
from missionopt.allocation._exact import satisfies_triangle
from missionopt.allocation.problem import shortest_chain_lengths


def numpy_floyd_warshall(d: np.ndarray) -> np.ndarray:
    """The whole-array formulation the compiled loop replaces."""
    for k in range(d.shape[0]):
        d = np.minimum(d, d[:, k:k + 1] + d[k:k + 1, :])
    return d


def brute_chains(start: np.ndarray, legs: np.ndarray) -> np.ndarray:
    """Shortest start -> ... -> j over every ordered chain of distinct targets (tiny M)."""
    m = legs.shape[0]
    best = start.astype(float).copy()
    for size in range(2, m + 1):
        for chain in itertools.permutations(range(m), size):
            length = start[chain[0]] + sum(legs[a, b] for a, b in itertools.pairwise(chain))
            best[chain[-1]] = min(best[chain[-1]], length)
    return best


@pytest.mark.parametrize("seed", range(6))
def test_floyd_warshall_gives_numpys_numbers_and_the_shortest_chains(seed):
    rng = np.random.default_rng(seed)
    m = 7
    legs = rng.uniform(1.0, 100.0, (m, m)) * rng.choice([1.0, 5.0], (m, m))
    legs[rng.random((m, m)) < 0.15] = np.inf  # legs no UAV can fly
    np.fill_diagonal(legs, 0.0)
    want = numpy_floyd_warshall(legs.copy())
    got = legs.copy()
    floyd_warshall(got)
    np.testing.assert_array_equal(got, want)
    assert (got < legs).any()  # the chains do shorten some legs
    start = rng.uniform(1.0, 300.0, m)
    np.testing.assert_allclose(np.min(start[:, None] + got, axis=0), brute_chains(start, legs),
                               rtol=1e-12)


def test_chains_and_triangle_verdicts_are_computed_once_per_problem():
    problem = random_problem(3, 4, 6, detours=True)
    chains = shortest_chain_lengths(problem)
    assert shortest_chain_lengths(problem) is chains and not chains.flags.writeable
    assert satisfies_triangle(problem) is satisfies_triangle(problem)
    for i in range(problem.n_uavs):
        legs = problem.leg[i].astype(float)
        np.fill_diagonal(legs, 0.0)
        np.testing.assert_allclose(chains[i], brute_chains(problem.start_leg[i], legs),
                                   rtol=1e-12)
    assert (chains < problem.start_leg - 1e-9).any()  # detours: chains beat some direct legs

