"""Complex arithmetic on numpy arrays as numba compiles it for one complex number.

numpy's own complex multiply and divide take other routes (fused multiply-adds, another
division algorithm), so they differ from the compiled kernels in the last bit. These helpers
spell out numba's formulas: a real operand is first promoted to ``x + 0j``, which decides
the sign of zeros, so every mixed operation has its own helper.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from fractions import Fraction
from typing import Any

import numpy as np

Array = Any  # numpy arrays (or numpy scalars) of float64 / complex128


def cx(re: Array, im: Array) -> Array:
    """The complex array re + i im, both parts exactly."""
    re, im = np.asarray(re, dtype=float), np.asarray(im, dtype=float)
    shape = re.shape if re.shape == im.shape else np.broadcast_shapes(re.shape, im.shape)
    out = np.empty(shape, dtype=np.complex128)
    out.real = re
    out.imag = im
    return out


def mul(a: Array, b: Array) -> Array:
    """a * b, complex by complex: (ac - bd) + i (ad + bc)."""
    ar, ai, br, bi = a.real, a.imag, b.real, b.imag
    return cx(ar * br - ai * bi, ar * bi + ai * br)


def rmul(x: Array, z: Array) -> Array:
    """x * z (or z * x) for real x: (x + 0j) times z."""
    zr, zi = z.real, z.imag
    return cx(x * zr - 0.0 * zi, x * zi + 0.0 * zr)


def radd(z: Array, x: Array) -> Array:
    """z + x (or x + z) for real x."""
    return cx(z.real + x, z.imag + 0.0)


def rsub(x: Array, z: Array) -> Array:
    """x - z for real x."""
    return cx(x - z.real, 0.0 - z.imag)


def subr(z: Array, x: Array) -> Array:
    """z - x for real x."""
    return cx(z.real - x, z.imag - 0.0)


def div(a: Array, b: Array) -> Array:
    """a / b, complex by complex, by CPython's algorithm as numba compiles it. Where b is 0
    the compiled code raises; callers keep those rows out (their values here are NaN)."""
    ar, ai, br, bi = a.real, a.imag, b.real, b.imag
    abs_br, abs_bi = np.abs(br), np.abs(bi)
    by_real = abs_br >= abs_bi
    by_imag = ~by_real & (abs_bi >= abs_br)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = bi / br
        denom = br + bi * ratio
        re1, im1 = (ar + ai * ratio) / denom, (ai - ar * ratio) / denom
        ratio2 = br / bi
        denom2 = br * ratio2 + bi
        re2, im2 = (ar * ratio2 + ai) / denom2, (ai * ratio2 - ar) / denom2
    re = np.where(by_real, re1, np.where(by_imag, re2, np.nan))
    im = np.where(by_real, im1, np.where(by_imag, im2, np.nan))
    return cx(re, im)


def cabs(z: Array) -> Array:
    """numpy's |z| (the kernels' ``_cabs``)."""
    return np.abs(np.asarray(z, dtype=np.complex128))


def hypot_abs(z: Array) -> Array:
    """numba's abs(z) for a complex z: hypot(re, im)."""
    return np.hypot(z.real, z.imag)


def abs2(z: Array) -> Array:
    """re^2 + im^2."""
    return z.real * z.real + z.imag * z.imag


def pmax(a: Array, b: Array) -> Array:
    """Python's max(a, b) on floats: b only where b > a (so a NaN first argument stays)."""
    return np.where(b > a, b, a)


def pmin(a: Array, b: Array) -> Array:
    """Python's min(a, b) on floats: b only where b < a."""
    return np.where(b < a, b, a)


def power(w0: Array, w1: Array, w2: Array) -> tuple[Array, Array, Array]:
    """The kernels' ``_power``: a0 + a1 t + a2 t^2 of w."""
    return w0, rmul(2.0, w1 - w0), w0 - rmul(2.0, w1) + w2


def sigma_of(a0: Array, a1: Array, a2: Array) -> tuple[Array, ...]:
    """The kernels' ``_sigma_of``: ascending power coefficients of sigma (5 arrays)."""
    m0, m1, m2 = cabs(a0), cabs(a1), cabs(a2)
    return (m0 * m0, 2.0 * (a0.real * a1.real + a0.imag * a1.imag),
            m1 * m1 + 2.0 * (a0.real * a2.real + a0.imag * a2.imag),
            2.0 * (a1.real * a2.real + a1.imag * a2.imag), m2 * m2)


def numer_of(a0: Array, a1: Array, a2: Array) -> tuple[Array, ...]:
    """The kernels' ``_numer_of``: ascending power coefficients of N (3 arrays)."""
    return (2.0 * (a0.real * a1.imag - a0.imag * a1.real),
            4.0 * (a0.real * a2.imag - a0.imag * a2.real),
            2.0 * (a1.real * a2.imag - a1.imag * a2.real))


def kappa(a0: Array, a1: Array, a2: Array, t: Array) -> Array:
    """The kernels' ``_kappa``: |kappa| at t from the power form of w."""
    wt = a0 + rmul(t, a1 + rmul(t, a2))
    dw = a1 + rmul(t, rmul(2.0, a2))
    m = abs2(wt)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(2.0 * (wt.real * dw.imag - wt.imag * dw.real)) / (m * m)


def divr(z: Array, x: Array) -> Array:
    """z / x for real x: divided by x + 0j (the complex algorithm, not a real division)."""
    return div(z, cx(x, 0.0))


def faithful_here() -> bool:
    """Whether this machine's numpy gives, on a fixed sample, what the compiled kernels get:
    libm's sin, cos, atan2, log2 and hypot (which they call), and the kernels' |z| formula
    (``sqrt(fma(r, r, 1)) * larger``, fused multiply-add exact). A numpy built for other SIMD
    paths could round some of them differently; the twin is then not used."""
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    c_hypot = libm.hypot
    c_hypot.restype = ctypes.c_double
    c_hypot.argtypes = (ctypes.c_double, ctypes.c_double)
    rng = np.random.default_rng(20261224)
    x = np.concatenate([rng.uniform(-10.0, 10.0, 256), rng.uniform(-1e4, 1e4, 64),
                        10.0 ** rng.uniform(-8.0, 8.0, 64), [0.0, -0.0, 1.0, np.pi]])
    y = np.concatenate([rng.uniform(-10.0, 10.0, x.size - 4), [0.0, 1.0, -0.0, 2.0]])
    pairs = list(zip(x.tolist(), y.tolist(), strict=True))
    checks = [
        (np.sin(x), [math.sin(a) for a in x.tolist()]),
        (np.cos(x), [math.cos(a) for a in x.tolist()]),
        (np.arctan2(y, x), [math.atan2(b, a) for a, b in pairs]),
        (np.log2(np.abs(x) + 1.0), [math.log2(abs(a) + 1.0) for a in x.tolist()]),
        (np.hypot(x, y), [c_hypot(a, b) for a, b in pairs]),
        (cabs(cx(x, y)), [_kernel_cabs(a, b) for a, b in pairs]),
    ]
    return all(np.array_equal(np.asarray(got), np.asarray(want)) for got, want in checks)


def _kernel_cabs(re: float, im: float) -> float:
    """The kernels' ``_cabs`` on Python floats, its fused multiply-add exact (by fractions)."""
    re, im = abs(re), abs(im)
    larger, smaller = max(re, im), min(im, re)
    ratio = smaller / larger if larger != 0.0 else 0.0
    return math.sqrt(float(Fraction(ratio) ** 2 + 1)) * larger
