"""Building the free-space table (:mod:`.freespace`) from full ``ph-pso`` runs on a grid.

``build_table`` runs the full estimator at every node of a ``log2 d`` x ``phi`` grid (the
best of two seeded runs by cost) and at every cell centre, and marks the cells where the
table's interpolated answer is good (the notes of :mod:`.freespace`);
``benchmarks/scale/make_freespace_table.py`` writes the committed table with it.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import World
from .base import LegEstimate, LegQuery, spawn_seeds
from .estimators import PHPSOEstimator
from .freespace import DIM, TOLERANCE, FreeSpaceTable, table_answers


def normalised_query(d: float, phi: float, radius: float = 50.0,
                     smooth_weight: float = 0.8) -> LegQuery:
    """The leg from the origin, heading ``phi``, to (d R_min, 0)."""
    return LegQuery((0.0, 0.0), float(phi), (float(d) * radius, 0.0), radius, None,
                    smooth_weight)


def build_table(log2_d: np.ndarray, phi: np.ndarray, seed: int, smooth_weight: float = 0.8,
                tolerance: float = TOLERANCE, runs: int = 2) -> FreeSpaceTable:
    """Run the full estimator at every node (best of ``runs`` seeded runs by cost) and at
    every cell centre, and mark the cells where interpolation is good (module notes)."""
    est = PHPSOEstimator(freespace=False)
    world = World([])
    radius = 50.0

    def best_of(points: list[tuple[float, float]], salt: int) -> list[LegEstimate]:
        queries = [normalised_query(2.0 ** x, y, radius, smooth_weight) for x, y in points]
        seeds = spawn_seeds(seed + salt, runs * len(queries))
        answers = [est.estimate_seeded(queries, world, seeds[r::runs]) for r in range(runs)]
        best = []
        for k in range(len(queries)):
            tries = [a[k] for a in answers]
            feasible = [t for t in tries if t.feasible] or tries
            best.append(min(feasible, key=lambda t: (t.cost if t.cost is not None
                                                     else math.inf)))
        return best

    shape = (len(log2_d), len(phi))
    at_nodes = best_of([(x, y) for x in log2_d for y in phi], 0)
    # A node answered with an excursion node (a loop) has no one-segment vector: NaN.
    x = np.array([e.info["x"] if e.feasible and len(e.info["x"]) == DIM
                  else np.full(DIM, np.nan) for e in at_nodes]).reshape(*shape, DIM)
    ratio = np.array([e.length for e in at_nodes]).reshape(shape) / (
        radius * 2.0 ** np.asarray(log2_d)[:, None])
    # At phi = pi the two mirror images are equally good: take the one nearer its neighbour.
    if math.isclose(phi[-1], math.pi):
        flip = np.abs(-x[:, -1, 2] - x[:, -2, 2]) < np.abs(x[:, -1, 2] - x[:, -2, 2])
        x[flip, -1, 2] *= -1.0
    table = FreeSpaceTable(np.asarray(log2_d, float), np.asarray(phi, float), x, ratio,
                           np.ones((shape[0] - 1, shape[1] - 1), dtype=bool),
                           np.zeros((shape[0] - 1, shape[1] - 1)), float(smooth_weight),
                           float(tolerance), int(seed))
    mid_x, mid_y = 0.5 * (log2_d[1:] + log2_d[:-1]), 0.5 * (phi[1:] + phi[:-1])
    centres = [(a, b) for a in mid_x for b in mid_y]
    full = np.array([e.length for e in best_of(centres, 1)]).reshape(len(mid_x), len(mid_y))
    queries = [normalised_query(2.0 ** a, b, radius, smooth_weight) for a, b in centres]
    answers = table_answers(queries, world, table=table)
    guess = np.array([math.inf if a is None else a.length for a in answers]).reshape(full.shape)
    error = np.abs(guess - full) / full
    corners = np.isfinite(x[..., 0])
    corners = corners[:-1, :-1] & corners[1:, :-1] & corners[:-1, 1:] & corners[1:, 1:]
    good = corners & (error <= tolerance)
    return FreeSpaceTable(table.log2_d, table.phi, x, ratio, good,
                          np.where(np.isfinite(error), error, np.inf), float(smooth_weight),
                          float(tolerance), int(seed))
