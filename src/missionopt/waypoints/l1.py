"""L1 lateral guidance along a polyline of waypoints, as fixed-wing autopilots fly missions.

Park, Deyst and How, "A New Nonlinear Guidance Logic for Trajectory Tracking", AIAA Guidance,
Navigation and Control Conference, 2004: the law of PX4's and ArduPilot's L1 controllers.

The reference point lies on the path at distance L1 from the UAV, ahead of it; with eta the
angle from the velocity to the line of sight to that point, the lateral acceleration command is
a = 2 V^2 sin(eta) / L1, the turn rate omega = a / V = 2 V sin(eta) / L1, clipped to Eq. 5's
bound. On a circle of radius r >= L1 / 2 the law holds the circle exactly (sin eta = L1 / 2r);
on a straight line it is a second-order loop of damping 1/sqrt(2). Farther than L1 from the
path the UAV aims at the nearest path point. The default L1 is the UAV's minimum turning
radius: a turn at that radius then needs exactly the bound.

The polyline is walked forward only (a segment is left once the reference point passes its
end), so a path passing near itself is never taken for a later or earlier part; past the last
waypoint it continues straight. Each command records how far along the path its reference
point lies (``progress``, in the arc length of ``vertex_s``: the planned curve's at the
vertices), which places the UAV on its path for the check's measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..follow.reference import PathTable

FloatArray = NDArray[np.float64]


@dataclass
class L1Guidance:
    """Steers along ``waypoints`` (n, 2, frame metres). ``l1_distance`` in metres (None: the
    UAV's minimum turning radius V / omega_max, set at start)."""

    waypoints: FloatArray
    l1_distance: float | None = None
    vertex_s: FloatArray | None = None
    dt: float = 0.05
    name: str = "l1"
    _segment: int = field(default=0, init=False)
    progress: list[float] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.waypoints = np.asarray(self.waypoints, dtype=float).reshape(-1, 2)
        if len(self.waypoints) < 2:
            raise ValueError("L1 guidance needs at least two waypoints")
        if self.vertex_s is None:
            chords = np.hypot(*np.diff(self.waypoints, axis=0).T)
            self.vertex_s = np.concatenate([[0.0], np.cumsum(chords)])
        self.vertex_s = np.asarray(self.vertex_s, dtype=float)
        if self.l1_distance is not None and not self.l1_distance > 0.0:
            raise ValueError(f"L1 distance must be > 0, got {self.l1_distance}")

    def start(self, table: PathTable, speed: float, omega_max: float) -> None:
        """``table`` (the planned curve) is not used: the UAV sees only its waypoints."""
        self._speed, self._omega_max = float(speed), float(omega_max)
        self._l1 = self.l1_distance if self.l1_distance is not None else speed / omega_max
        self._segment = 0
        self.progress = []

    def _reference(self, p: FloatArray) -> FloatArray:
        """The point L1 ahead of ``p`` on the polyline (or its nearest point when farther);
        records its progress."""
        last = len(self.waypoints) - 2
        while True:
            a, b = self.waypoints[self._segment], self.waypoints[self._segment + 1]
            seg = b - a
            length = max(math.hypot(*seg), 1e-12)
            unit = seg / length
            along = float((p - a) @ unit)
            offset = float(unit[0] * (p - a)[1] - unit[1] * (p - a)[0])
            if abs(offset) >= self._l1:
                ahead = float(np.clip(along, 0.0, length))
            else:
                ahead = along + math.sqrt(self._l1 ** 2 - offset ** 2)
                if ahead > length and self._segment < last:
                    self._segment += 1
                    continue
            assert self.vertex_s is not None
            s0, s1 = self.vertex_s[self._segment], self.vertex_s[self._segment + 1]
            self.progress.append(float(s0 + ahead / length * (s1 - s0)))
            return a + ahead * unit

    def command(self, t: float, state: FloatArray) -> float:
        p = np.asarray(state[:2], dtype=float)
        ref = self._reference(p)
        eta = math.atan2(ref[1] - p[1], ref[0] - p[0]) - float(state[2])
        eta = math.atan2(math.sin(eta), math.cos(eta))
        omega = 2.0 * self._speed * math.sin(eta) / self._l1
        return float(np.clip(omega, -self._omega_max, self._omega_max))

    def stats(self) -> dict[str, Any]:
        return {"l1_distance": self._l1, "control_dt": self.dt, "commands": len(self.progress),
                "waypoints": len(self.waypoints)}
