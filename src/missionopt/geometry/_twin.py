"""A numpy twin of the compiled PH kernels that gives the same bits, for runs on a cold cache.

Every function has the signature and result of its namesake in :mod:`._kernels`, computed with
whole-array operations over curves (or particles) in the compiled code's order of operations:
complex products and quotients through :mod:`._twin_ops`, Python's ``min``/``max`` semantics,
sums accumulated term by term. So a run gives the same numbers whichever of the two computes
them, and one that starts before numba has compiled the kernels need not wait for it
(tests/test_twin.py compares the two bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import wraps
from typing import Any, TypeVar

import numpy as np

from . import _rules as R
from ._polynomials import horner
from ._twin_curvature import max_abs_curvature as _max_abs_curvature
from ._twin_curvature import max_curvature as _max_curvature
from ._twin_ops import (
    abs2,
    cabs,
    cx,
    div,
    divr,
    hypot_abs,
    mul,
    numer_of,
    pmax,
    pmin,
    power,
    rmul,
    rsub,
    sigma_of,
    subr,
)

Array = Any
F = TypeVar("F", bound=Callable[..., Any])

# What a float-to-int conversion of NaN or infinity gives in compiled code (x86-64).
_INT64_MIN = -9223372036854775808.0


def _quiet(fn: F) -> F:
    """Compiled code (error_model="numpy") warns about nothing: neither does its twin."""

    @wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        with np.errstate(all="ignore"):
            return fn(*args, **kwargs)

    return run  # type: ignore[return-value]


# ----------------------------------------------------------------------------------------------
# Hermite interpolation
# ----------------------------------------------------------------------------------------------


def _wrap(a: Array) -> Array:
    """``_kernels._wrap``: pi - mod(pi - a, 2 pi) with np.mod's sign rule."""
    b = 2.0 * np.pi
    m = np.fmod(np.pi - a, b)
    m = np.where(m != 0.0, np.where(m < 0.0, m + b, m), 0.0)
    return np.pi - m


def _csqrt(z: Array) -> Array:
    """``_kernels._csqrt`` (glibc's csqrt for finite arguments)."""
    re, im = z.real, z.imag
    on_real = im == 0.0
    on_imag = ~on_real & (re == 0.0)
    d = np.hypot(re, im)
    right = re > 0.0
    r_right = np.sqrt(0.5 * (d + re))
    s_right = 0.5 * (im / r_right)
    s_left = np.sqrt(0.5 * (d - re))
    r_left = np.abs(0.5 * (im / s_left))
    r_axis = np.sqrt(0.5 * np.abs(im))
    out_re = np.where(on_real, np.where(re < 0.0, 0.0, np.abs(np.sqrt(re))),
                      np.where(on_imag, r_axis, np.where(right, r_right, r_left)))
    out_im = np.where(on_real, np.where(re < 0.0, np.copysign(np.sqrt(-re), im),
                                        np.copysign(0.0, im)),
                      np.where(on_imag, np.copysign(r_axis, im),
                               np.copysign(np.where(right, s_right, s_left), im)))
    return cx(out_re, out_im)


def _branch_set(z0: Array, z1: Array, th0: Array, th1: Array, m0: Array,
                m1: Array) -> tuple[Array, ...]:
    """``_kernels._branch_set``: (w0, w2, w1 of branches 0-3) in the world frame."""
    chord = z1 - z0
    dist = cabs(chord)
    degenerate = dist <= 1e-12 * pmax(1.0, cabs(z0))
    scale = np.where(degenerate, 0.5 * (m0 + m1), dist)
    phi = np.where(degenerate, 0.0, np.arctan2(chord.imag, chord.real))
    delta = np.where(degenerate, 0.0, 1.0)
    a0 = 0.5 * _wrap(th0 - phi)
    a1 = 0.5 * _wrap(th1 - phi)
    w0 = rmul(np.sqrt(m0 / scale), cx(np.cos(a0), np.sin(a0)))
    w2p = rmul(np.sqrt(m1 / scale), cx(np.cos(a1), np.sin(a1)))
    f = rmul(np.sqrt(scale), cx(np.cos(0.5 * phi), np.sin(0.5 * phi)))

    def root_of(w2: Array) -> Array:
        return _csqrt(rsub(120.0 * delta, rmul(15.0, mul(w0, w0) + mul(w2, w2)))
                      + mul(rmul(10.0, w0), w2))

    root = root_of(w2p)
    base = rmul(-3.0, w0 + w2p)
    w2m = -w2p
    root_m = root_of(w2m)
    base_m = rmul(-3.0, w0 + w2m)
    return (mul(w0, f), mul(w2p, f), mul(rmul(0.25, base + root), f),
            mul(rmul(0.25, base - root), f), mul(rmul(0.25, base_m + root_m), f),
            mul(rmul(0.25, base_m - root_m), f))


def _quick_energy(w0: Array, w1: Array, w2: Array) -> Array:
    """``_kernels._quick_energy``: 16-node bending energy, summed in numpy's pairwise order
    (the pairs of nodes j and j + 8 first)."""
    a0, a1, a2 = power(w0, w1, w2)
    s0, s1, s2, s3, s4 = (c[:, None] for c in sigma_of(a0, a1, a2))
    n0, n1, n2 = (c[:, None] for c in numer_of(a0, a1, a2))
    t = R.GL16_T
    s = (((s4 * t + s3) * t + s2) * t + s1) * t + s0
    n = (n2 * t + n1) * t + n0
    term = n * n / (s * s * s) * R.GL16_W
    p = term[:, :8] + term[:, 8:]
    q = p[:, 0::2] + p[:, 1::2]
    total = (q[:, 0] + q[:, 1]) + (q[:, 2] + q[:, 3])
    return np.where(np.isfinite(total), total, np.inf)


def _least_energy_branch(z0: Array, z1: Array, th0: Array, th1: Array, m0: Array,
                         m1: Array) -> tuple[Array, ...]:
    """``_kernels._least_energy_branch``: (w0, w1, w2, 16-node energy, branch)."""
    w0, w2, b0, _, b2, _ = _branch_set(z0, z1, th0, th1, m0, m1)
    b1 = rmul(-1.5, w0 + w2) - b0
    b3 = rmul(-1.5, w0 + -w2) - b2
    best_w1, best_w2 = b0, w2
    best = np.zeros(np.shape(b0), dtype=np.int64)
    best_e = _quick_energy(w0, b0, w2)
    for k, w1, end in ((1, b1, w2), (2, b2, -w2), (3, b3, -w2)):
        e = _quick_energy(w0, w1, end)
        better = e < best_e
        best_w1 = np.where(better, w1, best_w1)
        best_w2 = np.where(better, end, best_w2)
        best_e = np.where(better, e, best_e)
        best = np.where(better, k, best)
    return w0, best_w1, best_w2, best_e, best


def _floats(*arrays: Array) -> list[Array]:
    return [np.asarray(a, dtype=float) for a in arrays]


@_quiet
def hermite_branches(z0: Array, z1: Array, th0: Array, th1: Array, m0: Array,
                     m1: Array) -> Array:
    """All four Hermite solutions (B, 4, 3)."""
    z0, z1 = np.asarray(z0, dtype=np.complex128), np.asarray(z1, dtype=np.complex128)
    th0, th1, m0, m1 = _floats(th0, th1, m0, m1)
    w0, w2, *w1 = _branch_set(z0, z1, th0, th1, m0, m1)
    out = np.empty((z0.shape[0], 4, 3), dtype=np.complex128)
    for k in range(4):
        out[:, k, 0] = w0
        out[:, k, 1] = w1[k]
        out[:, k, 2] = w2 if k < 2 else -w2
    return out


# ----------------------------------------------------------------------------------------------
# Energy and length
# ----------------------------------------------------------------------------------------------


def _w_zero(num: Array, den: Array) -> Array:
    """``_kernels._w_zero``: num / den, or 1e6 where that is not finite or den is 0."""
    z = div(num, den)
    keep = ((den.real != 0.0) | (den.imag != 0.0)) & np.isfinite(z.real) & np.isfinite(z.imag)
    return np.where(keep, z, 1e6 + 0j)


def _graded_energy(w0: Array, w1: Array, w2: Array) -> Array:
    """``_kernels._graded_energy``: N^2 / sigma^3 integrated on the graded partition."""
    a0, a1, a2 = power(w0, w1, w2)
    disc = _csqrt(mul(a1, a1) - mul(rmul(4.0, a0), a2))
    disc = np.where((a1.real * disc.real + a1.imag * disc.imag) < 0.0, -disc, disc)
    q = rmul(-0.5, a1 + disc)
    za, zb = _w_zero(q, a2), _w_zero(a0, q)
    ca = pmin(pmax(za.real, 0.0), 1.0)
    cb = pmin(pmax(zb.real, 0.0), 1.0)
    da = hypot_abs(subr(za, ca))
    db = hypot_abs(subr(zb, cb))
    ceil = np.ceil(np.log2(0.125 / pmax(pmin(da, db), 1e-300)))
    need = np.where(np.isfinite(ceil), ceil, _INT64_MIN) + 2.0
    levels = pmin(pmax(need, 0.0), float(R.MAX_LEVELS)).astype(np.int64)
    sig = sigma_of(a0, a1, a2)
    num = numer_of(a0, a1, a2)
    total = np.empty(np.shape(ca))
    for level in np.unique(levels):
        rows = np.flatnonzero(levels == level)
        edges = [np.broadcast_to(e, rows.shape) for e in R.UNIFORM_EDGES]
        for centre, d in ((ca[rows], da[rows]), (cb[rows], db[rows])):
            inner, outer = [], []
            for j in range(level):
                off = d * 2.0 ** (j - 1)
                inner.append(pmin(pmax(centre - off, 0.0), 1.0))
                outer.append(pmin(pmax(centre + off, 0.0), 1.0))
            edges += [centre, *inner, *outer]
        part = np.sort(np.stack(edges, axis=1), axis=1)
        half = 0.5 * (part[:, 1:] - part[:, :-1])
        mid = 0.5 * (part[:, 1:] + part[:, :-1])
        s_rows = tuple(c[rows][:, None] for c in sig)
        n_rows = tuple(c[rows][:, None] for c in num)
        terms = np.empty((rows.size, 1 + 8 * half.shape[1]))
        terms[:, 0] = 0.0
        for j in range(8):
            t = mid + half * R.GL8_X[j]
            s = horner(s_rows, 4, t)
            v = horner(n_rows, 2, t)
            terms[:, 1 + j::8] = v * v / (s * s * s) * (half * R.GL8_W[j])
        # Term by term, as the compiled loop adds them (a cumulative sum is sequential).
        total[rows] = np.cumsum(terms, axis=1)[:, -1]
    return np.where(np.isfinite(total), total, np.inf)


def _length(w0: Array, w1: Array, w2: Array) -> Array:
    """``_kernels._length``: the mean of sigma's Bernstein coefficients."""
    m0, m1, m2 = cabs(w0), cabs(w1), cabs(w2)
    a1 = mul(w0, np.conj(w1)).real
    return (m0 * m0 + a1 + (2.0 * (m1 * m1) + mul(w0, np.conj(w2)).real) / 3.0
            + mul(w1, np.conj(w2)).real + m2 * m2) / 5.0


@_quiet
def hermite_least_energy(z0: Array, z1: Array, th0: Array, th1: Array, m0: Array, m1: Array,
                         graded: bool) -> tuple[Array, Array, Array]:
    """Per curve the branch of least bending energy: w (B, 3), branch (B,), energy (B,)."""
    z0, z1 = np.asarray(z0, dtype=np.complex128), np.asarray(z1, dtype=np.complex128)
    th0, th1, m0, m1 = _floats(th0, th1, m0, m1)
    w = np.empty((z0.shape[0], 3), dtype=np.complex128)
    if not graded:
        w[:, 0], w[:, 1], w[:, 2], energy, branch = _least_energy_branch(z0, z1, th0, th1, m0,
                                                                        m1)
        return w, branch, energy
    allw = hermite_branches(z0, z1, th0, th1, m0, m1)
    best = np.zeros(z0.shape[0], dtype=np.int64)
    best_e = _graded_energy(allw[:, 0, 0], allw[:, 0, 1], allw[:, 0, 2])
    for b in range(1, 4):
        e = _graded_energy(allw[:, b, 0], allw[:, b, 1], allw[:, b, 2])
        better = e < best_e
        best = np.where(better, b, best)
        best_e = np.where(better, e, best_e)
    w[:] = allw[np.arange(z0.shape[0]), best]
    return w, best, best_e


@_quiet
def bending_energy(w: Array) -> Array:
    return _graded_energy(w[:, 0], w[:, 1], w[:, 2])


@_quiet
def lengths(w: Array) -> Array:
    return _length(w[:, 0], w[:, 1], w[:, 2])


max_abs_curvature = _max_abs_curvature


# ----------------------------------------------------------------------------------------------
# Segment sampling: length, curvature, clearance and wall deficits, end curvatures
# ----------------------------------------------------------------------------------------------


def _sample(w: Array, z0: Array, t: Array, exact: bool, boxes: Array, kinds: Array,
            circles: Array, planes: Array, plane_start: Array, region: Array) -> Array:
    """``_kernels._sample_rows`` over all rows."""
    n = w.shape[0]
    w0, w1, w2, c = w[:, 0], w[:, 1], w[:, 2], z0
    a0, a1, a2 = power(w0, w1, w2)
    c0, c1, c2, c3, c4 = sigma_of(a0, a1, a2)
    n0, n1, n2 = numer_of(a0, a1, a2)
    s1, s2, s3, s4, s5 = c0, c1 / 2.0, c2 / 3.0, c3 / 4.0, c4 / 5.0
    if exact:
        kmax = _max_curvature(w0, w1, w2)[0]
    else:
        # |kappa| at the samples; their maximum, or inf where one is NaN (the compiled loop
        # turns a NaN into inf and keeps it).
        tt = t[None, :]
        s = (((c4[:, None] * tt + c3[:, None]) * tt + c2[:, None]) * tt + c1[:, None]) * tt
        s = s + c0[:, None]
        k = np.abs((n2[:, None] * tt + n1[:, None]) * tt + n0[:, None]) / (s * s)
        kmax = np.where(np.isnan(k).any(axis=1), np.inf, k.max(axis=1))
    st0 = rmul(R.FIFTH, mul(w0, w0))
    st1 = st0 + rmul(R.FIFTH, mul(w0, w1))
    st2 = st1 + rmul(R.FIFTH, rmul(R.THIRD, mul(rmul(2.0, w1), w1) + mul(w0, w2)))
    st3 = st2 + rmul(R.FIFTH, mul(w1, w2))
    st4 = st3 + rmul(R.FIFTH, mul(w2, w2))
    lox = hix = c.real
    loy = hiy = c.imag
    for st in (st0, st1, st2, st3, st4):
        p = c + st
        lox, hix = pmin(lox, p.real), pmax(hix, p.real)
        loy, hiy = pmin(loy, p.imag), pmax(hiy, p.imag)
    hits = [(lox <= boxes[k, 2]) & (hix >= boxes[k, 0]) & (loy <= boxes[k, 3])
            & (hiy >= boxes[k, 1]) for k in range(kinds.shape[0])]
    near = np.zeros(n, dtype=bool)
    for hit in hits:
        near |= hit
    outside = np.zeros(n, dtype=bool)
    if region.shape[0] == 4:
        outside = (lox < region[0]) | (hix > region[2]) | (loy < region[1]) | (hiy > region[3])
    deficit = np.zeros(n)
    walls = np.zeros(n)
    rows = np.flatnonzero(near | outside)
    if rows.size:
        deficit[rows], walls[rows] = _deficits(
            a0[rows], a1[rows], a2[rows], c[rows], (s1[rows], s2[rows], s3[rows], s4[rows],
                                                    s5[rows]),
            t, [hit[rows] for hit in hits], near[rows], outside[rows], kinds, circles, planes,
            plane_start, region)
    m0, m2 = abs2(w0), abs2(w2)
    out = np.empty((n, 6))
    out[:, 0] = (((s5 + s4) + s3) + s2) + s1
    out[:, 1] = kmax
    out[:, 2] = deficit
    out[:, 3] = walls
    out[:, 4] = 4.0 * (w0.real * w1.imag - w0.imag * w1.real) / (m0 * m0)
    out[:, 5] = 4.0 * (w1.real * w2.imag - w1.imag * w2.real) / (m2 * m2)
    return out


def _deficits(a0: Array, a1: Array, a2: Array, c: Array, s: tuple[Array, ...], t: Array,
              hits: list[Array], near: Array, outside: Array, kinds: Array, circles: Array,
              planes: Array, plane_start: Array, region: Array) -> tuple[Array, Array]:
    """Clearance and wall deficits of the rows near a keep-out or a wall."""
    s1, s2, s3, s4, s5 = s
    b0 = mul(a0, a0)
    b1 = divr(mul(rmul(2.0, a0), a1), 2.0)
    b2 = rmul(R.THIRD, mul(a1, a1) + mul(rmul(2.0, a0), a2))
    b3 = divr(mul(rmul(2.0, a1), a2), 4.0)
    b4 = mul(a2, a2)
    tt = t[None, :]
    b0, b1, b2, b3, b4, c = (z[:, None] for z in (b0, b1, b2, b3, b4, c))
    s1, s2, s3, s4, s5 = (v[:, None] for v in (s1, s2, s3, s4, s5))
    inner = b3 + rmul(R.FIFTH, rmul(tt, b4))
    p = c + rmul(tt, b0 + rmul(tt, b1 + rmul(tt, b2 + rmul(tt, inner))))
    px, py = p.real, p.imag
    arc = tt * (s1 + tt * (s2 + tt * (s3 + tt * (s4 + tt * s5))))
    clear = np.full(px.shape, np.inf)
    for k in range(kinds.shape[0]):
        hit = (hits[k] & near)[:, None]
        if kinds[k] == 0:
            cxk, cyk, r = circles[k, 0], circles[k, 1], circles[k, 2]
            sep = cabs(cx(px - cxk, py - cyk)) - r
        else:
            sep = np.full(px.shape, -np.inf)
            for h in range(plane_start[k], plane_start[k + 1]):
                v = planes[h, 0] * px + planes[h, 1] * py - planes[h, 2]
                sep = np.where(v > sep, v, sep)
        clear = np.where(hit & (sep < clear), sep, clear)
    step = arc[:, 1:] - arc[:, :-1]
    deficit = _sum_positive(np.where(near[:, None], step - clear[:, 1:] - clear[:, :-1], 0.0))
    walls = np.zeros(c.shape[0])
    if region.shape[0] == 4:
        xmin, ymin, xmax, ymax = region[0], region[1], region[2], region[3]
        room = pmin(pmin(px - xmin, xmax - px), pmin(py - ymin, ymax - py))
        gap = step - room[:, 1:] - room[:, :-1]
        walls = _sum_positive(np.where(outside[:, None], gap, 0.0))
    return deficit, walls


def _sum_positive(gaps: Array) -> Array:
    """Per row the sum of the positive gaps, added left to right from 0 as the compiled loop
    adds them (a cumulative sum is sequential)."""
    terms = np.zeros((gaps.shape[0], gaps.shape[1] + 1))
    terms[:, 1:] = np.where(gaps > 0.0, gaps, 0.0)
    return np.cumsum(terms, axis=1)[:, -1]


@_quiet
def sample_segments(w: Array, z0: Array, t: Array, exact: bool, boxes: Array, kinds: Array,
                    circles: Array, planes: Array, plane_start: Array, region: Array) -> Array:
    """``_kernels.sample_segments``: (B, 6) per segment."""
    return _sample(np.asarray(w, dtype=np.complex128), np.asarray(z0, dtype=np.complex128),
                   np.asarray(t, dtype=float), exact, boxes, kinds, circles, planes,
                   plane_start, region)


# ----------------------------------------------------------------------------------------------
# Fused swarm fitness
# ----------------------------------------------------------------------------------------------


def _unit_of(z: Array) -> Array:
    """``_kernels._unit_of``: z / |z|, or 1 for z = 0."""
    m = cabs(z)
    return np.where(m > 0.0, cx(z.real / m, z.imag / m), 1.0 + 0j)


def _curves(x: Array, leg: Array, layout: Array, start: Array, theta0: Array, goal: Array,
            waypoints: Array, outward: Array, r_min: Array,
            sector: Array) -> tuple[Array, Array, Array]:
    """``_kernels._curves_rows`` over all rows."""
    n_wp, n_exc, has_sector = int(layout[0]), int(layout[1]), int(layout[2])
    n_seg = n_wp + n_exc + 1
    offset0 = 3 * n_seg - 1
    arrival = offset0 + n_wp
    n = x.shape[0]
    p = leg
    nodes = np.empty((n, n_seg + 1), dtype=np.complex128)
    z = start[p]
    nodes[:, 0] = z
    for k in range(n_wp):
        nodes[:, 1 + n_exc + k] = waypoints[p, k] + rmul(x[:, offset0 + k], outward[p, k])
    nodes[:, n_seg] = goal[p]
    if n_exc:
        chord = nodes[:, 2] - z
        u = _unit_of(chord)
        nodes[:, 1] = (z + rmul(x[:, arrival + 1], chord)
                       + rmul(x[:, arrival + 2], cx(-u.imag, u.real)))
    floor = 1e-3 * r_min[p]
    th_prev = theta0[p]
    direction = _unit_of(nodes[:, 1] - nodes[:, 0])
    w = np.empty((n, n_seg, 3), dtype=np.complex128)
    energy = np.empty((n, n_seg))
    for s in range(n_seg):
        chord = nodes[:, s + 1] - nodes[:, s]
        if s < n_seg - 1:
            following = _unit_of(nodes[:, s + 2] - nodes[:, s + 1])
            mid = direction + following
            turn = x[:, 2 * n_seg + s]
            th_next = np.where(cabs(mid) > 1e-9, np.arctan2(mid.imag, mid.real) + turn,
                               np.arctan2(direction.real, -direction.imag) + turn)
        elif has_sector:
            th_next = sector[p, 0] + x[:, arrival] * (sector[p, 1] - sector[p, 0])
        else:
            th_next = np.arctan2(direction.imag, direction.real) + x[:, arrival]
        length = pmax(cabs(chord), floor)
        w[:, s, 0], w[:, s, 1], w[:, s, 2], energy[:, s], _ = _least_energy_branch(
            nodes[:, s], nodes[:, s + 1], th_prev, th_next, x[:, 2 * s] * length,
            x[:, 2 * s + 1] * length)
        th_prev = th_next
        if s < n_seg - 1:
            direction = following
    return w, nodes[:, :n_seg].copy(), energy


@_quiet
def leg_curves(x: Array, leg: Array, layout: Array, start: Array, theta0: Array, goal: Array,
               waypoints: Array, outward: Array, r_min: Array,
               sector: Array) -> tuple[Array, Array, Array]:
    """``_kernels.leg_curves``: least-energy w (n, n_seg, 3), start points and energies."""
    return _curves(np.asarray(x, dtype=float), np.asarray(leg), layout, start, theta0, goal,
                   waypoints, outward, r_min, sector)


@_quiet
def leg_fitness(x: Array, leg: Array, layout: Array, start: Array, theta0: Array, goal: Array,
                waypoints: Array, outward: Array, r_min: Array, sector: Array,
                ref_length: Array, length_before: Array, weight: Array, penalty: float,
                join_weight: float, t: Array, exact: bool, boxes: Array, kinds: Array,
                circles: Array, planes: Array, plane_start: Array, region: Array) -> Array:
    """``_kernels.leg_fitness``: (n, 13), the columns named by ``_rules.FITNESS_FIELDS``."""
    x, p = np.asarray(x, dtype=float), np.asarray(leg)
    n = x.shape[0]
    w, z0, energy = _curves(x, p, layout, start, theta0, goal, waypoints, outward, r_min,
                            sector)
    n_seg = w.shape[1]
    seg = _sample(w.reshape(n * n_seg, 3), z0.reshape(n * n_seg), np.asarray(t, dtype=float),
                  exact, boxes, kinds, circles, planes, plane_start, region)
    seg = seg.reshape(n, n_seg, 6)
    length = np.zeros(n)
    bend = np.zeros(n)
    clearance = np.zeros(n)
    walls = np.zeros(n)
    kmax = seg[:, 0, 1]
    for s in range(n_seg):
        length = length + seg[:, s, 0]
        bend = bend + energy[:, s]
        clearance = clearance + seg[:, s, 2]
        walls = walls + seg[:, s, 3]
        k = seg[:, s, 1]
        kmax = np.where((k > kmax) | np.isnan(k), k, kmax)
    kref = 1.0 / r_min[p]
    ref = ref_length[p]
    cost = (weight[p] * (length_before[p] + length) / ref + (1.0 - weight[p]) * r_min[p] * bend)
    curvature_violation = kmax / kref - 1.0
    curvature_violation = np.where(curvature_violation < 0.0, 0.0, curvature_violation)
    clearance = clearance / ref
    walls = walls / ref
    jump = np.zeros(n)
    squares = np.zeros(n)
    for s in range(n_seg - 1):
        j = np.abs(seg[:, s + 1, 4] - seg[:, s, 5]) / kref
        j = np.where(np.isfinite(j), j, 1e6)
        jump = pmax(jump, j)
        squares = squares + j * j
    join = join_weight * squares
    violation = curvature_violation + clearance + walls
    violation = np.where(np.isfinite(violation), violation, 1e12)
    feasible = violation <= 0.0
    base = np.where(np.isfinite(cost), cost, 1e12) + join
    end = mul(w[:, n_seg - 1, 2], w[:, n_seg - 1, 2])
    out = np.empty((n, len(R.FITNESS_FIELDS)))
    for k, column in enumerate((length, bend, cost, kmax, curvature_violation, clearance,
                                walls, jump, join, violation, np.where(feasible, 1.0, 0.0),
                                np.where(feasible, base, penalty * (base + violation)),
                                np.arctan2(end.imag, end.real))):
        out[:, k] = column
    return out
