"""The compiled scorer of per-UAV task sequences on the paper's model (lns at swarm scale).

A module of its own so that numba is imported only by a search that asks for it
(``Scorer(problem, compiled=True)``), never by a solve that scores in Python.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def compiled_sequences(flat: np.ndarray, offsets: np.ndarray, n_targets: int,
                        start: np.ndarray, leg: np.ndarray, speed: np.ndarray,
                        reward: np.ndarray, beta: float, w2: float, unit: float,
                        limit: np.ndarray) -> float:
    """:meth:`Scorer.sequences` on the paper's model, compiled: UAV i's sequence is
    ``flat[offsets[i]:offsets[i + 1]]``; NaN where that gives None."""
    n = offsets.shape[0] - 1
    count = np.zeros(n_targets, dtype=np.int64)
    for x in flat:
        count[x] += 1
    first = np.zeros(n_targets + 1, dtype=np.int64)
    for j in range(n_targets):
        first[j + 1] = first[j] + count[j]
    group = np.empty(flat.shape[0], dtype=np.int64)
    fill = first[:-1].copy()
    for i in range(n):  # members in UAV order, as the Python version lists them
        for r in range(offsets[i], offsets[i + 1]):
            j = flat[r]
            group[fill[j]] = i
            fill[j] += 1
    at = np.zeros(n_targets, dtype=np.int64)
    ready = np.empty(flat.shape[0], dtype=np.int64)
    top = 0
    for i in range(n):
        if offsets[i + 1] > offsets[i]:
            j = flat[offsets[i]]
            at[j] += 1
            if at[j] == count[j]:
                ready[top] = j
                top += 1
    avail = np.zeros(n)
    last = np.full(n, -1, dtype=np.int64)
    pos = np.zeros(n, dtype=np.int64)
    terms = np.zeros(n_targets)
    done, served = 0, 0
    for j in range(n_targets):
        served += count[j] > 0
    while top > 0:
        top -= 1
        j = ready[top]
        t = -np.inf
        total_speed = 0.0
        for r in range(first[j], first[j + 1]):
            i = group[r]
            arrive = avail[i] + (start[i, j] if last[i] < 0 else leg[i, last[i], j])
            t = max(t, arrive)
        for r in range(first[j], first[j + 1]):
            total_speed += speed[group[r]]
        done += 1
        terms[j] = reward[j] * math.exp(-beta * t) - w2 * total_speed * t / unit
        for r in range(first[j], first[j + 1]):
            i = group[r]
            avail[i], last[i] = t, j
            pos[i] += 1
            if offsets[i] + pos[i] < offsets[i + 1]:
                nxt = flat[offsets[i] + pos[i]]
                at[nxt] += 1
                if at[nxt] == count[nxt]:
                    ready[top] = nxt
                    top += 1
    if done < served:
        return np.nan
    for i in range(n):
        if speed[i] * avail[i] > limit[i]:
            return np.nan
    value = 0.0
    for j in range(n_targets):
        value += terms[j]
    return value
