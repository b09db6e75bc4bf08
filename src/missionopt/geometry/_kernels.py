"""Compiled (numba) twins of the PH kernels in :mod:`missionopt.geometry.ph`.

Every function here computes, curve by curve, what the numpy kernels compute with whole-array
operations, in the same order of operations where that is cheap, so both backends agree to
rounding (tests/test_kernels.py compares them with a frozen numpy reference to 1e-12).
Batch loops run in parallel (``prange``); nothing is shared between curves, so the answer
does not depend on the number of threads. Compiled code is cached on disk (``cache=True``):
only the first call on a machine compiles, and only the functions a run calls.

The one algorithmic difference is the exact curvature maximum: instead of the eigenvalues of
the companion matrix of the curvature-derivative quintic Q, its real roots in [0, 1] are
isolated by the derivative cascade (between two neighbouring roots of Q' the polynomial Q is
monotone, so each such interval holds at most one root, found by safeguarded Newton). The roots
of Q' are kept as candidates too, which covers near-double roots. Extra candidates cannot raise
the maximum (|kappa| is evaluated at each), so both methods give the maximum over [0, 1].
"""

from __future__ import annotations

import math
import os

# numba's OpenMP workers otherwise spin after every parallel region, and the swarms alternate
# short regions with numpy work: a 6 x 30 leg table took 16.9 CPU-s spinning, 10.4 CPU-s not
# (10.9 on one thread). Read when the OpenMP runtime loads, at the first parallel call; a
# policy the user set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

from ._polynomials import bracketed_root, horner
from ._rules import DEGREE_TOL as _DEGREE_TOL
from ._rules import EDGES as _EDGES
from ._rules import FIFTH as _FIFTH
from ._rules import FITNESS_FIELDS
from ._rules import GL8_W as _GL8_W
from ._rules import GL8_X as _GL8_X
from ._rules import GL16_T as _GL16_T
from ._rules import GL16_W as _GL16_W
from ._rules import MAX_LEVELS as _MAX_LEVELS
from ._rules import THIRD as _THIRD
from ._rules import UNIFORM_EDGES as _UNIFORM_EDGES

_JIT = {"cache": True, "error_model": "numpy", "nogil": True}
# Small helpers are inlined into their callers' numba IR: no separate compile, wrapper and
# cache entry each (the first run's compile of the paper model's kernels: 2 s less CPU).
_INLINE = {**_JIT, "inline": "always"}

# Curves per parallel work item: scratch buffers are allocated once per chunk, not per curve.
_CHUNK = 256
# Batches smaller than this run in the calling thread.
PARALLEL_MIN = 4 * _CHUNK


# ----------------------------------------------------------------------------------------------
# Scalar helpers
#
# Bit-for-bit twins of what numpy does to complex numbers, because ties are common here: a
# segment ending on a waypoint ends on an obstacle's corner, i.e. on the edge of its bounding
# box, and whether the control-point box touches the obstacle's box is then decided by the last
# bit. numpy's |z| is its SIMD hypot (larger * sqrt(fma(r, r, 1))), its complex square root is
# glibc's csqrt, and z / 3.0 is z times the rounded 1/3 (Smith's division by 3 + 0j).
# ----------------------------------------------------------------------------------------------



@intrinsic
def _fma(typingctx, a, b, c):
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@njit(**_JIT)
def _cabs(z) -> float:
    """numpy's |z| for complex128 arrays."""
    re = abs(z.real)
    im = abs(z.imag)
    larger = max(re, im)
    smaller = min(im, re)
    ratio = smaller / larger if larger != 0.0 else 0.0
    return math.sqrt(_fma(ratio, ratio, 1.0)) * larger


@njit(**_JIT)
def _csqrt(z):
    """glibc's csqrt for finite arguments of ordinary size (numpy's complex sqrt)."""
    re, im = z.real, z.imag
    if im == 0.0:
        if re < 0.0:
            return complex(0.0, math.copysign(math.sqrt(-re), im))
        return complex(abs(math.sqrt(re)), math.copysign(0.0, im))
    if re == 0.0:
        r = math.sqrt(0.5 * abs(im))
        return complex(r, math.copysign(r, im))
    d = math.hypot(re, im)
    if re > 0.0:
        r = math.sqrt(0.5 * (d + re))
        s = 0.5 * (im / r)
    else:
        s = math.sqrt(0.5 * (d - re))
        r = abs(0.5 * (im / s))
    return complex(r, math.copysign(s, im))


@njit(**_INLINE)
def _wrap(a: float) -> float:
    """Wrap to (-pi, pi] exactly as numpy's pi - mod(pi - a, 2 pi)."""
    b = 2.0 * math.pi
    x = math.pi - a
    m = np.fmod(x, b)
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return math.pi - m


@njit(**_JIT)
def _branch_set(z0, z1, th0, th1, m0, m1):
    """The four Hermite solutions (module doc of ph), world frame: (w0, w2, w1 of branches
    0-3); branches 0, 1 end with w2 and branches 2, 3 with -w2. Scalars only: array arguments
    of a helper cost reference counting per call."""
    chord = z1 - z0
    dist = _cabs(chord)
    if dist <= 1e-12 * max(1.0, _cabs(z0)):
        scale = 0.5 * (m0 + m1)
        phi = 0.0
        delta = 0.0
    else:
        scale = dist
        phi = math.atan2(chord.imag, chord.real)
        delta = 1.0
    a0 = 0.5 * _wrap(th0 - phi)
    a1 = 0.5 * _wrap(th1 - phi)
    w0 = math.sqrt(m0 / scale) * complex(math.cos(a0), math.sin(a0))
    w2p = math.sqrt(m1 / scale) * complex(math.cos(a1), math.sin(a1))
    f = math.sqrt(scale) * complex(math.cos(0.5 * phi), math.sin(0.5 * phi))
    root = _csqrt(120.0 * delta - 15.0 * (w0 * w0 + w2p * w2p) + 10.0 * w0 * w2p)
    base = -3.0 * (w0 + w2p)
    w2m = -w2p
    root_m = _csqrt(120.0 * delta - 15.0 * (w0 * w0 + w2m * w2m) + 10.0 * w0 * w2m)
    base_m = -3.0 * (w0 + w2m)
    # (-w2) f is exactly -(w2 f): negation commutes with rounding.
    return (w0 * f, w2p * f, 0.25 * (base + root) * f, 0.25 * (base - root) * f,
            0.25 * (base_m + root_m) * f, 0.25 * (base_m - root_m) * f)


@njit(**_JIT)
def _branches(z0, z1, th0, th1, m0, m1, out):
    """The four Hermite solutions into out (4, 3)."""
    w0, w2, b0, b1, b2, b3 = _branch_set(z0, z1, th0, th1, m0, m1)
    for k, w1 in enumerate((b0, b1, b2, b3)):
        out[k, 0] = w0
        out[k, 1] = w1
        out[k, 2] = w2 if k < 2 else -w2


@njit(**_INLINE)
def _abs2(z) -> float:
    return z.real * z.real + z.imag * z.imag


@njit(**_INLINE)
def _power(w0, w1, w2):
    """Power-form coefficients a0 + a1 t + a2 t^2 of w."""
    return w0, 2.0 * (w1 - w0), w0 - 2.0 * w1 + w2


@njit(**_INLINE)
def _sigma_of(a0, a1, a2):
    """Ascending power coefficients of sigma = |w|^2 (5 scalars)."""
    m0, m1, m2 = _cabs(a0), _cabs(a1), _cabs(a2)
    return (m0 * m0, 2.0 * (a0.real * a1.real + a0.imag * a1.imag),
            m1 * m1 + 2.0 * (a0.real * a2.real + a0.imag * a2.imag),
            2.0 * (a1.real * a2.real + a1.imag * a2.imag), m2 * m2)


@njit(**_INLINE)
def _numer_of(a0, a1, a2):
    """Ascending power coefficients of N = 2 Im(conj(w) w') (3 scalars); kappa = N / sigma^2."""
    return (2.0 * (a0.real * a1.imag - a0.imag * a1.real),
            4.0 * (a0.real * a2.imag - a0.imag * a2.real),
            2.0 * (a1.real * a2.imag - a1.imag * a2.real))


@njit(**_INLINE)
def _sigma_coeffs(a0, a1, a2, s):
    """_sigma_of into s (5,)."""
    s[0], s[1], s[2], s[3], s[4] = _sigma_of(a0, a1, a2)


@njit(**_INLINE)
def _numer_coeffs(a0, a1, a2, n):
    """_numer_of into n (3,)."""
    n[0], n[1], n[2] = _numer_of(a0, a1, a2)


@njit(**_INLINE)
def _horner(c, t: float) -> float:
    out = c[c.shape[0] - 1]
    for k in range(c.shape[0] - 2, -1, -1):
        out = out * t + c[k]
    return out


@njit(**_JIT)
def _gl16_pair(s0, s1, s2, s3, s4, n0, n1, n2, j) -> float:
    """Integrand terms j and j + 8 of the 16-node rule, summed (in _horner's order)."""
    t = _GL16_T[j]
    s = (((s4 * t + s3) * t + s2) * t + s1) * t + s0
    n = (n2 * t + n1) * t + n0
    u = _GL16_T[j + 8]
    sb = (((s4 * u + s3) * u + s2) * u + s1) * u + s0
    nb = (n2 * u + n1) * u + n0
    return n * n / (s * s * s) * _GL16_W[j] + nb * nb / (sb * sb * sb) * _GL16_W[j + 8]


@njit(**_JIT)
def _quick_energy(w0, w1, w2) -> float:
    """Bending energy by 16-node Gauss-Legendre (ranks the four branches cheaply)."""
    a0, a1, a2 = _power(w0, w1, w2)
    s0, s1, s2, s3, s4 = _sigma_of(a0, a1, a2)
    n0, n1, n2 = _numer_of(a0, a1, a2)
    c = (s0, s1, s2, s3, s4, n0, n1, n2)
    # numpy's pairwise sum of 16 terms: eight partial sums of two, then a tree.
    total = (((_gl16_pair(*c, 0) + _gl16_pair(*c, 1)) + (_gl16_pair(*c, 2) + _gl16_pair(*c, 3)))
             + ((_gl16_pair(*c, 4) + _gl16_pair(*c, 5))
                + (_gl16_pair(*c, 6) + _gl16_pair(*c, 7))))
    return total if math.isfinite(total) else math.inf


@njit(**_JIT)
def _least_energy_branch(z0, z1, th0, th1, m0, m1):
    """(w0, w1, w2, 16-node energy, branch) of least energy, the swarms' choice: the
    first of equal minima (np.argmin), branch 0 when all are inf. Branches 1 and 3 take
    w1 = -3 (w0 + w2) / 2 - w1 of branches 0 and 2, as the numpy swarm path builds them."""
    w0, w2, b0, b1, b2, b3 = _branch_set(z0, z1, th0, th1, m0, m1)
    b1 = -1.5 * (w0 + w2) - b0
    b3 = -1.5 * (w0 + -w2) - b2
    best_w1, best_w2, best = b0, w2, 0
    best_e = _quick_energy(w0, b0, w2)
    e = _quick_energy(w0, b1, w2)
    if e < best_e:
        best_w1, best_e, best = b1, e, 1
    e = _quick_energy(w0, b2, -w2)
    if e < best_e:
        best_w1, best_w2, best_e, best = b2, -w2, e, 2
    e = _quick_energy(w0, b3, -w2)
    if e < best_e:
        best_w1, best_w2, best_e, best = b3, -w2, e, 3
    return w0, best_w1, best_w2, best_e, best


@njit(**_INLINE)
def _w_zero(num, den):
    """num / den, or far away (1e6) when not finite (a degree drop of w)."""
    if den == 0:
        return complex(1e6, 0.0)
    z = num / den
    if math.isfinite(z.real) and math.isfinite(z.imag):
        return z
    return complex(1e6, 0.0)


@njit(**_JIT)
def _graded_energy(w0, w1, w2, sig, num, edges) -> float:
    """Integral of N^2 / sigma^3 dt on the graded partition of ph._bending_energy."""
    a0, a1, a2 = _power(w0, w1, w2)
    disc = _csqrt(a1 * a1 - 4.0 * a0 * a2)
    if (a1.real * disc.real + a1.imag * disc.imag) < 0.0:
        disc = -disc
    q = -0.5 * (a1 + disc)
    za = _w_zero(q, a2)
    zb = _w_zero(a0, q)
    ca = min(max(za.real, 0.0), 1.0)
    cb = min(max(zb.real, 0.0), 1.0)
    da = abs(za - ca)
    db = abs(zb - cb)
    need = math.ceil(math.log2(0.125 / max(min(da, db), 1e-300))) + 2.0
    levels = int(min(max(need, 0.0), float(_MAX_LEVELS)))
    n = 0
    for e in _UNIFORM_EDGES:
        edges[n] = e
        n += 1
    for centre, d in ((ca, da), (cb, db)):
        edges[n] = centre
        n += 1
        for j in range(levels):
            off = d * 2.0 ** (j - 1)
            edges[n] = min(max(centre - off, 0.0), 1.0)
            edges[n + levels] = min(max(centre + off, 0.0), 1.0)
            n += 1
        n += levels
    part = np.sort(edges[:n])
    _sigma_coeffs(a0, a1, a2, sig)
    _numer_coeffs(a0, a1, a2, num)
    total = 0.0
    for k in range(n - 1):
        half = 0.5 * (part[k + 1] - part[k])
        mid = 0.5 * (part[k + 1] + part[k])
        for j in range(8):
            t = mid + half * _GL8_X[j]
            s = _horner(sig, t)
            v = _horner(num, t)
            total += v * v / (s * s * s) * (half * _GL8_W[j])
    return total if math.isfinite(total) else math.inf


@njit(**_JIT)
def _length(w0, w1, w2) -> float:
    """Closed-form arc length: the mean of sigma's Bernstein coefficients."""
    m0, m1, m2 = _cabs(w0), _cabs(w1), _cabs(w2)
    a1 = (w0 * np.conj(w1)).real
    return (m0 * m0 + a1 + (2.0 * (m1 * m1) + (w0 * np.conj(w2)).real) / 3.0
            + (w1 * np.conj(w2)).real + m2 * m2) / 5.0


@njit(**_INLINE)
def _kappa(a0, a1, a2, t: float) -> float:
    """|kappa| at t from the power form of w."""
    wt = a0 + t * (a1 + t * a2)
    dw = a1 + 2.0 * a2 * t
    m = _abs2(wt)
    return abs(2.0 * (wt.real * dw.imag - wt.imag * dw.real)) / (m * m)


_horner_deg = njit(**_INLINE)(horner)
_root = njit(**_JIT)(bracketed_root)


@njit(**_JIT)
def _unit_roots(q, deg: int, chain, crit, roots, out) -> int:
    """Real roots in [0, 1] of q (ascending, degree deg >= 1) and of q' into ``out``; returns
    how many. Works up the derivatives: the roots of level l + 1 (``crit``, sorted) cut [0, 1]
    into intervals on which level l is monotone, so each holds at most one of its roots.
    Buffers: ``chain`` (6, 6), ``crit`` and ``roots`` (8,), ``out`` (16,)."""
    for k in range(deg + 1):
        chain[0, k] = q[k]
    for lev in range(1, deg):
        for k in range(deg - lev + 1):
            chain[lev, k] = chain[lev - 1, k + 1] * (k + 1)
    n_crit = 0
    n_out = 0
    for lev in range(deg - 1, -1, -1):
        d = deg - lev
        c = chain[lev]
        n_roots = 0
        a = 0.0
        fa = _horner_deg(c, d, a)
        if fa == 0.0:
            roots[n_roots] = a
            n_roots += 1
        for i in range(n_crit + 1):
            b = crit[i] if i < n_crit else 1.0
            fb = _horner_deg(c, d, b)
            if fb == 0.0:
                roots[n_roots] = b
                n_roots += 1
            elif fa != 0.0 and (fa < 0.0) != (fb < 0.0):
                roots[n_roots] = _root(c, d, a, b, fa)
                n_roots += 1
            a, fa = b, fb
        for i in range(n_roots):
            crit[i] = roots[i]
            if lev <= 1:
                out[n_out] = roots[i]
                n_out += 1
        n_crit = n_roots
    return n_out


@njit(**_JIT)
def _max_curvature(w0, w1, w2, q, chain, crit, roots, cand):
    """Exact max |kappa| over [0, 1] and its parameter (candidates: ends, roots of Q, Q')."""
    a0, a1, a2 = _power(w0, w1, w2)
    sig = _sigma_of(a0, a1, a2)
    num = _numer_of(a0, a1, a2)
    # Q = N' sigma - 2 N sigma' (degree 5), as ph._polymul builds it.
    for k in range(6):
        q[k] = 0.0
    dn0, dn1 = num[1], 2.0 * num[2]
    for k in range(5):
        q[k] += dn0 * sig[k]
        q[k + 1] += dn1 * sig[k]
    ds = (sig[1], 2.0 * sig[2], 3.0 * sig[3], 4.0 * sig[4])
    for i in range(3):
        for k in range(4):
            q[i + k] -= 2.0 * num[i] * ds[k]
    ref = max(abs(w0), abs(w1), abs(w2)) ** 4
    if not ref > 0.0:
        ref = 1.0
    # Not the literal 0: a call typed while deg is still Literal[int](0) compiles _unit_roots
    # once more for that literal.
    deg = np.int64(0)
    for k in range(6):
        q[k] /= ref
        if abs(q[k]) > _DEGREE_TOL:
            deg = k
    best_t = 0.0
    best = _kappa(a0, a1, a2, 0.0)
    k1 = _kappa(a0, a1, a2, 1.0)
    if k1 > best:
        best, best_t = k1, 1.0
    if deg >= 1:
        n = _unit_roots(q, deg, chain, crit, roots, cand)
        for i in range(n):
            k = _kappa(a0, a1, a2, cand[i])
            if k > best:
                best, best_t = k, cand[i]
    return best, best_t


# ----------------------------------------------------------------------------------------------
# Batch kernels: a serial body over rows [lo, hi), run directly for small batches and in
# parallel chunks (prange) for large ones. Small batches (CPSO's bisections, single curves)
# would pay more for waking the worker threads than for the work.
# ----------------------------------------------------------------------------------------------


@njit(**_JIT)
def _branches_rows(z0, z1, th0, th1, m0, m1, out, lo, hi):
    for i in range(lo, hi):
        _branches(z0[i], z1[i], th0[i], th1[i], m0[i], m1[i], out[i])


@njit(**_JIT)
def _least_energy_rows(z0, z1, th0, th1, m0, m1, graded, w, branch, energy, lo, hi):
    allw = np.empty((4, 3), dtype=np.complex128)
    sig = np.empty(5)
    num = np.empty(3)
    edges = np.empty(_EDGES)
    for i in range(lo, hi):
        if not graded:
            w[i, 0], w[i, 1], w[i, 2], energy[i], branch[i] = _least_energy_branch(
                z0[i], z1[i], th0[i], th1[i], m0[i], m1[i])
            continue
        _branches(z0[i], z1[i], th0[i], th1[i], m0[i], m1[i], allw)
        best = 0
        best_e = 0.0
        for b in range(4):
            e = _graded_energy(allw[b, 0], allw[b, 1], allw[b, 2], sig, num, edges)
            # np.argmin: the first of equal minima (branch 0 when all are inf).
            if b == 0 or e < best_e:
                best, best_e = b, e
        branch[i] = best
        energy[i] = best_e
        for k in range(3):
            w[i, k] = allw[best, k]


@njit(**_JIT)
def _energy_rows(w, out, lo, hi):
    sig = np.empty(5)
    num = np.empty(3)
    edges = np.empty(_EDGES)
    for i in range(lo, hi):
        out[i] = _graded_energy(w[i, 0], w[i, 1], w[i, 2], sig, num, edges)


@njit(**_JIT)
def _length_rows(w, out, lo, hi):
    for i in range(lo, hi):
        out[i] = _length(w[i, 0], w[i, 1], w[i, 2])


@njit(**_JIT)
def _curvature_rows(w, kmax, tmax, lo, hi):
    q = np.empty(6)
    chain = np.empty((6, 6))
    crit = np.empty(8)
    roots = np.empty(8)
    cand = np.empty(16)
    for i in range(lo, hi):
        kmax[i], tmax[i] = _max_curvature(w[i, 0], w[i, 1], w[i, 2], q, chain, crit, roots,
                                          cand)


@njit(**_JIT)
def _sample_rows(w, z0, t, exact, boxes, kinds, circles, planes, plane_start, region, out,
                 lo, hi):
    """Rows [lo, hi) of ``sample_segments``: per segment (w, start point z0) the length, max
    |kappa|, clearance and wall deficits and end curvatures. Points and arc lengths at the
    samples are computed only when a keep-out or a wall is near (the control-point box says
    so). One loop without helpers that take arrays: each such call costs reference counting
    (a few atomic operations per array), more than a segment's arithmetic."""
    ns = t.shape[0]
    px = np.empty(ns)
    py = np.empty(ns)
    arc = np.empty(ns)
    clear = np.empty(ns)
    q = np.empty(6)
    chain = np.empty((6, 6))
    crit = np.empty(8)
    roots = np.empty(8)
    cand = np.empty(16)
    for i in range(lo, hi):
        w0, w1, w2, c = w[i, 0], w[i, 1], w[i, 2], z0[i]
        a0, a1, a2 = _power(w0, w1, w2)
        c0, c1, c2, c3, c4 = _sigma_of(a0, a1, a2)
        n0, n1, n2 = _numer_of(a0, a1, a2)
        s1, s2, s3, s4, s5 = c0, c1 / 2.0, c2 / 3.0, c3 / 4.0, c4 / 5.0
        if exact:
            kmax = _max_curvature(w0, w1, w2, q, chain, crit, roots, cand)[0]
        else:
            # |kappa| at the samples in a branch-free loop (it vectorises), then their maximum
            # (a non-finite value counts as inf, as in ph.sample_segments).
            for j in range(ns):
                tj = t[j]
                s = (((c4 * tj + c3) * tj + c2) * tj + c1) * tj + c0
                clear[j] = abs((n2 * tj + n1) * tj + n0) / (s * s)
            kmax = clear[0]
            for j in range(ns):
                if not clear[j] <= kmax:
                    kmax = clear[j] if clear[j] > kmax else math.inf
        # Control-point box (convex hull property), as ph._control_box sums it.
        st0 = w0 * w0 * _FIFTH
        st1 = st0 + w0 * w1 * _FIFTH
        st2 = st1 + (2.0 * w1 * w1 + w0 * w2) * _THIRD * _FIFTH
        st3 = st2 + w1 * w2 * _FIFTH
        st4 = st3 + w2 * w2 * _FIFTH
        lox = hix = c.real
        loy = hiy = c.imag
        for st in (st0, st1, st2, st3, st4):
            p = c + st
            lox = min(lox, p.real)
            hix = max(hix, p.real)
            loy = min(loy, p.imag)
            hiy = max(hiy, p.imag)
        near = False
        for k in range(kinds.shape[0]):
            hit = (lox <= boxes[k, 2] and hix >= boxes[k, 0] and loy <= boxes[k, 3]
                   and hiy >= boxes[k, 1])
            near = near or hit
        outside = False
        if region.shape[0] == 4:
            outside = lox < region[0] or hix > region[2] or loy < region[1] or hiy > region[3]
        deficit = 0.0
        walls = 0.0
        if near or outside:
            b0 = a0 * a0
            b1 = 2.0 * a0 * a1 / 2.0
            b2 = (a1 * a1 + 2.0 * a0 * a2) * _THIRD
            b3 = 2.0 * a1 * a2 / 4.0
            b4 = a2 * a2
            for j in range(ns):
                tj = t[j]
                p = c + tj * (b0 + tj * (b1 + tj * (b2 + tj * (b3 + tj * b4 * _FIFTH))))
                px[j] = p.real
                py[j] = p.imag
                arc[j] = tj * (s1 + tj * (s2 + tj * (s3 + tj * (s4 + tj * s5))))
                clear[j] = math.inf
        if near:
            for k in range(kinds.shape[0]):
                if not (lox <= boxes[k, 2] and hix >= boxes[k, 0] and loy <= boxes[k, 3]
                        and hiy >= boxes[k, 1]):
                    continue
                if kinds[k] == 0:
                    cx, cy, r = circles[k, 0], circles[k, 1], circles[k, 2]
                    for j in range(ns):
                        sep = _cabs(complex(px[j] - cx, py[j] - cy)) - r
                        if sep < clear[j]:
                            clear[j] = sep
                else:
                    for j in range(ns):
                        sep = -math.inf
                        for h in range(plane_start[k], plane_start[k + 1]):
                            v = planes[h, 0] * px[j] + planes[h, 1] * py[j] - planes[h, 2]
                            if v > sep:
                                sep = v
                        if sep < clear[j]:
                            clear[j] = sep
            for j in range(ns - 1):
                gap = (arc[j + 1] - arc[j]) - clear[j + 1] - clear[j]
                if gap > 0.0:
                    deficit += gap
        if outside:
            xmin, ymin, xmax, ymax = region[0], region[1], region[2], region[3]
            prev = min(min(px[0] - xmin, xmax - px[0]), min(py[0] - ymin, ymax - py[0]))
            for j in range(1, ns):
                cur = min(min(px[j] - xmin, xmax - px[j]), min(py[j] - ymin, ymax - py[j]))
                gap = (arc[j] - arc[j - 1]) - cur - prev
                if gap > 0.0:
                    walls += gap
                prev = cur
        m0 = _abs2(w0)
        m2 = _abs2(w2)
        # The arc length at t = 1 by the same Horner steps as at the samples (t = 1 is exact).
        out[i, 0] = (((s5 + s4) + s3) + s2) + s1
        out[i, 1] = kmax
        out[i, 2] = deficit
        out[i, 3] = walls
        out[i, 4] = 4.0 * (w0.real * w1.imag - w0.imag * w1.real) / (m0 * m0)
        out[i, 5] = 4.0 * (w1.real * w2.imag - w1.imag * w2.real) / (m2 * m2)


@njit(parallel=True, **_JIT)
def _branches_par(z0, z1, th0, th1, m0, m1, out):
    n = z0.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _branches_rows(z0, z1, th0, th1, m0, m1, out, c * _CHUNK, min(n, (c + 1) * _CHUNK))


@njit(parallel=True, **_JIT)
def _least_energy_par(z0, z1, th0, th1, m0, m1, graded, w, branch, energy):
    n = z0.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _least_energy_rows(z0, z1, th0, th1, m0, m1, graded, w, branch, energy, c * _CHUNK,
                           min(n, (c + 1) * _CHUNK))


@njit(parallel=True, **_JIT)
def _energy_par(w, out):
    n = w.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _energy_rows(w, out, c * _CHUNK, min(n, (c + 1) * _CHUNK))


@njit(parallel=True, **_JIT)
def _length_par(w, out):
    n = w.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _length_rows(w, out, c * _CHUNK, min(n, (c + 1) * _CHUNK))


@njit(parallel=True, **_JIT)
def _curvature_par(w, kmax, tmax):
    n = w.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _curvature_rows(w, kmax, tmax, c * _CHUNK, min(n, (c + 1) * _CHUNK))


@njit(parallel=True, **_JIT)
def _sample_par(w, z0, t, exact, boxes, kinds, circles, planes, plane_start, region, out):
    n = w.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _sample_rows(w, z0, t, exact, boxes, kinds, circles, planes, plane_start, region, out,
                     c * _CHUNK, min(n, (c + 1) * _CHUNK))


def _run(parallel, rows, n: int, *args) -> None:
    """``rows(*args, 0, n)`` in the calling thread, or ``parallel(*args)`` for large n."""
    if n >= PARALLEL_MIN:
        parallel(*args)
    else:
        rows(*args, 0, n)


def hermite_branches(z0, z1, th0, th1, m0, m1):
    """All four Hermite solutions (B, 4, 3)."""
    out = np.empty((z0.shape[0], 4, 3), dtype=np.complex128)
    _run(_branches_par, _branches_rows, z0.shape[0], z0, z1, th0, th1, m0, m1, out)
    return out


def hermite_least_energy(z0, z1, th0, th1, m0, m1, graded):
    """Per curve the branch of least bending energy: w (B, 3), branch (B,), energy (B,).
    ``graded``: the accurate graded quadrature of ph._bending_energy, else 16-node GL."""
    n = z0.shape[0]
    w = np.empty((n, 3), dtype=np.complex128)
    branch = np.empty(n, dtype=np.int64)
    energy = np.empty(n)
    _run(_least_energy_par, _least_energy_rows, n, z0, z1, th0, th1, m0, m1, graded, w, branch,
         energy)
    return w, branch, energy


def bending_energy(w):
    out = np.empty(w.shape[0])
    _run(_energy_par, _energy_rows, w.shape[0], w, out)
    return out


def lengths(w):
    out = np.empty(w.shape[0])
    _run(_length_par, _length_rows, w.shape[0], w, out)
    return out


def max_abs_curvature(w):
    """Exact max |kappa| (B,) and its parameter (B,)."""
    kmax, tmax = np.empty(w.shape[0]), np.empty(w.shape[0])
    _run(_curvature_par, _curvature_rows, w.shape[0], w, kmax, tmax)
    return kmax, tmax


def sample_segments(w, z0, t, exact, boxes, kinds, circles, planes, plane_start, region):
    """What the PSO's fitness needs of each segment, (B, 6): length (the arc length at the last
    sample), max |kappa| (sampled at t, or exact), summed clearance deficits against the
    keep-outs and against the region walls, and the signed end curvatures.

    Keep-out k: bounding box ``boxes[k]``; a disc (``kinds[k] == 0``, ``circles[k]`` = cx, cy,
    r) or a convex piece (half-planes ``planes[plane_start[k]:plane_start[k + 1]]`` = ax, ay,
    b). ``region`` = (xmin, ymin, xmax, ymax), or empty for none."""
    out = np.empty((w.shape[0], 6))
    _run(_sample_par, _sample_rows, w.shape[0], w, z0, t, exact, boxes, kinds, circles, planes,
         plane_start, region, out)
    return out



# ----------------------------------------------------------------------------------------------
# Fused swarm fitness: paths.shape.LegGroup.evaluate in one call. Per particle: nodes and
# Hermite data from the decision vector, the least-energy branch of every segment, the
# per-segment numbers of ``sample_segments`` and the per-leg sums, feasibility and fitness.
# ----------------------------------------------------------------------------------------------


@njit(**_INLINE)
def _unit_of(z):
    """shape._unit: z / |z|, or 1 for z = 0."""
    m = _cabs(z)
    if m > 0.0:
        return complex(z.real / m, z.imag / m)
    return complex(1.0, 0.0)


@njit(**_JIT)
def _curves_rows(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector,
                 w, z0, energy, lo, hi):
    """For particle rows [lo, hi) of ``x`` (decision vectors of legs ``leg``), as
    LegGroup._curves computes them: least-energy Hermite w (row - lo, n_seg, 3), segment
    start points (row - lo, n_seg) and 16-node energies (row - lo, n_seg). ``layout`` =
    (waypoints K, excursion 0/1, sector 0/1). No helpers that take arrays (see _sample_rows)."""
    n_wp, n_exc, has_sector = layout[0], layout[1], layout[2]
    n_seg = n_wp + n_exc + 1
    offset0 = 3 * n_seg - 1
    arrival = offset0 + n_wp
    nodes = np.empty(n_seg + 1, dtype=np.complex128)
    for i in range(lo, hi):
        p = leg[i]
        r = i - lo
        z = start[p]
        nodes[0] = z
        for k in range(n_wp):
            nodes[1 + n_exc + k] = waypoints[p, k] + x[i, offset0 + k] * outward[p, k]
        nodes[n_seg] = goal[p]
        if n_exc:
            chord = nodes[2] - z
            u = _unit_of(chord)
            nodes[1] = z + x[i, arrival + 1] * chord + x[i, arrival + 2] * complex(-u.imag, u.real)
        floor = 1e-3 * r_min[p]
        th_prev = theta0[p]
        direction = _unit_of(nodes[1] - nodes[0])
        for s in range(n_seg):
            chord = nodes[s + 1] - nodes[s]
            if s < n_seg - 1:
                # Interior node s + 1: the bisector of the chords meeting there, plus x.
                following = _unit_of(nodes[s + 2] - nodes[s + 1])
                mid = direction + following
                if _cabs(mid) > 1e-9:
                    th_next = math.atan2(mid.imag, mid.real) + x[i, 2 * n_seg + s]
                else:
                    th_next = math.atan2(direction.real, -direction.imag) + x[i, 2 * n_seg + s]
            elif has_sector:
                th_next = sector[p, 0] + x[i, arrival] * (sector[p, 1] - sector[p, 0])
            else:
                th_next = math.atan2(direction.imag, direction.real) + x[i, arrival]
            length = max(_cabs(chord), floor)
            w[r, s, 0], w[r, s, 1], w[r, s, 2], energy[r, s], _ = _least_energy_branch(
                nodes[s], nodes[s + 1], th_prev, th_next, x[i, 2 * s] * length,
                x[i, 2 * s + 1] * length)
            z0[r, s] = nodes[s]
            th_prev = th_next
            if s < n_seg - 1:
                direction = following


@njit(**_JIT)
def _fitness_rows(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector,
                  ref_length, length_before, weight, penalty, join_weight, t, exact, boxes,
                  kinds, circles, planes, plane_start, region, out, lo, hi):
    """Rows [lo, hi) of ``leg_fitness``: the curves of all of them, then their segments, then
    the per-leg sums (LegGroup.evaluate's order of operations)."""
    n_seg = layout[0] + layout[1] + 1
    m = hi - lo
    w = np.empty((m, n_seg, 3), dtype=np.complex128)
    z0 = np.empty((m, n_seg), dtype=np.complex128)
    energy = np.empty((m, n_seg))
    seg = np.empty((m * n_seg, 6))
    _curves_rows(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector, w, z0,
                 energy, lo, hi)
    _sample_rows(w.reshape(m * n_seg, 3), z0.reshape(m * n_seg), t, exact, boxes, kinds,
                 circles, planes, plane_start, region, seg, np.int64(0), m * n_seg)
    for i in range(lo, hi):
        p = leg[i]
        r = i - lo
        first = r * n_seg
        length = 0.0
        bend = 0.0
        kmax = seg[first, 1]
        clearance = 0.0
        walls = 0.0
        for s in range(n_seg):
            length += seg[first + s, 0]
            bend += energy[r, s]
            clearance += seg[first + s, 2]
            walls += seg[first + s, 3]
            if seg[first + s, 1] > kmax or math.isnan(seg[first + s, 1]):
                kmax = seg[first + s, 1]
        kref = 1.0 / r_min[p]
        ref = ref_length[p]
        cost = (weight[p] * (length_before[p] + length) / ref
                + (1.0 - weight[p]) * r_min[p] * bend)
        # np.maximum(v, 0): NaN stays NaN (and then counts as a violation of 1e12).
        curvature_violation = kmax / kref - 1.0
        if curvature_violation < 0.0:
            curvature_violation = 0.0
        clearance /= ref
        walls /= ref
        jump = 0.0
        squares = 0.0
        for s in range(n_seg - 1):
            j = abs(seg[first + s + 1, 4] - seg[first + s, 5]) / kref
            if not math.isfinite(j):
                j = 1e6
            jump = max(jump, j)
            squares += j * j
        join = join_weight * squares
        violation = curvature_violation + clearance + walls
        if not math.isfinite(violation):
            violation = 1e12
        feasible = violation <= 0.0
        base = (cost if math.isfinite(cost) else 1e12) + join
        end = w[r, n_seg - 1, 2] * w[r, n_seg - 1, 2]
        out[i, 0] = length
        out[i, 1] = bend
        out[i, 2] = cost
        out[i, 3] = kmax
        out[i, 4] = curvature_violation
        out[i, 5] = clearance
        out[i, 6] = walls
        out[i, 7] = jump
        out[i, 8] = join
        out[i, 9] = violation
        out[i, 10] = 1.0 if feasible else 0.0
        out[i, 11] = base if feasible else penalty * (base + violation)
        out[i, 12] = math.atan2(end.imag, end.real)


@njit(parallel=True, **_JIT)
def _fitness_par(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector,
                 ref_length, length_before, weight, penalty, join_weight, t, exact, boxes,
                 kinds, circles, planes, plane_start, region, out):
    n = x.shape[0]
    for c in prange((n + _FITNESS_CHUNK - 1) // _FITNESS_CHUNK):
        _fitness_rows(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector,
                      ref_length, length_before, weight, penalty, join_weight, t, exact,
                      boxes, kinds, circles, planes, plane_start, region, out,
                      c * _FITNESS_CHUNK, min(n, (c + 1) * _FITNESS_CHUNK))


# Particles per parallel work item (each holds a few segments).
_FITNESS_CHUNK = 64


def leg_curves(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector):
    """Per particle row of ``x`` (n, dim) of leg ``leg[i]``: least-energy w (n, n_seg, 3),
    segment start points (n, n_seg) and 16-node energies (n, n_seg)."""
    n, n_seg = x.shape[0], layout[0] + layout[1] + 1
    w = np.empty((n, n_seg, 3), dtype=np.complex128)
    z0 = np.empty((n, n_seg), dtype=np.complex128)
    energy = np.empty((n, n_seg))
    _curves_rows(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector, w, z0,
                 energy, 0, n)
    return w, z0, energy


def leg_fitness(x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector,
                ref_length, length_before, weight, penalty, join_weight, t, exact, boxes,
                kinds, circles, planes, plane_start, region):
    """LegGroup.evaluate for particle rows ``x`` (n, dim) of legs ``leg`` (n,): (n, 13), the
    columns named by FITNESS_FIELDS (``feasible`` as 0/1)."""
    n = x.shape[0]
    out = np.empty((n, len(FITNESS_FIELDS)))
    args = (x, leg, layout, start, theta0, goal, waypoints, outward, r_min, sector, ref_length,
            length_before, weight, penalty, join_weight, t, exact, boxes, kinds, circles,
            planes, plane_start, region, out)
    if n * (layout[0] + layout[1] + 1) >= PARALLEL_MIN:
        _fitness_par(*args)
    else:
        _fitness_rows(*args, 0, n)
    return out
