"""Scale-free answers of the ``ph-pso`` estimator for legs in free space, from a committed table.

Why a table works. A leg whose chord is clear (no visibility-graph waypoints) is, away from
obstacles and walls, a problem with no world in it: the cost (Eq. 25,
``w L / L_ref + (1 - w) R_min E_bend`` with ``L_ref`` the chord) and the curvature bound are
invariant under translation, rotation, reflection and scaling. In units of R_min the optimal
leg therefore depends only on

* ``d``: the chord length over R_min, and
* ``phi``: the start heading relative to the bearing of the goal, folded into [0, pi]
  (a heading of -phi is the mirror image of +phi),

for a given smoothing weight w, and so does its decision vector (:mod:`.shape`; for one
segment: the moduli over the chord and the arrival heading relative to the bearing).

The table (``freespace_ph.npz``, built by :mod:`.freespace_build` for
``benchmarks/scale/make_freespace_table.py`` with a seed) holds, on a grid of ``log2 d`` x
``phi``, the decision vector of the best of two seeded full ``ph-pso`` runs and its length over
the chord. Each grid cell was checked at its centre: a
cell is ``good`` when its corners hold a one-segment answer and the curve of the interpolated
vector at the centre is flyable and within ``tolerance`` (relative) of a full answer there.

A query is answered from the table when

1. its chord is clear, its smoothing weight is the table's, and (d, phi) falls in a good cell
   (the short legs turning back, which need a loop, have no good cells);
2. the curve of the interpolated decision vector, placed on the query, passes the estimator's
   own exact re-check in this world (exact curvature maximum, clearance of the obstacles and
   the region walls: ``LegGroup.evaluate(..., exact=True)``); and
3. with an arrival sector (an entry sector, or a wall within 2 R_min of the goal), its arrival
   heading lies in the sector.

Then the curve is flyable here, and (the constraints of this world only removing candidates)
the free-space optimum is this leg's optimum too; the answer is that curve, its exact length,
``status="free-space-table"``. Every other query goes to the full estimator.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..geometry import NoPathError, World
from .base import LegEstimate, LegQuery
from .shape import LegGroup, LegSpec, leg_spec

TABLE_FILE = Path(__file__).with_name("freespace_ph.npz")
# The interpolated curve at a cell centre may differ by this much (relative) from the full
# answer there.
TOLERANCE = 0.005
# A one-segment decision vector: two moduli over the chord, the arrival heading offset.
DIM = 3


@dataclass(frozen=True)
class FreeSpaceTable:
    """Decision vectors ``x`` (log2_d, phi, DIM) and lengths over the chord ``ratio`` on the
    grid ``log2_d`` x ``phi`` (start heading +phi, goal on the +x axis); ``good[a, b]`` marks
    the cell between nodes (a, b) and (a + 1, b + 1) as verified (module notes)."""

    log2_d: np.ndarray
    phi: np.ndarray
    x: np.ndarray
    ratio: np.ndarray
    good: np.ndarray
    centre_error: np.ndarray
    smooth_weight: float
    tolerance: float
    seed: int

    def save(self, path: str | Path) -> None:
        np.savez_compressed(path, log2_d=self.log2_d, phi=self.phi, x=self.x, ratio=self.ratio,
                            good=self.good, centre_error=self.centre_error,
                            smooth_weight=self.smooth_weight, tolerance=self.tolerance,
                            seed=self.seed)

    @classmethod
    def load(cls, path: str | Path) -> FreeSpaceTable:
        with np.load(path) as data:
            return cls(data["log2_d"], data["phi"], data["x"], data["ratio"], data["good"],
                       data["centre_error"], float(data["smooth_weight"]),
                       float(data["tolerance"]), int(data["seed"]))

    def lookup(self, d: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x (k, DIM), usable (k,)) for chords ``d`` (R_min) and folded headings ``phi``:
        the bilinear decision vector, and whether its cell is good."""
        x, y = np.log2(np.maximum(d, 1e-300)), np.asarray(phi, dtype=float)
        a = np.searchsorted(self.log2_d, x, side="right") - 1
        b = np.searchsorted(self.phi, y, side="right") - 1
        inside = (x >= self.log2_d[0]) & (x <= self.log2_d[-1]) & (y >= self.phi[0]) & (
            y <= self.phi[-1])
        a = np.clip(a, 0, len(self.log2_d) - 2)
        b = np.clip(b, 0, len(self.phi) - 2)
        u = ((x - self.log2_d[a]) / (self.log2_d[a + 1] - self.log2_d[a]))[:, None]
        v = ((y - self.phi[b]) / (self.phi[b + 1] - self.phi[b]))[:, None]
        t = self.x
        vector = ((1 - u) * (1 - v) * t[a, b] + u * (1 - v) * t[a + 1, b]
                  + (1 - u) * v * t[a, b + 1] + u * v * t[a + 1, b + 1])
        usable = inside & self.good[a, b] & np.isfinite(vector).all(axis=1)
        return vector, usable


@functools.cache
def shipped_table() -> FreeSpaceTable:
    """The committed table (loaded once)."""
    return FreeSpaceTable.load(TABLE_FILE)


def canonical(queries: Sequence[LegQuery]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(chord in metres, d = chord / R_min, signed start heading relative to the bearing in
    (-pi, pi]) of each query."""
    q = np.array([(*x.start, x.start_heading, *x.goal, x.min_turn_radius) for x in queries],
                 dtype=float).reshape(-1, 6)
    dx, dy = q[:, 3] - q[:, 0], q[:, 4] - q[:, 1]
    chord = np.hypot(dx, dy)
    relative = np.angle(np.exp(1j * (q[:, 2] - np.arctan2(dy, dx))))
    return chord, chord / q[:, 5], relative


def in_sector(heading: float, sector: tuple[float, float]) -> bool:
    """Whether ``heading`` lies in the sector [lo, hi] (lo <= hi <= lo + 2 pi; wrapped)."""
    lo, hi = sector
    return (heading - lo) % (2.0 * math.pi) <= hi - lo


def table_answers(queries: Sequence[LegQuery], world: World,
                  specs: Sequence[LegSpec | None] | None = None,
                  table: FreeSpaceTable | None = None) -> list[LegEstimate | None]:
    """The table's answer for every query it covers (module notes), None for the others.
    ``specs`` are the queries' leg specs when the caller has them (None: unreachable)."""
    out: list[LegEstimate | None] = [None] * len(queries)
    if not queries:
        return out
    table = shipped_table() if table is None else table
    _, d, relative = canonical(queries)
    vector, usable = table.lookup(d, np.abs(relative))
    vector[:, 2] *= np.where(relative < 0.0, -1.0, 1.0)  # the mirror image
    usable &= np.array([q.smooth_weight == table.smooth_weight for q in queries])
    rows, free = [], []
    for k in np.flatnonzero(usable):
        try:
            spec = specs[k] if specs is not None else leg_spec(queries[k], world)
        except NoPathError:
            spec = None
        if spec is not None and len(spec.waypoints) == 0:
            rows.append(int(k))
            free.append(replace(spec, goal_sector=None) if spec.goal_sector else spec)
    if not rows:
        return out
    group = LegGroup(free, world)
    ev = group.evaluate(vector[rows][:, None, :], exact=True)
    for p, k in enumerate(rows):
        heading = float(ev.arrival_heading[p, 0])
        sector = queries[k].goal_sector
        if not ev.feasible[p, 0] or (sector is not None and not in_sector(heading, sector)):
            continue
        x = vector[k].copy()
        out[k] = LegEstimate(
            length=float(ev.length[p, 0]), path=group.decode(x, p), arrival_heading=heading,
            cost=float(ev.cost[p, 0]), status="free-space-table",
            info={"x": x, "d": float(d[k]), "phi": float(relative[k]),
                  "ref_length": free[p].ref_length, "violation": 0.0,
                  "max_curvature": float(ev.curvature[p, 0]), "waypoints": free[p].waypoints})
    return out


def spec_answers(specs: Sequence[LegSpec], world: World) -> list[LegEstimate | None]:
    """``table_answers`` for leg specs without an excursion node (a planner's legs, whose
    L_before only shifts the cost), each with the spec and its decision vector in the spec's
    own layout (``info["spec"]``, ``info["x"]``), as the full estimator's answers carry."""
    queries = [LegQuery(s.start, s.start_heading, s.goal, s.min_turn_radius, s.goal_sector,
                        s.smooth_weight) for s in specs]
    answers = table_answers(queries, world, [s if s.excursion_reach == 0.0 else None
                                             for s in specs])
    for spec, answer in zip(specs, answers, strict=True):
        if answer is None:
            continue
        x = answer.info["x"].copy()
        if spec.goal_sector is not None:  # the arrival as a fraction of the sector
            lo, hi = spec.goal_sector
            assert answer.arrival_heading is not None
            x[2] = (answer.arrival_heading - lo) % (2.0 * math.pi) / (hi - lo) if hi > lo else 0.0
        answer.info.update(x=x, spec=spec)
    return answers
