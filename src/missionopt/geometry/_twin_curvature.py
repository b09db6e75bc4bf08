"""The compiled exact curvature maximum (``_kernels._max_curvature``) replayed on numpy arrays.

Every curve goes through exactly the floating-point operations of the scalar kernel, in the
same order, so the results are the same to the last bit (signed zeros, inf and NaN included).
Curves are grouped by the degree of the extremum polynomial Q; within a group the derivative
cascade runs level by level and interval by interval on all curves at once, each curve keeping
its own root counts, and the safeguarded Newton loop drops curves as they converge. Complex
products use :mod:`._twin_ops`, which spells out numba's formulas (numpy's differ in the last
bit). Runs under ``np.errstate(all="ignore")``: the kernels use numba's numpy error model, so
inf and NaN propagate without warnings.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ._twin_ops import hypot_abs, kappa, numer_of, pmax, power, sigma_of

__all__ = ["max_abs_curvature", "max_curvature"]

Floats = NDArray[np.float64]

_DEGREE_TOL = 1e-12  # _kernels._DEGREE_TOL
_NEWTON_STEPS = 200


def _horner(c: list[Floats], deg: int, t: Floats) -> Floats:
    """_kernels._horner_deg: c[deg], then out * t + c[k] down to k = 0."""
    out = c[deg]
    for k in range(deg - 1, -1, -1):
        out = out * t + c[k]
    return out


def _root(c: list[Floats], deg: int, lo: Floats, hi: Floats, flo: Floats) -> Floats:
    """_kernels._root per row: Newton with bisection fallback; rows leave when they would return."""
    out = np.empty(lo.shape[0])
    rows = np.arange(lo.shape[0])
    lo_neg = flo < 0.0
    t = 0.5 * (lo + hi)
    for _ in range(_NEWTON_STEPS):
        f = c[deg]
        d = np.zeros(t.shape[0])
        for k in range(deg - 1, -1, -1):
            d = d * t + f
            f = f * t + c[k]
        exact = f == 0.0
        same = (f < 0.0) == lo_neg
        lo = np.where(same, t, lo)
        hi = np.where(same, hi, t)
        step = np.where(d != 0.0, t - f / d, np.nan)
        step = np.where((lo < step) & (step < hi), step, 0.5 * (lo + hi))
        close = ~exact & ((np.abs(step - t) <= 1e-16) | (hi - lo <= 1e-16))
        out[rows[exact]] = t[exact]
        out[rows[close]] = step[close]
        keep = ~(exact | close)
        if not keep.all():
            rows, lo, hi, lo_neg, step = rows[keep], lo[keep], hi[keep], lo_neg[keep], step[keep]
            c = [ck[keep] for ck in c]
        t = step
        if rows.size == 0:
            return out
    out[rows] = t
    return out


def _append(roots: Floats, count: NDArray[np.int64], add: NDArray[np.bool_], value: Floats) -> None:
    """roots[i, count[i]] = value[i] and count[i] += 1 where add[i]."""
    idx = np.flatnonzero(add)
    roots[idx, count[idx]] = value[idx]
    count[idx] += 1


def _unit_roots(q: list[Floats], deg: int) -> tuple[Floats, NDArray[np.int64]]:
    """_kernels._unit_roots for rows of one degree deg >= 1: the candidates (m, width), row i's
    first n[i] in the kernel's order (roots of Q', then of Q), and n."""
    m = q[0].shape[0]
    chain = [q[: deg + 1]]
    for lev in range(1, deg):
        chain.append([chain[lev - 1][k + 1] * float(k + 1) for k in range(deg - lev + 1)])
    crit = np.empty((m, 0))
    n_crit = np.zeros(m, dtype=np.int64)
    found = []
    for lev in range(deg - 1, -1, -1):
        d = deg - lev
        c = chain[lev]
        roots = np.full((m, crit.shape[1] + 2), np.nan)
        n_roots = np.zeros(m, dtype=np.int64)
        a = np.zeros(m)
        fa = _horner(c, d, a)
        _append(roots, n_roots, fa == 0.0, a)
        for i in range(crit.shape[1] + 1):
            live = i <= n_crit
            b = np.where(i < n_crit, crit[:, i], 1.0) if i < crit.shape[1] else np.ones(m)
            fb = _horner(c, d, b)
            zero = live & (fb == 0.0)
            cross = live & ~zero & (fa != 0.0) & ((fa < 0.0) != (fb < 0.0))
            value = b.copy()
            if cross.any():
                idx = np.flatnonzero(cross)
                value[idx] = _root([ck[idx] for ck in c], d, a[idx], b[idx], fa[idx])
            _append(roots, n_roots, zero | cross, value)
            a = np.where(live, b, a)
            fa = np.where(live, fb, fa)
        crit, n_crit = roots, n_roots
        if lev <= 1:
            found.append((roots, n_roots))
    cand = np.full((m, sum(r.shape[1] for r, _ in found)), np.nan)
    n = np.zeros(m, dtype=np.int64)
    for roots, count in found:
        for j in range(roots.shape[1]):
            _append(cand, n, j < count, roots[:, j])
    return cand, n


def _extremum_poly(sig: tuple[Floats, ...], num: tuple[Floats, ...]) -> list[Floats]:
    """Q = N' sigma - 2 N sigma' with the kernel's accumulation order (6 coefficients)."""
    q = [np.zeros(sig[0].shape[0]) for _ in range(6)]
    dn0, dn1 = num[1], 2.0 * num[2]
    for k in range(5):
        q[k] = q[k] + dn0 * sig[k]
        q[k + 1] = q[k + 1] + dn1 * sig[k]
    ds = (sig[1], 2.0 * sig[2], 3.0 * sig[3], 4.0 * sig[4])
    for i in range(3):
        for k in range(4):
            q[i + k] = q[i + k] - 2.0 * num[i] * ds[k]
    return q


def _scaled_q(w0: NDArray[np.complex128], w1: NDArray[np.complex128],
              w2: NDArray[np.complex128]) -> tuple[list[Floats], NDArray[np.int64]]:
    """Q divided by max |w_k|^4 (the kernel's q buffer) and its degree after the 1e-12 cut."""
    a0, a1, a2 = power(w0, w1, w2)
    q = _extremum_poly(sigma_of(a0, a1, a2), numer_of(a0, a1, a2))
    size = pmax(pmax(hypot_abs(w0), hypot_abs(w1)), hypot_abs(w2))
    square = size * size
    ref = square * square  # numba's x ** 4: squared twice
    ref = np.where(ref > 0.0, ref, 1.0)
    deg = np.zeros(w0.shape[0], dtype=np.int64)
    for k in range(6):
        q[k] = q[k] / ref
        deg[np.abs(q[k]) > _DEGREE_TOL] = k
    return q, deg


def max_curvature(w0: NDArray[np.complex128], w1: NDArray[np.complex128],
                  w2: NDArray[np.complex128]) -> tuple[Floats, Floats]:
    """Per curve (w0[i], w1[i], w2[i]) the exact max |kappa| over [0, 1] and its parameter, as
    ``_kernels._max_curvature`` returns them."""
    w0, w1, w2 = (np.asarray(w, dtype=np.complex128).reshape(-1) for w in (w0, w1, w2))
    with np.errstate(all="ignore"):
        q, deg = _scaled_q(w0, w1, w2)
        a0, a1, a2 = power(w0, w1, w2)
        best = kappa(a0, a1, a2, 0.0)
        best_t = np.zeros(w0.shape[0])
        k1 = kappa(a0, a1, a2, 1.0)
        up = k1 > best
        best[up] = k1[up]
        best_t[up] = 1.0
        for d in range(1, 6):
            rows = np.flatnonzero(deg == d)
            if rows.size == 0:
                continue
            cand, n = _unit_roots([qk[rows] for qk in q], d)
            b0, b1, b2 = a0[rows], a1[rows], a2[rows]
            b, bt = best[rows], best_t[rows]
            for j in range(cand.shape[1]):
                k = kappa(b0, b1, b2, cand[:, j])
                up = (j < n) & (k > b)
                b = np.where(up, k, b)
                bt = np.where(up, cand[:, j], bt)
            best[rows], best_t[rows] = b, bt
    return best, best_t


def max_abs_curvature(w: NDArray[np.complex128]) -> tuple[Floats, Floats]:
    """``_kernels.max_abs_curvature``: exact max |kappa| (B,) and its parameter (B,) of w (B, 3)."""
    w = np.asarray(w, dtype=np.complex128)
    return max_curvature(w[:, 0], w[:, 1], w[:, 2])
