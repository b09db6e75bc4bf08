"""The compiled exact curvature maximum (``_kernels._max_curvature``) replayed on numpy arrays.

Every curve goes through exactly the floating-point operations of the scalar kernel, in the
same order, so the results are the same to the last bit (signed zeros, inf and NaN included).
Curves are sorted by the degree of the extremum polynomial Q and go up the derivative cascade
together (at polynomial degree d, every curve whose Q has degree >= d), interval by interval,
each curve keeping its own root counts; a level's root brackets share one safeguarded Newton
run that takes each curve's answer at the step where the scalar loop returns. Complex
products use :mod:`._twin_ops`, which spells out numba's formulas (numpy's differ in the last
bit). Runs under ``np.errstate(all="ignore")``: the kernels use numba's numpy error model, so
inf and NaN propagate without warnings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._polynomials import NEWTON_STEPS, bracketed_root, horner
from ._rules import DEGREE_TOL
from ._twin_ops import hypot_abs, kappa, numer_of, pmax, power, sigma_of

__all__ = ["max_abs_curvature", "max_curvature"]

Floats = NDArray[np.float64]

# Up to this many curves the cascade runs row by row on Python floats, where the array
# version's per-step overhead outweighs its batch (a single curve: 0.3 ms against 3 ms).
_ROW_BY_ROW = 8


def _root(c: list[Floats], deg: int, lo: Floats, hi: Floats, flo: Floats) -> Floats:
    """``bracketed_root`` per row, on arrays: Newton with bisection fallback. A row's answer
    is taken at the step where the scalar loop returns; finished rows are dropped once they
    are half the arrays."""
    out = np.empty(lo.shape[0])
    rows = np.arange(lo.shape[0])
    alive = np.ones(lo.shape[0], dtype=bool)
    lo_neg = flo < 0.0
    t = 0.5 * (lo + hi)
    for _ in range(NEWTON_STEPS):
        f = c[deg]
        d = np.zeros(t.shape[0])
        for k in range(deg - 1, -1, -1):
            d = d * t + f
            f = f * t + c[k]
        exact = alive & (f == 0.0)
        same = (f < 0.0) == lo_neg
        lo = np.where(same, t, lo)
        hi = np.where(same, hi, t)
        step = np.where(d != 0.0, t - f / d, np.nan)
        step = np.where((lo < step) & (step < hi), step, 0.5 * (lo + hi))
        close = alive & ~exact & ((np.abs(step - t) <= 1e-16) | (hi - lo <= 1e-16))
        out[rows[exact]] = t[exact]
        out[rows[close]] = step[close]
        alive &= ~(exact | close)
        t = step
        left = np.count_nonzero(alive)
        if left == 0:
            return out
        if 2 * left <= alive.size:
            rows, lo, hi, lo_neg, t = rows[alive], lo[alive], hi[alive], lo_neg[alive], t[alive]
            c = [ck[alive] for ck in c]
            alive = np.ones(left, dtype=bool)
    out[rows[alive]] = t[alive]
    return out


def _append(roots: Floats, count: NDArray[np.int64], add: NDArray[np.bool_], value: Floats) -> None:
    """roots[i, count[i]] = value[i] and count[i] += 1 where add[i]."""
    idx = np.flatnonzero(add)
    roots[idx, count[idx]] = value[idx]
    count[idx] += 1


def _level_roots(c: list[Floats], d: int, crit: Floats,
                 n_crit: NDArray[np.int64]) -> tuple[Floats, NDArray[np.int64]]:
    """One level of the cascade: the roots in [0, 1] of the degree-d polynomials c, each
    monotone between its row's first n_crit sorted crit points, in the kernel's order. The
    brackets do not depend on the roots, so all of them go to one Newton run."""
    m = n_crit.shape[0]
    roots = np.full((m, crit.shape[1] + 2), np.nan)
    n_roots = np.zeros(m, dtype=np.int64)
    a = np.zeros(m)
    fa = horner(c, d, a)
    _append(roots, n_roots, fa == 0.0, a)
    brackets = []
    for i in range(crit.shape[1] + 1):
        live = i <= n_crit
        b = np.where(i < n_crit, crit[:, i], 1.0) if i < crit.shape[1] else np.ones(m)
        fb = horner(c, d, b)
        zero = live & (fb == 0.0)
        cross = np.flatnonzero(live & ~zero & (fa != 0.0) & ((fa < 0.0) != (fb < 0.0)))
        brackets.append((cross, n_roots[cross], a[cross], b[cross], fa[cross]))
        n_roots[cross] += 1  # the slot of the root found below
        _append(roots, n_roots, zero, b)
        a = np.where(live, b, a)
        fa = np.where(live, fb, fa)
    idx, slot, lo, hi, flo = (np.concatenate(x) for x in zip(*brackets, strict=True))
    if idx.size:
        roots[idx, slot] = _root([ck[idx] for ck in c], d, lo, hi, flo)
    return roots[:, : n_roots.max(initial=0)], n_roots


def _unit_roots(q: list[Floats], deg: NDArray[np.int64]) -> tuple[Floats, NDArray[np.int64]]:
    """_kernels._unit_roots for rows sorted by degree, highest first, all >= 1: the candidates
    (m, width), row i's first n[i] in the kernel's order (roots of Q', then of Q), and n.

    All rows go up the cascade together: at polynomial degree d the rows of degree >= d (a
    prefix) work on their derivative of order deg - d."""
    m = deg.shape[0]
    top = int(deg[0]) if m else 0
    # Rows [start[d], start[d - 1]) have degree d.
    start = [int(np.count_nonzero(deg > d)) for d in range(top + 2)]
    chains: dict[int, list[list[Floats]]] = {}
    for g in range(1, top + 1):
        rows = slice(start[g], start[g - 1])
        chain = [[qk[rows] for qk in q[: g + 1]]]
        for lev in range(1, g):
            chain.append([chain[lev - 1][k + 1] * float(k + 1) for k in range(g - lev + 1)])
        chains[g] = chain
    crit = np.empty((m, 0))
    n_crit = np.zeros(m, dtype=np.int64)
    found = {0: (np.empty((m, 0)), np.zeros(m, dtype=np.int64)),
             1: (np.empty((m, 0)), np.zeros(m, dtype=np.int64))}
    for d in range(1, top + 1):
        c = [np.concatenate([chains[g][g - d][k] for g in range(top, d - 1, -1)])
             for k in range(d + 1)]
        size = start[d - 1]
        crit, n_crit = _level_roots(c, d, crit[:size], n_crit[:size])
        for lev in (0, 1):
            rows = slice(start[d + lev], start[d + lev - 1])
            old, count = found[lev]
            width = max(old.shape[1], crit.shape[1])
            new = np.full((m, width), np.nan)
            new[:, : old.shape[1]] = old
            new[rows, : crit.shape[1]] = crit[rows]
            count[rows] = n_crit[rows]
            found[lev] = (new, count)
    (first, n), (then, n_then) = found[1], found[0]
    cand = np.concatenate([first, np.full_like(then, np.nan)], axis=1)
    n = n.copy()
    for j in range(then.shape[1]):
        _append(cand, n, j < n_then, then[:, j])
    return cand, n


def _unit_roots_of_one(q: list[float], deg: int) -> list[float]:
    """_kernels._unit_roots for one polynomial (degree >= 1) on Python floats: the roots in
    [0, 1] of Q' and then of Q, in the kernel's order. Faster than the array cascade for a
    few curves (the planner's single ones)."""
    chain = [q[: deg + 1]]
    for lev in range(1, deg):
        chain.append([chain[lev - 1][k + 1] * float(k + 1) for k in range(deg - lev + 1)])
    crit: list[float] = []
    out: list[float] = []
    for lev in range(deg - 1, -1, -1):
        d = deg - lev
        c = chain[lev]
        roots = []
        a = 0.0
        fa = horner(c, d, a)
        if fa == 0.0:
            roots.append(a)
        for i in range(len(crit) + 1):
            b = crit[i] if i < len(crit) else 1.0
            fb = horner(c, d, b)
            if fb == 0.0:
                roots.append(b)
            elif fa != 0.0 and (fa < 0.0) != (fb < 0.0):
                roots.append(bracketed_root(c, d, a, b, fa))
            a, fa = b, fb
        crit = roots
        if lev <= 1:
            out.extend(roots)
    return out


def _unit_roots_by_row(q: list[Floats], deg: NDArray[np.int64]) -> tuple[Floats,
                                                                         NDArray[np.int64]]:
    """``_unit_roots``'s answer (candidates, counts), one row at a time."""
    found = [_unit_roots_of_one([float(qk[i]) for qk in q], int(deg[i]))
             for i in range(deg.shape[0])]
    n = np.array([len(f) for f in found], dtype=np.int64)
    cand = np.full((deg.shape[0], int(n.max(initial=0))), np.nan)
    for i, f in enumerate(found):
        cand[i, : len(f)] = f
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


def _scaled_q(
    w0: NDArray[np.complex128], w1: NDArray[np.complex128], w2: NDArray[np.complex128]
) -> tuple[tuple[Any, ...], list[Floats], NDArray[np.int64]]:
    """The power form of w, Q divided by max |w_k|^4 (the kernel's q buffer) and its degree
    after the 1e-12 cut."""
    a = power(w0, w1, w2)
    q = _extremum_poly(sigma_of(*a), numer_of(*a))
    size = pmax(pmax(hypot_abs(w0), hypot_abs(w1)), hypot_abs(w2))
    square = size * size
    ref = square * square  # numba's x ** 4: squared twice
    ref = np.where(ref > 0.0, ref, 1.0)
    deg = np.zeros(w0.shape[0], dtype=np.int64)
    for k in range(6):
        q[k] = q[k] / ref
        deg[np.abs(q[k]) > DEGREE_TOL] = k
    return a, q, deg


def max_curvature(w0: NDArray[np.complex128], w1: NDArray[np.complex128],
                  w2: NDArray[np.complex128]) -> tuple[Floats, Floats]:
    """Per curve (w0[i], w1[i], w2[i]) the exact max |kappa| over [0, 1] and its parameter, as
    ``_kernels._max_curvature`` returns them."""
    w0, w1, w2 = (np.asarray(w, dtype=np.complex128).reshape(-1) for w in (w0, w1, w2))
    with np.errstate(all="ignore"):
        (a0, a1, a2), q, deg = _scaled_q(w0, w1, w2)
        best = kappa(a0, a1, a2, 0.0)
        best_t = np.zeros(w0.shape[0])
        k1 = kappa(a0, a1, a2, 1.0)
        up = k1 > best
        best[up] = k1[up]
        best_t[up] = 1.0
        rows = np.flatnonzero(deg >= 1)
        rows = rows[np.argsort(-deg[rows], kind="stable")]
        cascade = _unit_roots_by_row if rows.size <= _ROW_BY_ROW else _unit_roots
        cand, n = cascade([qk[rows] for qk in q], deg[rows])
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
