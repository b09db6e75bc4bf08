"""Curvature-adaptive sampling of a planned path into the fewest waypoints within a tolerance.

The fewest vertices (greedily) whose polyline stays within a tolerance of the PH curve, every
leg's end (a target) among them.

Each leg is sampled densely by arc length (``PathTable``, 0.25 m); from each vertex the next is
the farthest dense sample whose chord keeps every sample between within the tolerance (found by
doubling, then bisection, each candidate checked on all its samples). Straight stretches thus
get one chord and tight turns many short ones. The budget is the tolerance less the dense
samples' own chord error (ds^2 kappa_max / 8) and the rounding of the written coordinates.

Then each interior vertex is moved along the curve's normal, to the outside of the bend, by the
mean signed deviation of the curve from its two chords (2/3 of a chord's sagitta on an arc):
the polyline then crosses the curve on every chord instead of lying inside every bend, so a UAV
flying it cuts no bend short and keeps the planned flight time (on the paper's 5.1 the
arrival spread flown under L1 guidance falls from 0.118 s to 0.031 s at 2 m). A move that
would take a chord beyond the budget (an S-bend) is not made.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from ..follow.reference import PathTable
from ..geometry import PHPath

FloatArray = NDArray[np.float64]

DEFAULT_TOLERANCE = 2.0  # m
MIN_TOLERANCE = 0.1  # m: ten times the rounding of the written coordinates
ROUNDING = 0.01  # m: coordinates are written to 1e-7 degree (MAVLink's integer precision)
DENSE_DS = 0.25  # m


@dataclass(frozen=True)
class Polyline:
    """A sampled path: ``xy`` (n, 2) vertices, ``s`` (n,) their arc lengths along the curve,
    ``leg_ends`` the vertex index of each leg's end (its target)."""

    xy: FloatArray
    s: FloatArray
    leg_ends: tuple[int, ...]


def chord_deviation(points: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """The largest distance of ``points`` (m, 2) from the segment a-b."""
    if len(points) == 0:
        return 0.0
    seg = b - a
    length2 = float(seg @ seg)
    rel = points - a
    u = np.clip(rel @ seg / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(points))
    return float(np.max(np.hypot(*(rel - u[:, None] * seg).T)))


def _greedy(xy: FloatArray, budget: float) -> list[int]:
    """Indices of the dense samples kept as vertices (first and last always)."""
    n = len(xy)
    keep = [0]
    i = 0
    while i < n - 1:
        def fits(j: int, i: int = i) -> bool:
            return chord_deviation(xy[i + 1:j], xy[i], xy[j]) <= budget

        good, step = i + 1, 1  # neighbours always fit: no sample lies between them
        bad: int | None = None
        while bad is None and good < n - 1:  # doubling
            candidate = min(good + step, n - 1)
            if fits(candidate):
                good, step = candidate, 2 * step
            else:
                bad = candidate
        while bad is not None and bad - good > 1:  # bisection between a fit and a misfit
            mid = (good + bad) // 2
            if fits(mid):
                good = mid
            else:
                bad = mid
        keep.append(good)
        i = good
    return keep


def signed_mean_deviation(points: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """The mean signed distance of ``points`` from the line a-b (positive to its left)."""
    if len(points) == 0:
        return 0.0
    seg = b - a
    length = float(np.hypot(*seg))
    if length == 0.0:
        return 0.0
    rel = points - a
    return float(np.mean((seg[0] * rel[:, 1] - seg[1] * rel[:, 0]) / length))


def _balanced(xy: FloatArray, heading: FloatArray, keep: list[int], budget: float
              ) -> FloatArray:
    """The kept vertices, each interior one moved across the curve by the mean signed
    deviation of the curve from its two chords, so that the polyline runs on both sides of the
    curve (a chord of a bend lies inside it: flown as it is, every bend would be cut short).
    A vertex whose move takes a chord beside it beyond ``budget`` (an S-bend) stays on the
    curve."""
    bulge = [signed_mean_deviation(xy[i + 1:j], xy[i], xy[j])
             for i, j in pairwise(keep)]
    shift = np.zeros(len(keep))
    shift[1:-1] = 0.5 * (np.array(bulge[:-1]) + np.array(bulge[1:]))
    normal = np.column_stack([-np.sin(heading[keep]), np.cos(heading[keep])])
    while True:
        vertices = xy[keep] + shift[:, None] * normal
        over = [n for n, (i, j) in enumerate(pairwise(keep))
                if chord_deviation(xy[i + 1:j], vertices[n], vertices[n + 1]) > budget]
        if not over:
            return vertices
        for n in over:  # the on-curve vertices fit by construction of the greedy pass
            shift[n] = shift[n + 1] = 0.0


def sample_legs(legs: Sequence[PHPath], tolerance: float = DEFAULT_TOLERANCE) -> Polyline:
    """The vertices of ``legs`` flown one after the other (module doc)."""
    if not tolerance >= MIN_TOLERANCE:
        raise ValueError(f"tolerance must be >= {MIN_TOLERANCE} m, got {tolerance}")
    points: list[FloatArray] = []
    lengths: list[FloatArray] = []
    ends: list[int] = []
    offset = 0.0
    for k, leg in enumerate(legs):
        table = PathTable.from_paths([leg], ds=DENSE_DS)
        chord_error = table.ds ** 2 * float(np.max(np.abs(table.kappa))) / 8.0
        budget = tolerance - chord_error - ROUNDING
        keep = _greedy(table.xy, budget)
        first = 0 if k == 0 else 1  # a leg starts where the previous one ended
        points.append(_balanced(table.xy, table.heading, keep, budget)[first:])
        lengths.append(offset + table.s[keep[first:]])
        ends.append(sum(len(p) for p in points) - 1)
        offset += table.length
    return Polyline(np.vstack(points), np.concatenate(lengths), tuple(ends))
