"""Floyd-Warshall on one UAV's leg table, compiled and in place: its shortest target chains."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def floyd_warshall(d: np.ndarray) -> None:
    """Shorten ``d`` (M, M, zero diagonal) in place to the shortest chain lengths, with the
    numbers numpy's ``d = minimum(d, d[:, k:k + 1] + d[k:k + 1, :])`` for k = 0, 1, ... gives:
    row and column k do not change in step k (d[k, k] = 0), so updating in place is the same,
    and ``minimum`` keeps x only where x < v or x is NaN (a tie takes v)."""
    m = d.shape[0]
    for k in range(m):
        for a in range(m):
            via = d[a, k]
            for c in range(m):
                v = via + d[k, c]
                x = d[a, c]
                if not (x < v or x != x):
                    d[a, c] = v
