"""Planar quintic Pythagorean-hodograph (PH) curves in complex form.

A planar PH quintic has hodograph r'(t) = w(t)^2 where w is a complex quadratic in Bernstein form,
w(t) = w0 (1-t)^2 + 2 w1 (1-t) t + w2 t^2, t in [0, 1]. Then:

* the parametric speed sigma(t) = |r'(t)| = |w(t)|^2 is a real quartic, so arc length is an exact
  quintic polynomial of t;
* the signed curvature is kappa(t) = 2 Im(conj(w) w') / |w|^4, a quadratic over a degree-8
  polynomial, so its extrema are roots of a polynomial of degree <= 5 (found exactly);
* the Bezier control points follow from w by P_{k+1} = P_k + c_k / 5 with
  c = (w0^2, w0 w1, (2 w1^2 + w0 w2) / 3, w1 w2, w2^2).

Hermite interpolation (Farouki & Neff 1995): with d0 = r'(0) and d1 = r'(1) as complex numbers,
w0 = +-sqrt(d0), w2 = +-sqrt(d1) and

    w1 = -3 (w0 + w2) / 4 +- sqrt(120 (p1 - p0) - 15 (d0 + d1) + 10 w0 w2) / 4,

which gives four distinct curves (w and -w give the same curve). The square roots are taken in the
chord frame (p0 at the origin, p1 - p0 along +x, chord length 1), with half-angles of the end
headings wrapped to (-pi, pi], so no principal-branch cut falls on typical data (headings roughly
along the chord). Branch labels: 0 = (w2 sign +, root +), 1 = (+, -), 2 = (-, +), 3 = (-, -);
branch 0 is the "good" curve for headings near the chord direction. By default the curve of least
bending energy is chosen (both w1 roots give the same length, so length cannot decide).

Every kernel works on arrays of w coefficients with shape (B, 3); `PHQuintic` is the B = 1 view and
`PHBatch` the swarm-sized one, so scalar and batched results come from the same code.

Backends: `geometry/_kernels.py` holds compiled (numba) twins of the kernels below that agree
with them to rounding, and the default; the plain numpy kernels stay selectable
(`MISSIONOPT_PH_BACKEND=numpy` or `with use_backend("numpy"):`) as the reference code path. The
one rounding-sensitive test, whether a segment ending on an obstacle's corner meets the
obstacle's bounding box, is made robust by growing the boxes (`KeepOuts`), so both backends give
the same solve results. The compiled module is imported on its first call only; while numba's
cache lacks it, a command line run computes the numba backend's kernels with their numpy twin
`geometry/_twin.py`, which gives the compiled kernels' results to the bit
(`geometry/kernel_cache.py`).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .angles import wrap_angle

__all__ = [
    "BACKENDS",
    "KeepOuts",
    "PHBatch",
    "PHPath",
    "PHQuintic",
    "SegmentSamples",
    "backend",
    "compiled_kernels",
    "hermite",
    "hermite_all",
    "hermite_batch",
    "least_energy_hermite",
    "sample_segments",
    "use_backend",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

_BINOM5 = np.array([1.0, 5.0, 10.0, 10.0, 5.0, 1.0])
# Bending-energy quadrature: 8-node Gauss-Legendre panels on a partition of [0, 1] made of 8
# uniform panels plus panels graded geometrically (widths delta * 2^j, j >= -1) towards the points
# of [0, 1] nearest to the two complex zeros of w, delta being their distance from [0, 1]. The
# integrand N^2 / sigma^3 peaks there (sigma = |w|^2), so near-cusp curves are integrated
# accurately too; curves are grouped by how many grading levels they need (at most _MAX_LEVELS).
_GL_X, _GL_WT = np.polynomial.legendre.leggauss(8)
_UNIFORM_EDGES = np.linspace(0.0, 1.0, 9)
_MAX_LEVELS = 12
# Relative size below which a coefficient of the curvature-extremum polynomial counts as zero.
_DEGREE_TOL = 1e-12

BACKENDS = ("numba", "numpy")
_BACKEND_ENV = "MISSIONOPT_PH_BACKEND"
_chosen: list[str] = []


def backend() -> str:
    """The kernel backend in use: the innermost `use_backend`, else $MISSIONOPT_PH_BACKEND,
    else numba."""
    name = _chosen[-1] if _chosen else os.environ.get(_BACKEND_ENV, "numba")
    if name not in BACKENDS:
        raise ValueError(f"{_BACKEND_ENV}={name!r}: expected one of {', '.join(BACKENDS)}")
    return name


@contextmanager
def use_backend(name: str) -> Iterator[None]:
    """Run the enclosed kernel calls on backend `name` ("numba" or "numpy")."""
    if name not in BACKENDS:
        raise ValueError(f"PH backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    _chosen.append(name)
    try:
        yield
    finally:
        _chosen.pop()


def compiled_kernels() -> ModuleType | None:
    """The kernels of the numba backend when it is selected (imported on first use): the
    compiled ones, or their numpy twin with the same results while numba's cache is cold
    (:mod:`missionopt.geometry.kernel_cache`)."""
    if backend() == "numpy":
        return None
    from . import kernel_cache

    return kernel_cache.kernels()


def _c(a: ArrayLike) -> ComplexArray:
    return np.ascontiguousarray(a, dtype=np.complex128)


def _f(a: ArrayLike) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)


# ----------------------------------------------------------------------------------------------
# Kernels on w arrays of shape (B, 3)
# ----------------------------------------------------------------------------------------------


def _power_w(w: ComplexArray) -> tuple[ComplexArray, ComplexArray, ComplexArray]:
    """Power-basis coefficients a0 + a1 t + a2 t^2 of w(t), each (B,)."""
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    return w0, 2.0 * (w1 - w0), w0 - 2.0 * w1 + w2


def _hodograph_coeffs(w: ComplexArray) -> ComplexArray:
    """Bernstein coefficients (B, 5) of r'(t) = w(t)^2 (degree 4)."""
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    return np.stack([w0 * w0, w0 * w1, (2.0 * w1 * w1 + w0 * w2) / 3.0, w1 * w2, w2 * w2], axis=1)


def _control_points(w: ComplexArray, p0: ComplexArray) -> FloatArray:
    """Bezier control points (B, 6, 2)."""
    c = _hodograph_coeffs(w) / 5.0
    z = np.concatenate([p0[:, None], p0[:, None] + np.cumsum(c, axis=1)], axis=1)
    return np.stack([z.real, z.imag], axis=-1)


def _sigma_power(w: ComplexArray) -> FloatArray:
    """Power-basis coefficients (B, 5) of sigma(t) = |w(t)|^2, ascending degree."""
    a0, a1, a2 = _power_w(w)
    return np.stack(
        [
            np.abs(a0) ** 2,
            2.0 * (np.conj(a0) * a1).real,
            np.abs(a1) ** 2 + 2.0 * (np.conj(a0) * a2).real,
            2.0 * (np.conj(a1) * a2).real,
            np.abs(a2) ** 2,
        ],
        axis=1,
    )


def _numerator_power(w: ComplexArray) -> FloatArray:
    """Power coefficients (B, 3) of N(t) = 2 Im(conj(w) w'); kappa = N / sigma^2.

    The t^3 term 2|a2|^2 is real, so N is only quadratic.
    """
    a0, a1, a2 = _power_w(w)
    return np.stack(
        [
            2.0 * (np.conj(a0) * a1).imag,
            4.0 * (np.conj(a0) * a2).imag,
            2.0 * (np.conj(a1) * a2).imag,
        ],
        axis=1,
    )


def _polyval(coeffs: FloatArray, t: FloatArray) -> FloatArray:
    """Horner evaluation of ascending coefficients (B, k) at t of shape (B, n)."""
    out = np.broadcast_to(coeffs[:, -1:], t.shape).copy()
    for k in range(coeffs.shape[1] - 2, -1, -1):
        out = out * t + coeffs[:, k : k + 1]
    return out


def _polyder(coeffs: FloatArray) -> FloatArray:
    k = np.arange(1, coeffs.shape[1], dtype=float)
    return coeffs[:, 1:] * k


def _polymul(a: FloatArray, b: FloatArray) -> FloatArray:
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[1] - 1))
    for i in range(a.shape[1]):
        out[:, i : i + b.shape[1]] += a[:, i : i + 1] * b
    return out


def _w_at(w: ComplexArray, t: FloatArray) -> tuple[ComplexArray, ComplexArray]:
    """w(t) and w'(t), each (B, n)."""
    a0, a1, a2 = (a[:, None] for a in _power_w(w))
    return a0 + t * (a1 + t * a2), a1 + 2.0 * a2 * t


def _curvature_at(w: ComplexArray, t: FloatArray) -> FloatArray:
    wt, dwt = _w_at(w, t)
    return 2.0 * (np.conj(wt) * dwt).imag / np.abs(wt) ** 4


def _bernstein5(t: FloatArray) -> FloatArray:
    """Degree-5 Bernstein basis, shape t.shape + (6,)."""
    k = np.arange(6)
    tt = t[..., None]
    return _BINOM5 * tt**k * (1.0 - tt) ** (5 - k)


def _points_at(w: ComplexArray, p0: ComplexArray, t: FloatArray) -> FloatArray:
    """Curve points (B, n, 2) at parameters t of shape (B, n)."""
    return np.einsum("bnk,bkd->bnd", _bernstein5(t), _control_points(w, p0))


def _lengths(w: ComplexArray) -> FloatArray:
    # Integral of the Bernstein quartic sigma = mean of its coefficients.
    kernels = compiled_kernels()
    if kernels is not None:
        return kernels.lengths(_c(w))
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    a0, a1, a2 = np.abs(w0) ** 2, (w0 * np.conj(w1)).real, np.abs(w1) ** 2
    return (
        a0
        + a1
        + (2.0 * a2 + (w0 * np.conj(w2)).real) / 3.0
        + (w1 * np.conj(w2)).real
        + np.abs(w2) ** 2
    ) / 5.0


def _w_zeros(w: ComplexArray) -> ComplexArray:
    """The two complex zeros (B, 2) of w(t); a missing zero (degree drop) is put far away."""
    a0, a1, a2 = _power_w(w)
    disc = np.sqrt(a1 * a1 - 4.0 * a0 * a2)
    # Cancellation-free quadratic formula: pick the sign that makes |a1 + disc| large.
    disc = np.where((np.conj(a1) * disc).real >= 0.0, disc, -disc)
    q = -0.5 * (a1 + disc)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeros = np.stack([q / a2, a0 / q], axis=1)
    return np.where(np.isfinite(zeros), zeros, 1e6 + 0j)


def _graded_energy(
    w: ComplexArray, centre: FloatArray, delta: FloatArray, levels: int
) -> FloatArray:
    """Bending energy of curves whose integrand peaks need `levels` grading levels."""
    offsets = delta[:, :, None] * 2.0 ** np.arange(-1, levels - 1)
    graded = np.concatenate(
        [centre[:, :, None], centre[:, :, None] - offsets, centre[:, :, None] + offsets], axis=2
    ).reshape(w.shape[0], -1)
    edges = np.broadcast_to(_UNIFORM_EDGES, (w.shape[0], _UNIFORM_EDGES.size))
    edges = np.sort(np.concatenate([edges, np.clip(graded, 0.0, 1.0)], axis=1), axis=1)
    half = 0.5 * np.diff(edges, axis=1)
    mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
    t = (mid[:, :, None] + half[:, :, None] * _GL_X).reshape(w.shape[0], -1)
    weights = (half[:, :, None] * _GL_WT).reshape(w.shape[0], -1)
    num = _polyval(_numerator_power(w), t)
    sig = _polyval(_sigma_power(w), t)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.sum(num**2 / sig**3 * weights, axis=1)


def _bending_energy(w: ComplexArray) -> FloatArray:
    """Integral of kappa^2 ds = integral of N^2 / sigma^3 dt (graded Gauss-Legendre)."""
    kernels = compiled_kernels()
    if kernels is not None:
        return kernels.bending_energy(_c(w))
    zeros = _w_zeros(w)
    centre = np.clip(zeros.real, 0.0, 1.0)
    delta = np.abs(zeros - centre)
    # Grade until the panel width delta * 2^j reaches the uniform panel width 1/8.
    with np.errstate(divide="ignore"):
        need = np.ceil(np.log2(0.125 / np.maximum(np.min(delta, axis=1), 1e-300))) + 2
    levels = np.clip(need, 0, _MAX_LEVELS).astype(int)
    energy = np.empty(w.shape[0])
    for n_levels in np.unique(levels):
        rows = np.flatnonzero(levels == n_levels)
        energy[rows] = _graded_energy(w[rows], centre[rows], delta[rows], int(n_levels))
    return np.where(np.isfinite(energy), energy, np.inf)


def _end_curvatures(w: ComplexArray) -> FloatArray:
    """Signed curvature at t = 0 and t = 1, shape (B, 2)."""
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    k0 = 4.0 * (np.conj(w0) * w1).imag / np.abs(w0) ** 4
    k1 = 4.0 * (np.conj(w1) * w2).imag / np.abs(w2) ** 4
    return np.stack([k0, k1], axis=1)


def _curvature_extremum_candidates(w: ComplexArray) -> FloatArray:
    """Parameters (B, 7) that contain every maximiser of |kappa| on [0, 1].

    kappa' = (N' sigma - 2 N sigma') / sigma^3, so interior extrema are real roots of the quintic
    Q = N' sigma - 2 N sigma'. All roots come from companion-matrix eigenvalues, grouped by the
    numerical degree of Q (a loop over at most six degrees, never over curves); their real parts
    are clipped into [0, 1]. Extra candidates are harmless because kappa is evaluated at each, and
    a root off by e (from a multiple root) moves the maximum only by O(e^2).
    """
    n_pow = _numerator_power(w)
    s_pow = _sigma_power(w)
    q = _polymul(_polyder(n_pow), s_pow) - 2.0 * _polymul(n_pow, _polyder(s_pow))  # (B, 6)
    # Q scales like |w|^4: compare its coefficients with that scale to find its degree.
    ref = np.max(np.abs(w), axis=1) ** 4
    ref = np.where(ref > 0.0, ref, 1.0)
    qn = q / ref[:, None]
    significant = np.abs(qn) > _DEGREE_TOL
    degree = np.where(significant.any(axis=1), 5 - np.argmax(significant[:, ::-1], axis=1), 0)
    cand = np.zeros((w.shape[0], 7))
    cand[:, 1] = 1.0
    for d in range(1, 6):
        rows = np.flatnonzero(degree == d)
        if rows.size == 0:
            continue
        monic = qn[rows, :d] / qn[rows, d : d + 1]
        companion = np.zeros((rows.size, d, d))
        companion[:, np.arange(1, d), np.arange(d - 1)] = 1.0
        companion[:, :, -1] = -monic
        roots = np.linalg.eigvals(companion)
        cand[rows[:, None], 2 + np.arange(d)[None, :]] = np.clip(roots.real, 0.0, 1.0)
    return cand


def _max_abs_curvature(w: ComplexArray) -> tuple[FloatArray, FloatArray]:
    """Maximum |kappa| over [0, 1] and the parameter where it occurs, each (B,)."""
    kernels = compiled_kernels()
    if kernels is not None:
        return kernels.max_abs_curvature(_c(w))
    cand = _curvature_extremum_candidates(w)
    kabs = np.abs(_curvature_at(w, cand))
    idx = np.argmax(kabs, axis=1)
    rows = np.arange(w.shape[0])
    return kabs[rows, idx], cand[rows, idx]


def _arc_length_power(w: ComplexArray) -> FloatArray:
    """Power coefficients (B, 6) of s(t) = integral_0^t sigma."""
    s = _sigma_power(w)
    return np.concatenate([np.zeros((w.shape[0], 1)), s / np.arange(1, 6)], axis=1)


def _parameter_at_length(w: ComplexArray, s: FloatArray) -> FloatArray:
    """Invert the monotone arc length: t (B, n) with s(t) = s, by safeguarded Newton."""
    s_pow = _arc_length_power(w)
    sig_pow = _sigma_power(w)
    total = s_pow.sum(axis=1)[:, None]
    target = np.clip(s, 0.0, total)
    lo = np.zeros_like(target)
    hi = np.ones_like(target)
    t = target / np.where(total > 0.0, total, 1.0)
    tol = 1e-14 * np.maximum(total, 1.0)
    for _ in range(100):
        f = _polyval(s_pow, t) - target
        lo = np.where(f < 0.0, t, lo)
        hi = np.where(f > 0.0, t, hi)
        done = np.abs(f) <= tol
        if np.all(done):
            break
        sig = _polyval(sig_pow, t)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = t - f / sig
        inside = np.isfinite(step) & (step > lo) & (step < hi)
        t = np.where(done, t, np.where(inside, step, 0.5 * (lo + hi)))
    return t


def _as_complex_points(p: ArrayLike, name: str) -> ComplexArray:
    arr = np.asarray(p, dtype=float)
    if arr.shape[-1:] != (2,):
        raise ValueError(f"{name} must have shape (2,) or (B, 2), got {arr.shape}")
    return arr[..., 0] + 1j * arr[..., 1]


def _hermite_inputs(
    p0: ArrayLike,
    theta0: ArrayLike,
    h0: ArrayLike,
    p1: ArrayLike,
    theta1: ArrayLike,
    h1: ArrayLike,
) -> tuple[ComplexArray, ComplexArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Validated, broadcast Hermite data: complex z0, z1 and real theta0, theta1, h0, h1 (B,)."""
    z0 = _as_complex_points(p0, "p0")
    z1 = _as_complex_points(p1, "p1")
    z0, z1, th0, th1, m0, m1 = np.broadcast_arrays(
        z0, z1, *(np.asarray(v, dtype=float) for v in (theta0, theta1, h0, h1))
    )
    if z0.ndim > 1:
        raise ValueError("hermite_batch takes scalars or 1-D batches (points of shape (B, 2))")
    z0, z1, th0, th1, m0, m1 = (np.atleast_1d(v) for v in (z0, z1, th0, th1, m0, m1))
    values = [z0.real, z0.imag, z1.real, z1.imag, th0, th1, m0, m1]
    if not all(np.all(np.isfinite(v)) for v in values):
        raise ValueError("Hermite data must be finite")
    if np.any(m0 <= 0.0) or np.any(m1 <= 0.0):
        raise ValueError("PH Hermite moduli h0 and h1 must be > 0")
    return _c(z0), _c(z1), _f(th0), _f(th1), _f(m0), _f(m1)


def _hermite_branches(
    p0: ArrayLike,
    theta0: ArrayLike,
    h0: ArrayLike,
    p1: ArrayLike,
    theta1: ArrayLike,
    h1: ArrayLike,
) -> tuple[ComplexArray, ComplexArray]:
    """All four Hermite solutions: w of shape (B, 4, 3) and start points (B,)."""
    z0, z1, th0, th1, m0, m1 = _hermite_inputs(p0, theta0, h0, p1, theta1, h1)
    return _branches_of(z0, z1, th0, th1, m0, m1), z0


def _branches_of(
    z0: ComplexArray, z1: ComplexArray, th0: FloatArray, th1: FloatArray, m0: FloatArray,
    m1: FloatArray,
) -> ComplexArray:
    """The four Hermite solutions (B, 4, 3) of validated data (module doc)."""
    kernels = compiled_kernels()
    if kernels is not None:
        return kernels.hermite_branches(z0, z1, th0, th1, m0, m1)
    # Chord frame: p0 at the origin, chord along +x, unit chord length (well scaled in metres).
    chord = z1 - z0
    dist = np.abs(chord)
    degenerate = dist <= 1e-12 * np.maximum(1.0, np.abs(z0))
    scale = np.where(degenerate, 0.5 * (m0 + m1), dist)
    phi = np.where(degenerate, 0.0, np.angle(chord))
    delta = np.where(degenerate, 0.0, 1.0) + 0j
    alpha0 = wrap_angle(th0 - phi)
    alpha1 = wrap_angle(th1 - phi)
    w0 = np.sqrt(m0 / scale) * np.exp(0.5j * alpha0)
    w2_plus = np.sqrt(m1 / scale) * np.exp(0.5j * alpha1)
    branches = []
    for w2 in (w2_plus, -w2_plus):
        root = np.sqrt(120.0 * delta - 15.0 * (w0 * w0 + w2 * w2) + 10.0 * w0 * w2)
        for sign in (1.0, -1.0):
            w1 = 0.25 * (-3.0 * (w0 + w2) + sign * root)
            branches.append(np.stack([w0, w1, w2], axis=1))
    # Back to the world frame: r' scales by scale * e^{i phi}, so w by sqrt(scale) e^{i phi / 2}.
    factor = np.sqrt(scale) * np.exp(0.5j * phi)
    return np.stack(branches, axis=1) * factor[:, None, None]


# ----------------------------------------------------------------------------------------------
# Single curve
# ----------------------------------------------------------------------------------------------


def _as_t(t: ArrayLike) -> tuple[FloatArray, bool]:
    arr = np.asarray(t, dtype=float)
    return np.atleast_1d(arr).ravel()[None, :], arr.ndim == 0


@dataclass(frozen=True)
class PHQuintic:
    """A planar PH quintic r(t), t in [0, 1], with r'(t) = w(t)^2.

    Fields are complex numbers: the Bernstein coefficients w0, w1, w2 of w and the start point
    p0 = x0 + i y0. Vectorised methods take t as a float or array and return arrays of shape (n, 2)
    for points (or (2,) for a scalar t) and (n,) for scalar functions.
    """

    w0: complex
    w1: complex
    w2: complex
    p0: complex

    def __post_init__(self) -> None:
        for name in ("w0", "w1", "w2", "p0"):
            value = complex(getattr(self, name))
            if not (math.isfinite(value.real) and math.isfinite(value.imag)):
                raise ValueError(f"PHQuintic.{name} must be finite")
            object.__setattr__(self, name, value)
        if self.w0 == 0 or self.w2 == 0:
            raise ValueError("PHQuintic needs non-zero end derivatives (w0, w2 != 0)")

    @cached_property
    def _w(self) -> ComplexArray:
        return np.array([[self.w0, self.w1, self.w2]], dtype=complex)

    @cached_property
    def control_points(self) -> FloatArray:
        """Bezier control points, shape (6, 2)."""
        return _control_points(self._w, np.array([self.p0]))[0]

    def _scalar(self, values: FloatArray, scalar: bool) -> Any:
        return float(values[0, 0]) if scalar else values[0]

    def point(self, t: ArrayLike) -> FloatArray:
        tt, scalar = _as_t(t)
        pts = _points_at(self._w, np.array([self.p0]), tt)[0]
        return pts[0] if scalar else pts

    def derivative(self, t: ArrayLike) -> FloatArray:
        tt, scalar = _as_t(t)
        wt, _ = _w_at(self._w, tt)
        d = (wt * wt)[0]
        out = np.stack([d.real, d.imag], axis=-1)
        return out[0] if scalar else out

    def second_derivative(self, t: ArrayLike) -> FloatArray:
        tt, scalar = _as_t(t)
        wt, dwt = _w_at(self._w, tt)
        d = (2.0 * wt * dwt)[0]
        out = np.stack([d.real, d.imag], axis=-1)
        return out[0] if scalar else out

    def speed(self, t: ArrayLike) -> Any:
        """Parametric speed sigma(t) = |r'(t)| = |w(t)|^2 (a polynomial)."""
        tt, scalar = _as_t(t)
        return self._scalar(_polyval(_sigma_power(self._w), tt), scalar)

    def sigma_coefficients(self) -> FloatArray:
        """Power-basis coefficients of sigma(t), ascending degree (5,)."""
        return _sigma_power(self._w)[0]

    def curvature(self, t: ArrayLike) -> Any:
        """Signed curvature 2 Im(conj(w) w') / |w|^4 (positive = turning left)."""
        tt, scalar = _as_t(t)
        return self._scalar(_curvature_at(self._w, tt), scalar)

    def length(self) -> float:
        return float(_lengths(self._w)[0])

    def arc_length(self, t: ArrayLike) -> Any:
        """Exact arc length from t = 0 (a quintic polynomial in t)."""
        tt, scalar = _as_t(t)
        return self._scalar(_polyval(_arc_length_power(self._w), tt), scalar)

    def parameter_at_length(self, s: ArrayLike) -> Any:
        """Parameter t with arc_length(t) = s; s is clipped to [0, length]."""
        ss, scalar = _as_t(s)
        return self._scalar(_parameter_at_length(self._w, ss), scalar)

    def max_curvature(self) -> float:
        """Exact maximum of |kappa| over [0, 1] (roots of d kappa / dt plus the ends)."""
        return float(_max_abs_curvature(self._w)[0][0])

    def max_curvature_parameter(self) -> float:
        """Parameter t at which |kappa| is largest."""
        return float(_max_abs_curvature(self._w)[1][0])

    def bending_energy(self) -> float:
        """Integral of kappa^2 ds (Gauss-Legendre graded towards the peaks of the integrand)."""
        return float(_bending_energy(self._w)[0])

    def sample(self, n: int) -> FloatArray:
        """n points (n, 2) at uniform parameter values, both ends included."""
        if n < 2:
            raise ValueError("sample needs n >= 2")
        return self.point(np.linspace(0.0, 1.0, n))

    def _arclength_grid(self, ds: float) -> FloatArray:
        if not ds > 0.0:
            raise ValueError("ds must be > 0")
        total = self.length()
        n = max(2, math.ceil(total / ds) + 1)
        return np.linspace(0.0, total, n)

    def sample_by_arclength(
        self, ds: float, return_lengths: bool = False
    ) -> FloatArray | tuple[FloatArray, FloatArray]:
        """Points spaced equally by arc length, spacing <= ds, both ends included.

        With `return_lengths` also returns the arc-length value of each point.
        """
        s = self._arclength_grid(ds)
        pts = self.point(self.parameter_at_length(s))
        return (pts, s) if return_lengths else pts

    @property
    def start_point(self) -> FloatArray:
        return np.array([self.p0.real, self.p0.imag])

    @property
    def end_point(self) -> FloatArray:
        return self.control_points[5].copy()

    @property
    def start_heading(self) -> float:
        """Tangent direction at t = 0, in (-pi, pi]."""
        return float(np.angle(self.w0 * self.w0))

    @property
    def end_heading(self) -> float:
        """Tangent direction at t = 1, in (-pi, pi]."""
        return float(np.angle(self.w2 * self.w2))

    @property
    def start_modulus(self) -> float:
        """|r'(0)|, the Hermite modulus h0."""
        return abs(self.w0) ** 2

    @property
    def end_modulus(self) -> float:
        """|r'(1)|, the Hermite modulus h1."""
        return abs(self.w2) ** 2

    def curvature_at_ends(self) -> tuple[float, float]:
        k = _end_curvatures(self._w)[0]
        return float(k[0]), float(k[1])

    def to_list(self) -> list[list[float]]:
        """The six Bezier control points as [[x, y], ...] (JSON friendly)."""
        return self.control_points.tolist()

    @classmethod
    def from_control_points(cls, points: ArrayLike, rtol: float = 1e-8) -> PHQuintic:
        """Recover the curve from its 6 Bezier control points.

        With c_k = 5 (P_{k+1} - P_k): w0 = sqrt(c0), w1 = c1 / w0 and w2 = (3 c2 - 2 w1^2) / w0
        (the overall sign of w is immaterial). The remaining relations c3 = w1 w2 and c4 = w2^2
        are checked: a ValueError is raised when the points are not those of a PH quintic.
        """
        pts = np.asarray(points, dtype=float)
        if pts.shape != (6, 2) or not np.all(np.isfinite(pts)):
            raise ValueError(f"a PH quintic needs 6 finite control points (6, 2), got {pts.shape}")
        z = pts[:, 0] + 1j * pts[:, 1]
        c = 5.0 * np.diff(z)
        if c[0] == 0:
            raise ValueError("PH quintic control points must have P1 != P0")
        w0 = np.sqrt(c[0])
        w1 = c[1] / w0
        w2 = (3.0 * c[2] - 2.0 * w1 * w1) / w0
        scale = np.max(np.abs(c))
        residual = max(abs(c[3] - w1 * w2), abs(c[4] - w2 * w2))
        if residual > rtol * scale:
            raise ValueError("control points do not form a Pythagorean-hodograph quintic")
        return cls(complex(w0), complex(w1), complex(w2), complex(z[0]))


def hermite_all(
    p0: ArrayLike,
    theta0: float,
    h0: float,
    p1: ArrayLike,
    theta1: float,
    h1: float,
) -> list[PHQuintic]:
    """The four PH quintics interpolating the Hermite data, in branch order 0..3 (module doc)."""
    w, z0 = _hermite_branches(p0, theta0, h0, p1, theta1, h1)
    if w.shape[0] != 1:
        raise ValueError("hermite_all takes one set of Hermite data; use hermite_batch")
    return [PHQuintic(*w[0, k], z0[0]) for k in range(4)]


def hermite(
    p0: ArrayLike,
    theta0: float,
    h0: float,
    p1: ArrayLike,
    theta1: float,
    h1: float,
    branch: int | None = None,
) -> PHQuintic:
    """PH quintic with r(0)=p0, r'(0)=h0 e^{i theta0}, r(1)=p1, r'(1)=h1 e^{i theta1}.

    `branch=None` picks the solution of least bending energy; 0..3 picks a labelled branch.
    """
    batch = hermite_batch(p0, theta0, h0, p1, theta1, h1, branch=branch)
    if len(batch) != 1:
        raise ValueError("hermite takes one set of Hermite data; use hermite_batch")
    return batch.curve(0)


# ----------------------------------------------------------------------------------------------
# Batches
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PHBatch:
    """B PH quintics as arrays: `w` (B, 3) complex, `p0` (B,) complex, `branch` (B,) int.

    Derived arrays are computed once on first access. `max_curvature` is exact (roots of the
    curvature derivative, as in `PHQuintic.max_curvature`), not sampled.
    """

    w: ComplexArray
    p0: ComplexArray
    branch: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.w.shape[0])

    @cached_property
    def control_points(self) -> FloatArray:
        """(B, 6, 2)."""
        return _control_points(self.w, self.p0)

    @cached_property
    def lengths(self) -> FloatArray:
        """(B,), closed form."""
        return _lengths(self.w)

    @cached_property
    def max_curvature(self) -> FloatArray:
        """(B,) exact maximum |kappa| per curve."""
        return _max_abs_curvature(self.w)[0]

    @cached_property
    def bending_energy(self) -> FloatArray:
        """(B,) integral of kappa^2 ds (inf for a curve with a cusp)."""
        return _bending_energy(self.w)

    @cached_property
    def end_curvatures(self) -> FloatArray:
        """(B, 2) signed curvature at t = 0 and t = 1."""
        return _end_curvatures(self.w)

    @cached_property
    def start_heading(self) -> FloatArray:
        return np.angle(self.w[:, 0] ** 2)

    @cached_property
    def end_heading(self) -> FloatArray:
        return np.angle(self.w[:, 2] ** 2)

    def _grid(self, t: ArrayLike) -> FloatArray:
        tt = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        return np.broadcast_to(tt, (len(self), tt.size))

    def points(self, t: ArrayLike) -> FloatArray:
        """Points (B, n, 2) at the common parameter values t (n,)."""
        return _points_at(self.w, self.p0, self._grid(t))

    def curvature(self, t: ArrayLike) -> FloatArray:
        """Signed curvature (B, n) at parameter values t (n,)."""
        return _curvature_at(self.w, self._grid(t))

    def speed(self, t: ArrayLike) -> FloatArray:
        """sigma (B, n) at parameter values t (n,)."""
        return _polyval(_sigma_power(self.w), self._grid(t))

    def points_at_fractions(self, u: ArrayLike) -> FloatArray:
        """Points (B, n, 2) at arc lengths u * length for fractions u (n,) in [0, 1].

        With u = linspace(0, 1, n) the points of curve b are spaced lengths[b] / (n - 1) apart
        along the curve: the dense, arc-length-uniform sampling obstacle checks need.
        """
        s = self._grid(u) * self.lengths[:, None]
        return _points_at(self.w, self.p0, _parameter_at_length(self.w, s))

    def curve(self, i: int) -> PHQuintic:
        return PHQuintic(*self.w[i], self.p0[i])


def hermite_batch(
    p0: ArrayLike,
    theta0: ArrayLike,
    h0: ArrayLike,
    p1: ArrayLike,
    theta1: ArrayLike,
    h1: ArrayLike,
    branch: int | None = None,
) -> PHBatch:
    """Hermite PH quintics for broadcast arrays of data: points (B, 2) or (2,), the rest (B,).

    Per curve, the branch of least bending energy is chosen (or the given `branch` for all).
    """
    if branch is not None and branch not in (0, 1, 2, 3):
        raise ValueError(f"branch must be None or 0..3, got {branch!r}")
    z0, z1, th0, th1, m0, m1 = _hermite_inputs(p0, theta0, h0, p1, theta1, h1)
    kernels = compiled_kernels()
    if kernels is not None and branch is None:
        w, chosen, energy = kernels.hermite_least_energy(z0, z1, th0, th1, m0, m1, True)
        batch = PHBatch(w, z0, chosen)
        batch.__dict__["bending_energy"] = energy
        return batch
    w_all = _branches_of(z0, z1, th0, th1, m0, m1)
    n = w_all.shape[0]
    if branch is None:
        energies = _bending_energy(w_all.reshape(-1, 3)).reshape(n, 4)
        chosen = np.argmin(energies, axis=1)
        w = w_all[np.arange(n), chosen]
        batch = PHBatch(w, z0, chosen)
        # The chosen energies are already known: store them instead of recomputing.
        batch.__dict__["bending_energy"] = energies[np.arange(n), chosen]
        return batch
    return PHBatch(w_all[:, branch], z0, np.full(n, branch))


# ----------------------------------------------------------------------------------------------
# Swarm fitness kernels (the PSO's inner loop: no input checks)
# ----------------------------------------------------------------------------------------------

_GL16_X, _GL16_W = np.polynomial.legendre.leggauss(16)
_GL16_T = 0.5 * (_GL16_X + 1.0)
_GL16_W = 0.5 * _GL16_W


def least_energy_hermite(
    z0: ComplexArray, z1: ComplexArray, theta0: FloatArray, h0: FloatArray,
    theta1: FloatArray, h1: FloatArray,
) -> tuple[ComplexArray, FloatArray]:
    """Per segment (complex end points z0, z1, headings, moduli, each (B,); moduli > 0) the
    Hermite solution of least bending energy by 16-node Gauss-Legendre - enough to rank the
    four branches, and cheap enough for a swarm: w (B, 3) and that energy (B,)."""
    kernels = compiled_kernels()
    if kernels is not None:
        w, _, energy = kernels.hermite_least_energy(
            _c(z0), _c(z1), _f(theta0), _f(theta1), _f(h0), _f(h1), False
        )
        return w, energy
    p0 = np.column_stack([z0.real, z0.imag])
    p1 = np.column_stack([z1.real, z1.imag])
    args = (p0, theta0, h0, p1, theta1, h1)
    # Branches 1 and 3 differ from 0 and 2 only in the sign of the root in w1, and
    # w1 + w1' = -3 (w0 + w2) / 2 (module doc): two Hermite calls give four.
    w_all = np.empty((len(p0), 4, 3), dtype=complex)
    for b in (0, 2):
        w = hermite_batch(*args, branch=b).w
        w_all[:, b] = w
        w_all[:, b + 1] = w
        w_all[:, b + 1, 1] = -1.5 * (w[:, 0] + w[:, 2]) - w[:, 1]
    energy = _quick_energy(w_all.reshape(-1, 3)).reshape(-1, 4)
    choice = np.argmin(energy, axis=1)
    rows = np.arange(len(choice))
    return w_all[rows, choice], energy[rows, choice]


def _quick_energy(w: ComplexArray) -> FloatArray:
    sig = _polyval(_sigma_power(w), np.broadcast_to(_GL16_T, (w.shape[0], _GL16_T.size)))
    num = _polyval(_numerator_power(w), np.broadcast_to(_GL16_T, (w.shape[0], _GL16_T.size)))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        energy = np.sum(num**2 / sig**3 * _GL16_W, axis=1)
    return np.where(np.isfinite(energy), energy, np.inf)


# Relative growth of the keep-outs' bounding boxes in the clearance kernel (KeepOuts).
BOX_GROWTH = 1e-9


@dataclass(frozen=True)
class KeepOuts:
    """Keep-out regions as flat arrays for the clearance kernel.

    Per keep-out k: its bounding box ``boxes[k]`` (xmin, ymin, xmax, ymax; grown by a relative
    BOX_GROWTH, so a segment ending on its edge meets it whatever the rounding) and either a
    disc (``kinds[k] == 0``, ``circles[k]`` = cx, cy, r; exact signed distance) or a convex piece
    (``kinds[k] == 1``, rows ``planes[plane_start[k]:plane_start[k + 1]]`` = ax, ay, b of
    A x <= b with unit normals; max(A x - b) is a lower bound on the distance outside).
    """

    boxes: FloatArray
    kinds: NDArray[np.int64]
    circles: FloatArray
    planes: FloatArray
    plane_start: NDArray[np.int64]

    @classmethod
    def from_world(cls, world: Any) -> KeepOuts:
        """From ``World.keep_out_constraints()``; a convex piece takes its polygon's box."""
        keep = world.keep_out_constraints()
        boxes, kinds, circles, planes, start = [], [], [], [np.zeros((0, 3))], [0]
        for k in keep:
            if hasattr(k, "radius"):
                cx, cy, r = float(k.center[0]), float(k.center[1]), float(k.radius)
                boxes.append((cx - r, cy - r, cx + r, cy + r))
                kinds.append(0)
                circles.append((cx, cy, r))
                start.append(start[-1])
            else:
                boxes.append(tuple(world.inflated_shapes[k.obstacle].bounds))
                kinds.append(1)
                circles.append((0.0, 0.0, 0.0))
                planes.append(np.column_stack([k.A, k.b]))
                start.append(start[-1] + len(k.b))
        box = np.array(boxes, dtype=float).reshape(-1, 4)
        # Waypoints lie on inflated obstacles' corners, so segments end on box edges: whether
        # the boxes touch would be decided by the last bit of the end control point (which
        # differs between the backends, and between CPUs for numpy). Grown boxes include the
        # obstacle at such ties whatever the rounding; an extra box hit costs only a check.
        pad = BOX_GROWTH * np.abs(box).max(axis=1, initial=1.0)
        box += pad[:, None] * np.array([-1.0, -1.0, 1.0, 1.0])
        return cls(box, np.array(kinds, dtype=np.int64),
                   np.array(circles, dtype=float).reshape(-1, 3),
                   np.ascontiguousarray(np.concatenate(planes)), np.array(start, dtype=np.int64))


@dataclass(frozen=True)
class SegmentSamples:
    """Per segment (B,): ``length`` (exact, as the arc length at the last sample),
    ``max_curvature`` (max |kappa| at the samples, or exact), the summed deficits of the
    clearance rule against the keep-outs (``clearance_deficit``) and the region walls
    (``region_deficit``), and ``end_curvatures`` (B, 2), signed."""

    length: FloatArray
    max_curvature: FloatArray
    clearance_deficit: FloatArray
    region_deficit: FloatArray
    end_curvatures: FloatArray


def sample_segments(
    w: ComplexArray, z0: ComplexArray, samples: int, keep_outs: KeepOuts,
    region: tuple[float, float, float, float] | None, exact: bool = False,
) -> SegmentSamples:
    """The clearance rule and curvature of PH segments at ``samples + 1`` uniform parameters.

    For neighbouring samples with clearances c_j, c_{j+1} and exact arc length delta_j between
    them, c_j + c_{j+1} >= delta_j proves the arc clear (clearance is 1-Lipschitz in arc
    length); the deficits max(delta_j - c_j - c_{j+1}, 0) are summed. A keep-out whose box
    misses the segment's control-point box is skipped (convex-hull property); the walls are
    checked only for segments whose control-point box leaves the region.
    """
    t = np.linspace(0.0, 1.0, samples + 1)
    kernels = compiled_kernels()
    if kernels is not None:
        out = kernels.sample_segments(
            _c(w), _c(z0), t, exact, keep_outs.boxes, keep_outs.kinds, keep_outs.circles,
            keep_outs.planes, keep_outs.plane_start,
            np.array(region if region is not None else (), dtype=float),
        )
        return SegmentSamples(out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 4:6])
    a0, a1, a2 = (a[:, None] for a in _power_w(w))
    sig_c, num_c = _sigma_power(w), _numerator_power(w)
    grid = np.broadcast_to(t, (w.shape[0], t.size))
    sig = _polyval(sig_c, grid)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.abs(_polyval(num_c, grid)) / sig**2
    kappa = np.where(np.isfinite(kappa), kappa, np.inf)
    # Exact points and arc lengths at the samples from the power forms of r and s.
    b0, b1, b2, b3, b4 = a0 * a0, 2 * a0 * a1, a1 * a1 + 2 * a0 * a2, 2 * a1 * a2, a2 * a2
    pts = z0[:, None] + t * (b0 + t * (b1 / 2 + t * (b2 / 3 + t * (b3 / 4 + t * b4 / 5))))
    arc = t * _polyval(sig_c / np.arange(1, 6), grid)
    lo_box, hi_box = _control_box(w, z0)
    clear = _keep_out_clearance(pts, lo_box, hi_box, keep_outs)
    deficit = np.maximum(np.diff(arc, axis=1) - clear[:, 1:] - clear[:, :-1], 0.0)
    walls = np.zeros((pts.shape[0], pts.shape[1] - 1))
    if region is not None:
        xmin, ymin, xmax, ymax = region
        rows = np.flatnonzero((lo_box.real < xmin) | (hi_box.real > xmax)
                              | (lo_box.imag < ymin) | (hi_box.imag > ymax))
        x, y = pts[rows].real, pts[rows].imag
        inside = np.minimum(np.minimum(x - xmin, xmax - x), np.minimum(y - ymin, ymax - y))
        walls[rows] = np.maximum(np.diff(arc[rows], axis=1) - inside[:, 1:] - inside[:, :-1],
                                 0.0)
    kmax = _max_abs_curvature(w)[0] if exact else kappa.max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ends = _end_curvatures(w)
    return SegmentSamples(arc[:, -1], kmax, deficit.sum(axis=1), walls.sum(axis=1), ends)


def _control_box(w: ComplexArray, z0: ComplexArray) -> tuple[ComplexArray, ComplexArray]:
    """Corners (min, max as complex x + iy) of the control points' bounding boxes, (B,)."""
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    steps = np.stack([w0 * w0, w0 * w1, (2.0 * w1 * w1 + w0 * w2) / 3.0, w1 * w2, w2 * w2],
                     axis=1) / 5.0
    cp = np.concatenate([z0[:, None], z0[:, None] + np.cumsum(steps, axis=1)], axis=1)
    return (cp.real.min(axis=1) + 1j * cp.imag.min(axis=1),
            cp.real.max(axis=1) + 1j * cp.imag.max(axis=1))


def _keep_out_clearance(pts: ComplexArray, lo_box: ComplexArray, hi_box: ComplexArray,
                        keep_outs: KeepOuts) -> FloatArray:
    """Signed distance lower bound (B, n) to the keep-outs (inf when none is near)."""
    out = np.full(pts.shape, np.inf)
    for k, (bx0, by0, bx1, by1) in enumerate(keep_outs.boxes):
        rows = np.flatnonzero((lo_box.real <= bx1) & (hi_box.real >= bx0)
                              & (lo_box.imag <= by1) & (hi_box.imag >= by0))
        if rows.size == 0:
            continue
        near = pts[rows]
        if keep_outs.kinds[k] == 0:
            cx, cy, r = keep_outs.circles[k]
            sep = np.abs(near - complex(cx, cy)) - r
        else:
            x, y = near.real, near.imag
            sep = np.full(near.shape, -np.inf)
            lo, hi = keep_outs.plane_start[k], keep_outs.plane_start[k + 1]
            for ax, ay, b in keep_outs.planes[lo:hi]:
                sep = np.maximum(sep, ax * x + ay * y - b)
        out[rows] = np.minimum(out[rows], sep)
    return out


# ----------------------------------------------------------------------------------------------
# Paths
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PHPath:
    """PH quintics joined end to start with a continuous tangent direction.

    Joins are checked on construction: position within JOIN_POSITION_TOL (relative to the path's
    size, min 1 m) and heading within JOIN_HEADING_TOL radians. Curvature need not be continuous;
    `curvature_jumps()` reports it.
    """

    segments: tuple[PHQuintic, ...]

    JOIN_POSITION_TOL = 1e-7
    JOIN_HEADING_TOL = 1e-7

    def __post_init__(self) -> None:
        segs = tuple(self.segments)
        if not segs or not all(isinstance(s, PHQuintic) for s in segs):
            raise ValueError("PHPath needs at least one PHQuintic segment")
        object.__setattr__(self, "segments", segs)
        size = max(1.0, max(float(np.max(np.abs(s.control_points))) for s in segs))
        for i, (a, b) in enumerate(itertools.pairwise(segs)):
            gap = float(np.hypot(*(a.end_point - b.start_point)))
            if gap > self.JOIN_POSITION_TOL * size:
                raise ValueError(f"PHPath segments {i} and {i + 1} do not meet (gap {gap:.3g} m)")
            turn = abs(float(wrap_angle(b.start_heading - a.end_heading)))
            if turn > self.JOIN_HEADING_TOL:
                raise ValueError(
                    f"PHPath heading jumps by {turn:.3g} rad between segments {i} and {i + 1}"
                )

    @cached_property
    def _lengths(self) -> FloatArray:
        return np.array([s.length() for s in self.segments])

    @cached_property
    def _offsets(self) -> FloatArray:
        """Arc length at the start of each segment, plus the total, (n_segments + 1,)."""
        return np.concatenate([[0.0], np.cumsum(self._lengths)])

    def __len__(self) -> int:
        return len(self.segments)

    def segment_lengths(self) -> FloatArray:
        return self._lengths.copy()

    def length(self) -> float:
        return float(self._offsets[-1])

    def max_curvature(self) -> float:
        return max(s.max_curvature() for s in self.segments)

    def bending_energy(self) -> float:
        return float(sum(s.bending_energy() for s in self.segments))

    def curvature_jumps(self) -> FloatArray:
        """|kappa_end(i) - kappa_start(i + 1)| at each join, (n_segments - 1,)."""
        ends = np.array([s.curvature_at_ends() for s in self.segments])
        return np.abs(ends[1:, 0] - ends[:-1, 1])

    def heading_jumps(self) -> FloatArray:
        """Absolute wrapped heading change at each join, (n_segments - 1,)."""
        a = np.array([s.end_heading for s in self.segments[:-1]])
        b = np.array([s.start_heading for s in self.segments[1:]])
        return np.abs(wrap_angle(b - a))

    def sample(self, n_per_segment: int) -> FloatArray:
        """n_per_segment uniform-parameter points per segment, joins not repeated."""
        parts = [s.sample(n_per_segment) for s in self.segments]
        return np.concatenate([parts[0], *(p[1:] for p in parts[1:])])

    def _locate(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        """Segment index and parameter t for path arc lengths s (clipped to [0, length])."""
        s = np.clip(s, 0.0, self.length())
        idx = np.clip(np.searchsorted(self._offsets, s, side="right") - 1, 0, len(self) - 1)
        t = np.empty_like(s)
        for k, seg in enumerate(self.segments):
            mask = idx == k
            if mask.any():
                t[mask] = seg.parameter_at_length(s[mask] - self._offsets[k])
        return idx, t

    def _eval(self, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        idx, t = self._locate(s)
        pts = np.empty((s.size, 2))
        kappa = np.empty(s.size)
        for k, seg in enumerate(self.segments):
            mask = idx == k
            if mask.any():
                pts[mask] = seg.point(t[mask])
                kappa[mask] = seg.curvature(t[mask])
        return pts, kappa

    def _grid(self, ds: float) -> FloatArray:
        if not ds > 0.0:
            raise ValueError("ds must be > 0")
        n = max(2, math.ceil(self.length() / ds) + 1)
        return np.linspace(0.0, self.length(), n)

    def sample_by_arclength(
        self, ds: float, return_lengths: bool = False
    ) -> FloatArray | tuple[FloatArray, FloatArray]:
        """Points (n, 2) equally spaced by arc length (spacing <= ds), both ends included."""
        s = self._grid(ds)
        pts, _ = self._eval(s)
        return (pts, s) if return_lengths else pts

    def curvature_profile(self, ds: float) -> tuple[FloatArray, FloatArray]:
        """(s, kappa): signed curvature by arc length (spacing <= ds), both sides of each join."""
        s = np.unique(np.concatenate([self._grid(ds), self._offsets]))
        _, kappa = self._eval(s)
        # Show curvature jumps: repeat each interior join with the previous segment's end value.
        joins = self._offsets[1:-1]
        if joins.size:
            before = np.array([seg.curvature_at_ends()[1] for seg in self.segments[:-1]])
            pos = np.searchsorted(s, joins)
            s = np.insert(s, pos, joins)
            kappa = np.insert(kappa, pos, before)
        return s, kappa

    def point_at_length(self, s: ArrayLike) -> FloatArray:
        """Point (2,) for scalar s or points (n, 2); s is clipped to [0, length]."""
        arr = np.asarray(s, dtype=float)
        pts, _ = self._eval(np.atleast_1d(arr).ravel())
        return pts[0] if arr.ndim == 0 else pts

    def start_pose(self) -> tuple[float, float, float]:
        first = self.segments[0]
        return first.p0.real, first.p0.imag, first.start_heading

    def end_pose(self) -> tuple[float, float, float]:
        last = self.segments[-1]
        x, y = last.end_point
        return float(x), float(y), last.end_heading

    def to_list(self) -> list[list[list[float]]]:
        """Segments as lists of six [x, y] Bezier control points (JSON friendly)."""
        return [s.to_list() for s in self.segments]

    @classmethod
    def from_list(cls, data: Sequence[ArrayLike]) -> PHPath:
        return cls(tuple(PHQuintic.from_control_points(seg) for seg in data))

    @classmethod
    def concat(cls, *paths: PHPath) -> PHPath:
        """Concatenate paths in order (each must start where the previous ends, same heading)."""
        return cls(tuple(seg for p in paths for seg in p.segments))
