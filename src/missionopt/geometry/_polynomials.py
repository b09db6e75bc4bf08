"""Horner's rule and a bracketed polynomial root, one plain-Python source for kernels and twin.

The compiled kernels compile these functions; their numpy twin runs them as they are, so both
take the same steps.
"""

from __future__ import annotations

import math
from typing import Any

# Newton or bisection steps of a bracketed root at most.
NEWTON_STEPS = 200


def horner(c: Any, deg: int, t: Any) -> Any:
    """The polynomial c (ascending, degree deg) at t: c[deg], then out * t + c[k] down to k = 0
    (floats or arrays alike)."""
    out = c[deg]
    for k in range(deg - 1, -1, -1):
        out = out * t + c[k]
    return out


def bracketed_root(c: Any, deg: int, lo: float, hi: float, flo: float) -> float:
    """The root of the polynomial c (ascending, degree deg) in [lo, hi], where it changes sign
    once (flo = c(lo)): Newton steps, bisection whenever a step leaves the bracket."""
    t = 0.5 * (lo + hi)
    for _ in range(NEWTON_STEPS):
        f = c[deg]
        d = 0.0
        for k in range(deg - 1, -1, -1):
            d = d * t + f
            f = f * t + c[k]
        if f == 0.0:
            return t
        if (f < 0.0) == (flo < 0.0):
            lo = t
        else:
            hi = t
        step = t - f / d if d != 0.0 else math.nan
        if not (lo < step < hi):
            step = 0.5 * (lo + hi)
        if abs(step - t) <= 1e-16 or hi - lo <= 1e-16:
            return step
        t = step
    return t
