"""Compiled (numba) twins of the swarm bookkeeping in :mod:`missionopt.paths.pso`.

A batched PSO of a few legs spends more time in the dozen small numpy operations per
iteration (Eq. 27's update, clipping, personal and global bests) than in its fitness kernel.
These loops do the same per element in numpy's order of operations (numpy's clip is
``min(max(x, lo), hi)`` with its comparisons), so positions, velocities and bests are
bit-identical to the numpy code. Imported on first use with the compiled PH backend
(``geometry.ph.backend()``); cached on disk like the PH kernels.
"""

from __future__ import annotations

import math

from numba import njit

_JIT = {"cache": True, "error_model": "numpy", "nogil": True}


@njit(**_JIT)
def _clip(value: float, lo: float, hi: float) -> float:
    """numpy's clip of one float: MAX(value, lo), then MIN(.., hi)."""
    value = value if value > lo else lo
    return value if value < hi else hi


@njit(**_JIT)
def swarm_step(x, v, pbest_x, gbest_x, vmax, lower, upper, r, index, inertia, c1, c2):
    """Eq. 27 in place for problems ``index``: ``r`` (len(index), 2, S, D) holds r1 and r2;
    ``vmax`` (P, 1, D). A position clipped to its bounds loses that velocity component."""
    n_s, n_d = x.shape[1], x.shape[2]
    for k in range(index.shape[0]):
        p = index[k]
        for s in range(n_s):
            for d in range(n_d):
                xi = x[p, s, d]
                vi = (inertia * v[p, s, d] + c1 * r[k, 0, s, d] * (pbest_x[p, s, d] - xi)
                      + c2 * r[k, 1, s, d] * (gbest_x[p, d] - xi))
                top = vmax[p, 0, d]
                vi = _clip(vi, -top, top)
                xi = xi + vi
                lo, hi = lower[p, d], upper[p, d]
                if xi < lo or xi > hi:
                    vi = 0.0
                x[p, s, d] = _clip(xi, lo, hi)
                v[p, s, d] = vi


@njit(**_JIT)
def swarm_tell(x, fitness, pbest_x, pbest_f, gbest_x, gbest_f, index):
    """Personal bests from ``fitness`` (len(index), S) of problems ``index``, then each
    problem's global best: the first of equal minima (np.argmin)."""
    n_s, n_d = x.shape[1], x.shape[2]
    for k in range(index.shape[0]):
        p = index[k]
        for s in range(n_s):
            if fitness[k, s] < pbest_f[p, s]:
                pbest_f[p, s] = fitness[k, s]
                for d in range(n_d):
                    pbest_x[p, s, d] = x[p, s, d]
        best = 0
        for s in range(n_s):
            if math.isnan(pbest_f[p, s]):  # np.argmin returns the first NaN
                best = s
                break
            if pbest_f[p, s] < pbest_f[p, best]:
                best = s
        gbest_f[p] = pbest_f[p, best]
        for d in range(n_d):
            gbest_x[p, d] = pbest_x[p, best, d]
