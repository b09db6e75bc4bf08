"""The paper's UAV kinematics (Eq. 4) under the turn-rate bound (Eq. 5), and its integrator.

State (x, y, phi), input omega: x' = V cos phi, y' = V sin phi, phi' = omega, |omega| <= V / R_min,
V constant. The input is held constant over each integration step (zero-order hold), which is
how a controller's command is applied; the classical fourth-order Runge-Kutta step then has a
local error O(dt^5): at dt = 0.05 s, V = 50 m/s, |omega| <= 1 rad/s, below 1e-6 m per step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def unicycle_rhs(state: FloatArray, speed: float, omega: float) -> FloatArray:
    """Time derivative of (x, y, phi) under Eq. 4."""
    return np.array([speed * np.cos(state[2]), speed * np.sin(state[2]), omega])


def rk4_step(state: FloatArray, speed: float, omega: float, dt: float) -> FloatArray:
    """One RK4 step of length dt with omega held constant."""
    k1 = unicycle_rhs(state, speed, omega)
    k2 = unicycle_rhs(state + 0.5 * dt * k1, speed, omega)
    k3 = unicycle_rhs(state + 0.5 * dt * k2, speed, omega)
    k4 = unicycle_rhs(state + dt * k3, speed, omega)
    return state + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def max_turn_rate(speed: float, min_turn_radius: float) -> float:
    """The bound of Eq. 5, V / R_min."""
    if not (speed > 0.0 and min_turn_radius > 0.0):
        raise ValueError(f"speed and min_turn_radius must be > 0, got {speed}, {min_turn_radius}")
    return speed / min_turn_radius
