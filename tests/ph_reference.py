"""Frozen plain-numpy reference of the PH kernels, copied from ``geometry/ph.py`` and
``paths/shape.py`` as they were before the compiled backend (commit e7f5c5d).

The fast kernels must reproduce these numbers to 1e-12 relative; keeping a copy here (rather
than comparing the library's numpy backend with itself) makes the tests catch a change to
either backend.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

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


def _wrap_angle(a: ArrayLike) -> FloatArray:
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def _as_complex_points(p: ArrayLike, name: str) -> ComplexArray:
    arr = np.asarray(p, dtype=float)
    if arr.shape[-1:] != (2,):
        raise ValueError(f"{name} must have shape (2,) or (B, 2), got {arr.shape}")
    return arr[..., 0] + 1j * arr[..., 1]


def _hermite_branches(
    p0: ArrayLike,
    theta0: ArrayLike,
    h0: ArrayLike,
    p1: ArrayLike,
    theta1: ArrayLike,
    h1: ArrayLike,
) -> tuple[ComplexArray, ComplexArray]:
    """All four Hermite solutions: w of shape (B, 4, 3) and start points (B,)."""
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

    # Chord frame: p0 at the origin, chord along +x, unit chord length (well scaled in metres).
    chord = z1 - z0
    dist = np.abs(chord)
    degenerate = dist <= 1e-12 * np.maximum(1.0, np.abs(z0))
    scale = np.where(degenerate, 0.5 * (m0 + m1), dist)
    phi = np.where(degenerate, 0.0, np.angle(chord))
    delta = np.where(degenerate, 0.0, 1.0) + 0j
    alpha0 = _wrap_angle(th0 - phi)
    alpha1 = _wrap_angle(th1 - phi)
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
    w = np.stack(branches, axis=1) * factor[:, None, None]
    return w, z0


# ----------------------------------------------------------------------------------------------
# paths/shape.py helpers
# ----------------------------------------------------------------------------------------------

_GL16_X, _GL16_W = np.polynomial.legendre.leggauss(16)
_GL16_T = 0.5 * (_GL16_X + 1.0)
_GL16_W = 0.5 * _GL16_W


def shape_power_form(w: ComplexArray) -> tuple[ComplexArray, ComplexArray, ComplexArray]:
    """w(t) = a0 + a1 t + a2 t^2 from Bernstein w (B, 3); each (B, 1) for broadcasting."""
    w0, w1, w2 = w[:, 0:1], w[:, 1:2], w[:, 2:3]
    return w0, 2.0 * (w1 - w0), w0 - 2.0 * w1 + w2


def shape_sigma_power(a0: ComplexArray, a1: ComplexArray, a2: ComplexArray) -> FloatArray:
    """Ascending power coefficients (..., 5) of sigma = |w|^2 from w = a0 + a1 t + a2 t^2."""
    return np.concatenate([np.abs(a0) ** 2, 2.0 * (np.conj(a0) * a1).real,
                           np.abs(a1) ** 2 + 2.0 * (np.conj(a0) * a2).real,
                           2.0 * (np.conj(a1) * a2).real, np.abs(a2) ** 2], axis=-1)


def shape_numerator_power(a0: ComplexArray, a1: ComplexArray, a2: ComplexArray) -> FloatArray:
    """Ascending power coefficients (..., 3) of N = 2 Im(conj(w) w'); kappa = N / sigma^2."""
    return np.concatenate([2.0 * (np.conj(a0) * a1).imag, 4.0 * (np.conj(a0) * a2).imag,
                           2.0 * (np.conj(a1) * a2).imag], axis=-1)


def shape_horner(coeffs: FloatArray, t: FloatArray) -> FloatArray:
    """Evaluate ascending coefficients (B, k) at the common parameters t (n,): (B, n)."""
    out = np.broadcast_to(coeffs[:, -1:], (coeffs.shape[0], t.size)).copy()
    for k in range(coeffs.shape[1] - 2, -1, -1):
        out *= t
        out += coeffs[:, k : k + 1]
    return out


def shape_control_box(w: ComplexArray, z0: ComplexArray) -> tuple[ComplexArray, ComplexArray]:
    """Corners (min, max as complex x + iy) of the control points' bounding boxes, (B,)."""
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    steps = np.stack([w0 * w0, w0 * w1, (2.0 * w1 * w1 + w0 * w2) / 3.0, w1 * w2, w2 * w2],
                     axis=1) / 5.0
    cp = np.concatenate([z0[:, None], z0[:, None] + np.cumsum(steps, axis=1)], axis=1)
    return (cp.real.min(axis=1) + 1j * cp.imag.min(axis=1),
            cp.real.max(axis=1) + 1j * cp.imag.max(axis=1))


def shape_quick_energy(w: ComplexArray) -> FloatArray:
    """Bending energy by 16-node Gauss-Legendre: enough to rank the four Hermite branches."""
    a0, a1, a2 = shape_power_form(w)
    sig = shape_horner(shape_sigma_power(a0, a1, a2), _GL16_T)
    num = shape_horner(shape_numerator_power(a0, a1, a2), _GL16_T)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        energy = np.sum(num**2 / sig**3 * _GL16_W, axis=1)
    return np.where(np.isfinite(energy), energy, np.inf)


# ----------------------------------------------------------------------------------------------
# The kernels as the library called them
# ----------------------------------------------------------------------------------------------


def hermite_batch(p0, theta0, h0, p1, theta1, h1, branch=None):
    """(w (B, 3), z0 (B,), branch (B,), energy (B,) or None) as ph.hermite_batch gave them."""
    w_all, z0 = _hermite_branches(p0, theta0, h0, p1, theta1, h1)
    n = w_all.shape[0]
    if branch is None:
        energies = _bending_energy(w_all.reshape(-1, 3)).reshape(n, 4)
        chosen = np.argmin(energies, axis=1)
        return w_all[np.arange(n), chosen], z0, chosen, energies[np.arange(n), chosen]
    return w_all[:, branch], z0, np.full(n, branch), None


def least_energy_hermite(z0, z1, theta0, h0, theta1, h1):
    """shape.LegGroup._curves's branch choice: (w (B, 3), 16-node energy (B,))."""
    p0 = np.column_stack([z0.real, z0.imag])
    p1 = np.column_stack([z1.real, z1.imag])
    args = (p0, theta0, h0, p1, theta1, h1)
    w_all = np.empty((len(p0), 4, 3), dtype=complex)
    for b in (0, 2):
        w = hermite_batch(*args, branch=b)[0]
        w_all[:, b] = w
        w_all[:, b + 1] = w
        w_all[:, b + 1, 1] = -1.5 * (w[:, 0] + w[:, 2]) - w[:, 1]
    energy = shape_quick_energy(w_all.reshape(-1, 3)).reshape(-1, 4)
    choice = np.argmin(energy, axis=1)
    rows = np.arange(len(choice))
    return w_all[rows, choice], energy[rows, choice]


def sample_segments(w, z0, samples, keep_outs, boxes, region, exact=False):
    """shape.LegGroup.evaluate's per-segment numbers: length, max |kappa| (sampled or exact),
    clearance and wall deficits summed per segment, end curvatures (B, 2)."""
    t = np.linspace(0.0, 1.0, samples + 1)
    a0, a1, a2 = shape_power_form(w)
    sig_c, num_c = shape_sigma_power(a0, a1, a2), shape_numerator_power(a0, a1, a2)
    sig = shape_horner(sig_c, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.abs(shape_horner(num_c, t)) / sig**2
    kappa = np.where(np.isfinite(kappa), kappa, np.inf)
    b0, b1, b2, b3, b4 = a0 * a0, 2 * a0 * a1, a1 * a1 + 2 * a0 * a2, 2 * a1 * a2, a2 * a2
    pts = z0.reshape(-1, 1) + t * (b0 + t * (b1 / 2 + t * (b2 / 3 + t * (b3 / 4 + t * b4 / 5))))
    arc = t * shape_horner(sig_c / np.arange(1, 6), t)
    lo_box, hi_box = shape_control_box(w, z0)
    clear = np.full(pts.shape, np.inf)
    for keep, (bx0, by0, bx1, by1) in zip(keep_outs, boxes, strict=True):
        rows = np.flatnonzero((lo_box.real <= bx1) & (hi_box.real >= bx0)
                              & (lo_box.imag <= by1) & (hi_box.imag >= by0))
        if rows.size == 0:
            continue
        near = pts[rows]
        if hasattr(keep, "radius"):
            sep = np.abs(near - complex(keep.center[0], keep.center[1])) - keep.radius
        else:
            x, y = near.real, near.imag
            sep = np.full(near.shape, -np.inf)
            for (ax, ay), b in zip(keep.A, keep.b, strict=True):
                sep = np.maximum(sep, ax * x + ay * y - b)
        clear[rows] = np.minimum(clear[rows], sep)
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
    return arc[:, -1], kmax, deficit.sum(axis=1), walls.sum(axis=1), ends


# ----------------------------------------------------------------------------------------------
# shape.LegGroup.evaluate as it was before the fused compiled kernel (commit 96b39d5)
# ----------------------------------------------------------------------------------------------

_MIN_CHORD = 1e-3


def _unit(z: ComplexArray) -> ComplexArray:
    mag = np.abs(z)
    return np.where(mag > 0.0, z / np.where(mag > 0.0, mag, 1.0), 1.0 + 0j)


def leg_hermite_data(group, x, index):
    """LegGroup.hermite_data: (p0, p1, theta0, theta1, h0, h1), each (P', S_, n_segments)."""
    start = group.start[index][:, None]
    goal = group.goal[index][:, None]
    offsets = x[..., group.offset_slice]
    wp = group.waypoints[index][:, None, :] + offsets * group.outward[index][:, None, :]
    parts = [np.broadcast_to(start, x.shape[:2])[..., None]]
    if group.n_excursion:
        first = wp[..., 0] if group.n_waypoints else np.broadcast_to(goal, x.shape[:2])
        u = x[..., group.excursion_slice.start]
        d = x[..., group.excursion_slice.start + 1]
        chord = first - start
        parts.append((start + u * chord + d * (1j * _unit(chord)))[..., None])
    parts.append(wp)
    parts.append(np.broadcast_to(goal, x.shape[:2])[..., None])
    nodes = np.concatenate(parts, axis=-1)
    chords = np.diff(nodes, axis=-1)
    chord_len = np.maximum(np.abs(chords), _MIN_CHORD * group.r_min[index][:, None, None])
    direction = _unit(chords)
    headings = np.empty(nodes.shape)
    headings[..., 0] = group.theta0[index][:, None]
    if group.n_interior:
        u_in, u_out = direction[..., :-1], direction[..., 1:]
        s = u_in + u_out
        bisector = np.angle(np.where(np.abs(s) > 1e-9, s, 1j * u_in))
        headings[..., 1:-1] = bisector + x[..., group.heading_slice]
    a = x[..., group.arrival_index]
    if group.has_sector:
        lo, hi = group.sector[index, 0][:, None], group.sector[index, 1][:, None]
        headings[..., -1] = lo + a * (hi - lo)
    else:
        headings[..., -1] = np.angle(direction[..., -1]) + a
    ratios = x[..., group.ratio_slice]
    return (nodes[..., :-1], nodes[..., 1:], headings[..., :-1], headings[..., 1:],
            ratios[..., 0::2] * chord_len, ratios[..., 1::2] * chord_len)


def leg_fitness(group, x, index, keep_outs, boxes, region, exact=False,
                penalty=100.0, join_weight=1.0):
    """LegGroup.evaluate's numbers as a dict of (P', S_) arrays."""
    p0, p1, th0, th1, h0, h1 = leg_hermite_data(group, x, index)
    shape = p0.shape
    w, energy_seg = least_energy_hermite(p0.ravel(), p1.ravel(), th0.ravel(), h0.ravel(),
                                         th1.ravel(), h1.ravel())
    seg = sample_segments(w, p0.ravel(), group.samples, keep_outs, boxes, region, exact)
    n_seg = shape[-1]
    length = seg[0].reshape(shape).sum(axis=2)
    energy = energy_seg.reshape(shape).sum(axis=2)
    kmax_curve = seg[1].reshape(shape).max(axis=2)
    kref = group.kmax[index][:, None]
    rref = group.r_min[index][:, None]
    ref = group.ref_length[index][:, None]
    weight = group.weight[index][:, None]
    cost = (weight * (group.length_before[index][:, None] + length) / ref
            + (1.0 - weight) * rref * energy)
    curvature_violation = np.maximum(kmax_curve / kref - 1.0, 0.0)
    clearance_violation = seg[2].reshape(shape).sum(axis=2) / ref
    region_violation = seg[3].reshape(shape).sum(axis=2) / ref
    if n_seg > 1:
        ends = seg[4].reshape(*shape, 2)
        jumps = np.abs(ends[..., 1:, 0] - ends[..., :-1, 1]) / kref[..., None]
        jumps = np.where(np.isfinite(jumps), jumps, 1e6)
        join_jump = jumps.max(axis=2)
        join_penalty = join_weight * np.sum(jumps**2, axis=2)
    else:
        join_jump = np.zeros(shape[:2])
        join_penalty = np.zeros(shape[:2])
    violation = curvature_violation + clearance_violation + region_violation
    violation = np.where(np.isfinite(violation), violation, 1e12)
    feasible = violation <= 0.0
    base = np.where(np.isfinite(cost), cost, 1e12) + join_penalty
    fitness = np.where(feasible, base, penalty * (base + violation))
    arrival = np.angle(w.reshape(*shape, 3)[:, :, -1, 2] ** 2)
    return {"length": length, "energy": energy, "cost": cost, "curvature": kmax_curve,
            "curvature_violation": curvature_violation,
            "clearance_violation": clearance_violation, "region_violation": region_violation,
            "join_jump": join_jump, "join_penalty": join_penalty, "violation": violation,
            "feasible": feasible, "fitness": fitness, "arrival_heading": arrival}
