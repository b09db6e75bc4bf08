"""Particle swarm optimisation (the paper's Eq. 27) for many independent problems at once.

P problems of the same dimension D each get a swarm of S particles; positions are arrays
(P, S, D) and the objective scores a whole batch in one call. The update is Eq. 27,

    v <- omega v + c1 r1 (p_best - x) + c2 r2 (g_best - x),    x <- x + v,

with c1 = c2 = 2 and S = 50 (Table 3). The paper does not give omega; we use the common
linearly decreasing inertia from 0.9 (exploration) to 0.4 (exploitation) over the iteration
budget. Velocities are clamped to ``velocity_clamp`` times the bound range per coordinate, and
positions are clipped to the bounds with the offending velocity component zeroed (absorbing
walls), so no particle leaves the box. A problem stops when its global best has not improved by
more than ``stall_tolerance`` (relative) for ``stall_iterations`` iterations; the batch stops at
``iterations`` or when its ``budget`` (:class:`missionopt.budget.Budget`) expires, checked
before every iteration. Stopped problems are no longer evaluated.

With the compiled PH backend (the default; ``geometry.ph.backend()``) the update and the
bests run as compiled loops (``_swarm_kernels``) that give bit-identical numbers: a batch of
a few legs spends more time in a dozen small numpy operations per iteration than in its
fitness kernel.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from ..budget import UNLIMITED, Budget
from ..geometry import kernel_cache
from ..geometry.ph import backend
from ..registry import OptionValueError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
# objective(x of shape (P', S, D), problem indices (P',)) -> fitness (P', S), lower is better.
Objective = Callable[[FloatArray, IntArray], FloatArray]


@dataclass(frozen=True)
class PSOOptions:
    population: int = 50
    iterations: int = 100
    c1: float = 2.0
    c2: float = 2.0
    inertia_start: float = 0.9
    inertia_end: float = 0.4
    velocity_clamp: float = 0.2
    stall_iterations: int = 20
    stall_tolerance: float = 1e-6
    budget: Budget = UNLIMITED

    def __post_init__(self) -> None:
        if self.population < 2 or self.iterations < 1:
            raise OptionValueError("PSO needs population >= 2 and iterations >= 1")
        if not 0.0 < self.velocity_clamp <= 1.0:
            raise OptionValueError("velocity_clamp must be in (0, 1]")

    def inertia(self, iteration: int) -> float:
        frac = min(iteration / max(self.iterations - 1, 1), 1.0)
        return self.inertia_start + (self.inertia_end - self.inertia_start) * frac


class Swarm:
    """Positions, velocities and personal/global bests of P swarms (ask/tell interface).

    ``seeds`` (P, k, D) become the first k particles; the rest are uniform in the bounds.
    ``rng`` is one Generator for all problems, or one per problem: then every problem's
    trajectory is independent of which other problems share the batch. The backend (compiled
    loops or numpy) is the one selected when the swarm is made.
    """

    def __init__(self, lower: FloatArray, upper: FloatArray,
                 rng: np.random.Generator | Sequence[np.random.Generator],
                 options: PSOOptions, seeds: FloatArray | None = None) -> None:
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        if self.lower.shape != self.upper.shape or self.lower.ndim != 2:
            raise ValueError("PSO bounds must both have shape (P, D)")
        if np.any(self.upper < self.lower):
            raise ValueError("PSO upper bounds must be >= lower bounds")
        self.options = options
        self._kernels = _compiled()
        p, d = self.lower.shape
        if not isinstance(rng, np.random.Generator) and len(rng) != p:
            raise ValueError(f"PSO got {len(rng)} generators for {p} problems")
        self.rng = rng
        s = options.population
        everyone = np.arange(p)
        span = (self.upper - self.lower)[:, None, :]
        self.x = self.lower[:, None, :] + self._random(everyone, (s, d)) * span
        if seeds is not None:
            k = min(seeds.shape[1], s)
            self.x[:, :k] = np.clip(seeds[:, :k], self.lower[:, None], self.upper[:, None])
        self.vmax = options.velocity_clamp * span
        self.v = (self._random(everyone, (s, d)) * 2.0 - 1.0) * self.vmax
        self.pbest_x = self.x.copy()
        self.pbest_f = np.full((p, s), np.inf)
        self.gbest_x = self.x[:, 0].copy()
        self.gbest_f = np.full(p, np.inf)
        self.iteration = 0

    def _random(self, index: IntArray, shape: tuple[int, ...]) -> FloatArray:
        """Uniform [0, 1) draws of shape (len(index), *shape)."""
        if isinstance(self.rng, np.random.Generator):
            return self.rng.random((len(index), *shape))
        return np.stack([self.rng[i].random(shape) for i in index])

    def _random_pair(self, index: IntArray) -> FloatArray:
        """r1 and r2 of Eq. 27, (len(index), 2, S, D): the numbers two ``_random`` calls
        would draw, in one draw per generator."""
        shape = self.x.shape[1:]
        if isinstance(self.rng, np.random.Generator):
            return np.ascontiguousarray(self.rng.random((2, len(index), *shape)).swapaxes(0, 1))
        return np.stack([self.rng[i].random((2, *shape)) for i in index])

    def tell(self, fitness: FloatArray, index: IntArray) -> None:
        """Record fitness (P', S) of the current positions of problems ``index``."""
        kernels = self._kernels
        if kernels is not None:
            kernels.swarm_tell(self.x, np.ascontiguousarray(fitness, dtype=float), self.pbest_x,
                               self.pbest_f, self.gbest_x, self.gbest_f, index)
            return
        better = fitness < self.pbest_f[index]
        self.pbest_f[index] = np.where(better, fitness, self.pbest_f[index])
        self.pbest_x[index] = np.where(better[..., None], self.x[index], self.pbest_x[index])
        self.refresh_gbest(index)

    def refresh_gbest(self, index: IntArray) -> None:
        """Global bests from the personal bests (also after the caller rescored them)."""
        best = np.argmin(self.pbest_f[index], axis=1)
        self.gbest_f[index] = self.pbest_f[index, best]
        self.gbest_x[index] = self.pbest_x[index, best]

    def step(self, index: IntArray) -> None:
        """Move the particles of problems ``index`` by Eq. 27."""
        o = self.options
        r = self._random_pair(index)
        kernels = self._kernels
        if kernels is not None:
            kernels.swarm_step(self.x, self.v, self.pbest_x, self.gbest_x, self.vmax,
                               self.lower, self.upper, r, index, o.inertia(self.iteration),
                               o.c1, o.c2)
            self.iteration += 1
            return
        x, v = self.x[index], self.v[index]
        r1, r2 = r[:, 0], r[:, 1]
        v = (o.inertia(self.iteration) * v + o.c1 * r1 * (self.pbest_x[index] - x)
             + o.c2 * r2 * (self.gbest_x[index][:, None, :] - x))
        vmax = self.vmax[index]
        v = np.clip(v, -vmax, vmax)
        x = x + v
        lo, hi = self.lower[index][:, None, :], self.upper[index][:, None, :]
        hit = (x < lo) | (x > hi)
        self.x[index] = np.clip(x, lo, hi)
        self.v[index] = np.where(hit, 0.0, v)
        self.iteration += 1


def _compiled() -> ModuleType | None:
    """The compiled swarm loops when the compiled PH kernels serve (imported on first use)."""
    if backend() == "numpy" or not kernel_cache.compiled():
        return None
    from . import _swarm_kernels

    return _swarm_kernels


@dataclass
class PSOResult:
    """Per problem: the best position and fitness, the final personal bests (so a caller can
    re-check candidates exactly), iterations run and why each problem stopped."""

    best_x: FloatArray
    best_f: FloatArray
    pbest_x: FloatArray
    pbest_f: FloatArray
    iterations: NDArray[np.int64]
    status: list[str]
    runtime: float


def minimize(objective: Objective, lower: FloatArray, upper: FloatArray,
             rng: np.random.Generator | Sequence[np.random.Generator],
             options: PSOOptions | None = None, seeds: FloatArray | None = None) -> PSOResult:
    """Minimise P problems at once; status per problem: ``stalled``, ``iterations`` or
    ``time-limit``."""
    options = options or PSOOptions()
    t0 = time.perf_counter()
    swarm = Swarm(lower, upper, rng, options, seeds)
    p = swarm.lower.shape[0]
    active = np.arange(p)
    swarm.tell(objective(swarm.x[active], active), active)
    last_best = swarm.gbest_f.copy()
    since = np.zeros(p, dtype=np.int64)
    iterations = np.zeros(p, dtype=np.int64)
    status = ["iterations"] * p
    for _ in range(options.iterations):
        if options.budget.expired():
            for i in active:
                status[i] = "time-limit"
            break
        swarm.step(active)
        swarm.tell(objective(swarm.x[active], active), active)
        iterations[active] += 1
        g = swarm.gbest_f[active]
        scale = np.where(np.isfinite(last_best[active]), np.abs(last_best[active]), 1.0)
        improved = g < last_best[active] - options.stall_tolerance * np.maximum(scale, 1e-12)
        since[active] = np.where(improved, 0, since[active] + 1)
        last_best[active] = np.where(improved, g, last_best[active])
        done = since[active] >= options.stall_iterations
        for i in active[done]:
            status[i] = "stalled"
        active = active[~done]
        if active.size == 0:
            break
    return PSOResult(swarm.gbest_x.copy(), swarm.gbest_f.copy(), swarm.pbest_x.copy(),
                     swarm.pbest_f.copy(), iterations, status, time.perf_counter() - t0)
