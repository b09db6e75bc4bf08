"""Path-following controllers: NMPC on CasADi/IPOPT and a pure-pursuit baseline.

Both see the planned path through a `PathTable` and return a turn rate inside the Eq. 5 bound.

NMPC (time-indexed reference). V is constant, so the plan says where the UAV should be at every
instant: the point at arc length s = V t. Tracking that moving point follows the path *and* pins
the arrival times the coalition planner synchronised. Over a horizon of N intervals of length
dt_c the NLP (multiple shooting, one RK4 step per interval) is

    min  sum_k  q_n e_n,k^2 + q_t e_t,k^2 + q_h (2 - 2 cos(phi_k - h_k))
              + r (omega_k - omega_ref,k)^2 + r_d (omega_k - omega_k-1)^2      (k < N)
         + terminal weight * (the same state terms at k = N)
    s.t. X_0 = measured state,  X_k+1 = RK4(X_k, omega_k),  |omega_k| <= V / R_min

where e_n, e_t are the cross- and along-track errors of X_k in the frame of the reference point
at s = V (t + k dt_c), h_k its tangent heading and omega_ref = V kappa(s) the curvature
feed-forward. The reference enters as parameters (precomputed from the table at each call), so
the NLP is built once (symbolic graph expanded to SX) and reused for every step and UAV; V and
the bound are parameters and variable bounds. Each solve is warm-started from the previous
solution shifted by one interval; the first from a roll-out of the clipped feed-forward.

Pure pursuit: steer towards the path point a lookahead distance L ahead of the UAV's projection
on the path, omega = 2 V sin(alpha) / d (alpha the bearing of that point relative to the heading,
d its distance), clipped to the bound. It follows the path geometrically and does not control
timing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .reference import PathTable

FloatArray = NDArray[np.float64]


class Controller(Protocol):
    """Called every ``dt`` seconds of simulated time with the current state."""

    name: str
    dt: float

    def start(self, table: PathTable, speed: float, omega_max: float) -> None: ...

    def command(self, t: float, state: FloatArray) -> float: ...

    def stats(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class NMPCWeights:
    """Cost weights (SI units: metres, radians, seconds)."""

    cross_track: float = 1.0
    along_track: float = 0.5
    heading: float = 20.0
    effort: float = 20.0
    rate: float = 5.0
    terminal: float = 5.0


@lru_cache(maxsize=8)
def _build_solver(horizon: int, dt: float, weights: NMPCWeights, max_iter: int,
                  tol: float) -> ca.Function:
    """The NLP with parameters p = [x0 (3), V, omega_prev, x_ref, y_ref, h_ref (N+1 each),
    omega_ref (N)] and variables [X (3, N+1) column-major, U (N)]."""
    n = horizon
    x = ca.SX.sym("x", 3, n + 1)
    u = ca.SX.sym("u", n)
    p = ca.SX.sym("p", 5 + 4 * n + 3)
    x0, speed, u_prev = p[0:3], p[3], p[4]
    xr = p[5:5 + n + 1]
    yr = p[6 + n:7 + 2 * n]
    hr = p[7 + 2 * n:8 + 3 * n]
    ur = p[8 + 3 * n:8 + 4 * n]

    def rhs(state: ca.SX, omega: ca.SX) -> ca.SX:
        return ca.vertcat(speed * ca.cos(state[2]), speed * ca.sin(state[2]), omega)

    def state_cost(k: int) -> ca.SX:
        c, s = ca.cos(hr[k]), ca.sin(hr[k])
        ex, ey = x[0, k] - xr[k], x[1, k] - yr[k]
        e_t = c * ex + s * ey
        e_n = -s * ex + c * ey
        return (weights.cross_track * e_n**2 + weights.along_track * e_t**2
                + weights.heading * (2.0 - 2.0 * ca.cos(x[2, k] - hr[k])))

    cost = 0
    gaps = [x[:, 0] - x0]
    for k in range(n):
        xk, uk = x[:, k], u[k]
        k1 = rhs(xk, uk)
        k2 = rhs(xk + 0.5 * dt * k1, uk)
        k3 = rhs(xk + 0.5 * dt * k2, uk)
        k4 = rhs(xk + dt * k3, uk)
        gaps.append(x[:, k + 1] - (xk + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)))
        previous = u_prev if k == 0 else u[k - 1]
        cost += (state_cost(k) + weights.effort * (uk - ur[k]) ** 2
                 + weights.rate * (uk - previous) ** 2)
    cost += weights.terminal * state_cost(n)
    nlp = {"x": ca.vertcat(ca.vec(x), u), "f": cost, "g": ca.vertcat(*gaps), "p": p}
    options = {
        "expand": True,
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": max_iter,
        "ipopt.tol": tol,
        "ipopt.warm_start_init_point": "yes",
        "ipopt.mu_init": 1e-5,
    }
    return ca.nlpsol("nmpc", "ipopt", nlp, options)


@dataclass
class NMPCController:
    """Time-indexed NMPC tracking (module doc). ``dt`` is the control interval; the horizon
    covers ``horizon * dt`` seconds (default 20 x 0.15 s = 3 s, 150 m at 50 m/s). ``tol`` is
    IPOPT's; with mu_init 1e-5 a warm-started solve takes about one iteration, and the track
    moves by well under a millimetre against tol 1e-6."""

    horizon: int = 20
    dt: float = 0.15
    weights: NMPCWeights = field(default_factory=NMPCWeights)
    max_iter: int = 50
    tol: float = 1e-4
    name: str = "nmpc"

    def __post_init__(self) -> None:
        if self.horizon < 2:
            raise ValueError(f"NMPC horizon must be at least 2 steps, got {self.horizon}")
        if not self.dt > 0.0:
            raise ValueError(f"NMPC control interval must be > 0, got {self.dt}")
        self._solver = _build_solver(self.horizon, float(self.dt), self.weights,
                                     self.max_iter, self.tol)
        self._table: PathTable | None = None

    def __getstate__(self) -> dict[str, Any]:
        """Pickle the settings only; the CasADi solver is rebuilt on unpickling."""
        return {f: getattr(self, f) for f in
                ("horizon", "dt", "weights", "max_iter", "tol", "name")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.__post_init__()

    def start(self, table: PathTable, speed: float, omega_max: float) -> None:
        self._table, self._speed, self._omega_max = table, float(speed), float(omega_max)
        self._guess: FloatArray | None = None
        self._lam_x: FloatArray | None = None
        self._lam_g: FloatArray | None = None
        self._u_prev = 0.0
        self._solves = 0
        self._failures = 0
        self._iterations = 0

    def _reference(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        assert self._table is not None
        n, dt, v = self.horizon, self.dt, self._speed
        s_nodes = v * (t + dt * np.arange(n + 1))
        xy, heading, _ = self._table.at(s_nodes)
        _, _, kappa_mid = self._table.at(s_nodes[:-1] + 0.5 * v * dt)
        omega_ref = v * kappa_mid
        return xy, heading, omega_ref

    def _rollout(self, state: FloatArray, omega: FloatArray) -> FloatArray:
        """States (N+1, 3) under the given controls: the initial guess of the first solve."""
        from .model import rk4_step

        states = [np.asarray(state, dtype=float)]
        for w in omega:
            states.append(rk4_step(states[-1], self._speed, float(w), self.dt))
        return np.array(states)

    def command(self, t: float, state: FloatArray) -> float:
        if self._table is None:
            raise RuntimeError("NMPCController.start must be called before command")
        n, wmax = self.horizon, self._omega_max
        xy, heading, omega_ref = self._reference(t)
        # Keep the reference heading on the same 2 pi branch as the measured heading.
        heading = heading + 2.0 * np.pi * np.round((state[2] - heading[0]) / (2.0 * np.pi))
        p = np.concatenate([state, [self._speed, self._u_prev], xy[:, 0], xy[:, 1], heading,
                            omega_ref])
        if self._guess is None:
            u0 = np.clip(omega_ref, -wmax, wmax)
            # The UAV starts on its path, already turning: no rate penalty for keeping on.
            self._u_prev = float(u0[0])
            p[4] = self._u_prev
            guess = np.concatenate([self._rollout(state, u0).ravel(), u0])
        else:
            guess = self._guess
        bound = np.concatenate([np.full(3 * (n + 1), np.inf), np.full(n, wmax)])
        args: dict[str, Any] = {"x0": guess, "p": p, "lbx": -bound, "ubx": bound,
                                "lbg": 0.0, "ubg": 0.0}
        if self._lam_x is not None:
            args["lam_x0"], args["lam_g0"] = self._lam_x, self._lam_g
        sol = self._solver(**args)
        stats = self._solver.stats()
        self._solves += 1
        self._iterations += int(stats.get("iter_count", 0))
        w = np.asarray(sol["x"]).ravel()
        if not stats.get("success", False) or not np.all(np.isfinite(w)):
            self._failures += 1
            if not np.all(np.isfinite(w)):
                self._guess = self._lam_x = self._lam_g = None
                omega = float(np.clip(omega_ref[0], -wmax, wmax))
                self._u_prev = omega
                return omega
        self._shift(w, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        omega = float(np.clip(w[3 * (n + 1)], -wmax, wmax))
        self._u_prev = omega
        return omega

    def _shift(self, w: FloatArray, lam_x: FloatArray, lam_g: FloatArray) -> None:
        """Warm start for the next call: drop the first interval, repeat the last one."""
        n = self.horizon
        states = w[: 3 * (n + 1)].reshape(n + 1, 3)
        controls = w[3 * (n + 1):]
        next_state = self._rollout(states[-1], controls[-1:])[-1]
        states = np.vstack([states[1:], next_state])
        controls = np.concatenate([controls[1:], controls[-1:]])
        self._guess = np.concatenate([states.ravel(), controls])
        lx_states = lam_x[: 3 * (n + 1)].reshape(n + 1, 3)
        lx_controls = lam_x[3 * (n + 1):]
        self._lam_x = np.concatenate([np.vstack([lx_states[1:], lx_states[-1:]]).ravel(),
                                      lx_controls[1:], lx_controls[-1:]])
        lg = lam_g.reshape(n + 1, 3)
        self._lam_g = np.vstack([lg[1:], lg[-1:]]).ravel()

    def stats(self) -> dict[str, Any]:
        return {"solves": self._solves, "failures": self._failures,
                "mean_iterations": self._iterations / max(self._solves, 1),
                "horizon": self.horizon, "control_dt": self.dt}


@dataclass
class PurePursuitController:
    """Geometric baseline. ``lookahead`` in metres (None: the UAV's R_min, set at start)."""

    lookahead: float | None = None
    dt: float = 0.05
    name: str = "pure-pursuit"

    def __post_init__(self) -> None:
        if self.lookahead is not None and not self.lookahead > 0.0:
            raise ValueError(f"pure-pursuit lookahead must be > 0, got {self.lookahead}")
        if not self.dt > 0.0:
            raise ValueError(f"pure-pursuit control interval must be > 0, got {self.dt}")
        self._table: PathTable | None = None

    def start(self, table: PathTable, speed: float, omega_max: float) -> None:
        self._table, self._speed, self._omega_max = table, float(speed), float(omega_max)
        self._distance = self.lookahead if self.lookahead is not None else speed / omega_max
        self._progress = 0.0

    def command(self, t: float, state: FloatArray) -> float:
        if self._table is None:
            raise RuntimeError("PurePursuitController.start must be called before command")
        # Search ahead of the last projection only, so a path passing near itself is not
        # mistaken for an earlier or later part.
        reach = self._speed * self.dt + self._distance
        _, foot, _ = self._table.project(state[:2], self._progress + 0.5 * reach, reach)
        self._progress = max(self._progress, float(foot[0]))
        xy, _, _ = self._table.at(self._progress + self._distance)
        dx, dy = xy[0] - state[:2]
        alpha = math.atan2(dy, dx) - state[2]
        distance = max(math.hypot(dx, dy), 1e-9)
        omega = 2.0 * self._speed * math.sin(alpha) / distance
        return float(np.clip(omega, -self._omega_max, self._omega_max))

    def stats(self) -> dict[str, Any]:
        return {"lookahead": self._distance, "control_dt": self.dt}
