"""A UAV's flight as pieces of PH path flown at constant speed, and the tracks they leave.

A *piece* is a stretch of path flown from time ``t0`` at ``speed`` towards a target; it ends
at the target, or (``cut``) where an event cut it short. A UAV's route is its pieces in time
order, each starting where the previous one ended; a UAV whose pieces run out holds at its
last pose until a replan gives it new ones. Two ways of flying a route:

* ``replay``: the exact kinematics of the plan, the UAV at arc length V (t - t0) of its piece
  (position, tangent heading and omega = V kappa evaluated on the PH quintics, no sampling).
* ``nmpc``: the following layer's unicycle under its NMPC, from the UAV's actual state at each
  event to the next (``missionopt.follow.simulate``); the replans start from the actual poses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..geometry import PHPath
from ..paths.loiter import split_at

FloatArray = NDArray[np.float64]

# Spacing of the rows of a track in the result, seconds (on a grid fixed from t = 0, so a row
# never moves when a later replan changes what follows it).
TRACK_DT = 0.1
# A slow piece keeps every k-th grid row, k the fewest that puts rows TRACK_DS metres apart
# (k depends on the speed alone, so a later cut leaves the rows before it in place): rows
# grow with the metres flown, not with the inverse of the speed.
TRACK_DS = 0.5
# Within this many seconds of a piece's end a cut keeps the whole piece.
_CUT_TOL = 1e-9


@dataclass(frozen=True)
class Piece:
    """``path`` flown at ``speed`` from ``t0`` towards ``target``, reaching it unless
    ``cut``; ``planned_at`` is the time of the plan that made it."""

    path: PHPath
    t0: float
    speed: float
    target: str
    cut: bool = False
    planned_at: float = 0.0

    def arrives(self, target: str) -> bool:
        return self.target == target and not self.cut

    @property
    def length(self) -> float:
        return self.path.length()

    @property
    def t1(self) -> float:
        return self.t0 + self.length / self.speed

    def end_pose(self) -> tuple[float, float, float]:
        return self.path.end_pose()

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """(x, y, heading) at time t (clamped to the piece)."""
        xy, heading, _ = path_states(self.path, np.array([self.speed * (t - self.t0)]))
        return float(xy[0, 0]), float(xy[0, 1]), float(heading[0])

    def split(self, t: float) -> tuple[Piece | None, PHPath | None]:
        """The part flown before t (a cut piece) and the path left after it."""
        s = self.speed * (t - self.t0)
        if s <= _CUT_TOL * max(self.length, 1.0):
            return None, self.path
        if s >= self.length * (1 - _CUT_TOL):
            return self, None
        before, after = split_at(self.path, s)
        return (replace(self, path=PHPath(tuple(before)), cut=True),
                PHPath(tuple(after)) if after else None)


def path_states(path: PHPath, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, tangent heading and signed curvature at arc lengths s of ``path``."""
    from ..follow.reference import segment_states

    return segment_states(path.segments, s)


def replay_rows(pieces: Sequence[Piece], dt: float = TRACK_DT) -> FloatArray:
    """(n, 5) rows [t, x, y, heading, omega] of the pieces: every grid time k dt inside a
    piece (every stride-th one on a piece slower than TRACK_DS / dt), and each piece's end
    (an arrival or a cut) exactly."""
    parts = []
    for piece in pieces:
        stride = max(1, math.ceil(TRACK_DS / (piece.speed * dt) - 1e-9))
        first = stride * math.ceil(piece.t0 / (stride * dt) - 1e-9)
        last = math.floor(piece.t1 / dt + 1e-9)
        times = dt * np.arange(first, last + 1, stride)
        times = times[(times >= piece.t0 - 1e-9) & (times < piece.t1 - 1e-9)]
        times = np.append(times, piece.t1)
        xy, heading, kappa = path_states(piece.path, piece.speed * (times - piece.t0))
        parts.append(np.column_stack([times, xy, heading, piece.speed * kappa]))
    if not parts:
        return np.empty((0, 5))
    rows = np.concatenate(parts)
    rows[:, 3] = np.unwrap(rows[:, 3])
    return rows


def nmpc_rows(pieces: Sequence[Piece], state: Sequence[float], t_start: float, t_end: float,
              min_turn_radius: float, controller: object) -> FloatArray:
    """Rows of the unicycle flown under ``controller`` from ``state`` at ``t_start`` along
    ``pieces`` (contiguous in time, the first starting at t_start) until ``t_end`` or the end
    of the last piece, on the TRACK_DT grid plus the last instant."""
    from ..follow import simulate

    speed = pieces[0].speed
    end = min(t_end, pieces[-1].t1)
    duration = end - t_start
    if duration <= 1e-9:
        return np.empty((0, 5))
    track = simulate([p.path for p in pieces], speed, min_turn_radius, controller,  # type: ignore[arg-type]
                     initial_state=state, duration=duration, tail=0.0)
    rows = track.rows()
    rows[:, 0] += t_start
    stride = max(1, round(TRACK_DT / (rows[1, 0] - rows[0, 0]))) if len(rows) > 1 else 1
    on_grid = np.abs(rows[:, 0] / TRACK_DT - np.round(rows[:, 0] / TRACK_DT)) < 1e-6
    keep = on_grid if on_grid.any() else np.arange(len(rows)) % stride == 0
    keep[-1] = True
    return rows[keep]
