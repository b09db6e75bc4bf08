"""Closed-loop simulation of one UAV following its planned path."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import PHPath
from .controllers import Controller
from .model import max_turn_rate, rk4_step
from .reference import PathTable

FloatArray = NDArray[np.float64]

# Simulated time past the end of the path, so the closest approach to the last target is seen.
DEFAULT_TAIL = 1.0
# A command within this fraction of the bound counts as saturated (IPOPT, an interior-point
# method, stops a hair inside an active bound).
SATURATION_TOL = 1e-3


@dataclass
class Track:
    """A simulated flight: rows at every integration step.

    ``t`` (n,), ``state`` (n, 3) = (x, y, phi), ``omega`` (n,) the turn rate applied from each row
    to the next (the last row repeats the last command); ``saturated`` (m,) marks each of the m
    controller commands that sat on the bound (within SATURATION_TOL); ``wall_time`` and
    ``cpu_time`` are the wall-clock and processor time of the loop.
    """

    t: FloatArray
    state: FloatArray
    omega: FloatArray
    saturated: NDArray[np.bool_]
    table: PathTable
    speed: float
    omega_max: float
    wall_time: float
    cpu_time: float
    controller: str
    controller_stats: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def real_time_factor(self) -> float:
        return self.duration / max(self.wall_time, 1e-12)

    def rows(self) -> FloatArray:
        """(n, 5): t, x, y, phi, omega."""
        return np.column_stack([self.t, self.state, self.omega])


def simulate(path: PHPath | Sequence[PHPath] | PathTable, speed: float, min_turn_radius: float,
             controller: Controller, *, initial_state: ArrayLike | None = None,
             dt: float = 0.05, duration: float | None = None,
             tail: float = DEFAULT_TAIL) -> Track:
    """Fly ``path`` (a PH path, a list of legs in flight order, or a table) at constant ``speed``.

    The UAV starts at ``initial_state`` (x, y, phi; default the path's start pose) at t = 0 and
    is integrated by RK4 with step ``dt``; the controller is called every ``controller.dt``
    seconds (a whole multiple of dt) and its command is held in between (zero-order hold),
    clipped to |omega| <= V / R_min. The flight lasts ``duration`` (default: the planned flight
    time length / V plus ``tail``).
    """
    omega_max = max_turn_rate(speed, min_turn_radius)
    if isinstance(path, PathTable):
        table = path
    else:
        table = PathTable.from_paths([path] if isinstance(path, PHPath) else list(path))
    if not dt > 0.0:
        raise ValueError(f"integration step dt must be > 0, got {dt}")
    ratio = controller.dt / dt
    steps_per_command = round(ratio)
    if steps_per_command < 1 or abs(ratio - steps_per_command) > 1e-9:
        raise ValueError(f"controller interval {controller.dt} s is not a whole multiple of "
                         f"the integration step {dt} s")
    if duration is None:
        duration = table.length / speed + tail
    if not duration > 0.0:
        raise ValueError(f"simulation duration must be > 0, got {duration}")
    if initial_state is None:
        xy, heading, _ = table.at(0.0)
        state = np.array([xy[0, 0], xy[0, 1], heading[0]])
    else:
        state = np.asarray(initial_state, dtype=float).reshape(3).copy()
    n_steps = int(np.ceil(duration / dt - 1e-9))
    states = np.empty((n_steps + 1, 3))
    omegas = np.empty(n_steps + 1)
    saturated = []
    states[0] = state
    controller.start(table, speed, omega_max)
    tic, cpu = time.perf_counter(), time.process_time()
    omega = 0.0
    for k in range(n_steps):
        if k % steps_per_command == 0:
            omega = float(np.clip(controller.command(k * dt, state), -omega_max, omega_max))
            saturated.append(abs(omega) >= omega_max * (1.0 - SATURATION_TOL))
        state = rk4_step(state, speed, omega, dt)
        states[k + 1] = state
        omegas[k] = omega
    wall, cpu = time.perf_counter() - tic, time.process_time() - cpu
    omegas[-1] = omega
    return Track(t=dt * np.arange(n_steps + 1), state=states, omega=omegas,
                 saturated=np.array(saturated, dtype=bool), table=table, speed=float(speed),
                 omega_max=omega_max, wall_time=wall, cpu_time=cpu, controller=controller.name,
                 controller_stats=controller.stats())
