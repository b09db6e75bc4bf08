"""The numpy twin of the exact curvature maximum against the compiled kernel, bit for bit:
random Hermite curves and every degenerate kind (lines, arcs, zero coefficients, cusps, w = 0,
extreme scales, non-finite w), covering each degree of the extremum polynomial."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from test_kernels import random_data

from missionopt.geometry import _kernels, _twin_curvature, ph
from missionopt.geometry._rules import DEGREE_TOL


def same_bits(got, want) -> None:
    """Equal values, signs (zeros and NaNs included) and raw bits (NaN payloads too)."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
    np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))


def bernstein(a0, a1, a2):
    """w0, w1, w2 of the power form a0 + a1 t + a2 t^2 (rows of the result)."""
    return np.stack([a0, a0 + 0.5 * a1, a0 + a1 + a2], axis=1)


def degenerate_w(rng: np.random.Generator) -> np.ndarray:
    n = 300
    unit = np.exp(1j * rng.uniform(-np.pi, np.pi, n))
    rand = (rng.normal(size=(n, 3)) + 1j * rng.normal(size=(n, 3))) * 10.0
    parts = []
    # Straight lines: w of one direction (constant or varying speed), and ph.hermite's line.
    parts.append(unit[:, None] * np.array([1.0, 1.0, 1.0]) * 7.0)
    parts.append(unit[:, None] * rng.uniform(-3.0, 3.0, (n, 3)))
    line = ph.hermite([0.0, 0.0], 0.0, 100.0, [100.0, 0.0], 0.0, 100.0).control_points
    curves = [ph.PHQuintic.from_control_points(line)]
    # Circular arcs of several radii and turns (constant curvature: Q vanishes).
    for r, turn in ((60.0, np.pi / 2), (5.0, np.pi / 3), (1e3, 0.2), (30.0, -np.pi / 2)):
        end = r * np.array([np.sin(abs(turn)), np.sign(turn) * (1.0 - np.cos(turn))])
        h = r * abs(turn) * 1.5
        curves.append(ph.hermite([0.0, 0.0], 0.0, h, end, turn, h))
    parts.append(np.array([[c.w0, c.w1, c.w2] for c in curves]))
    # Nearly straight and nearly circular: |kappa| is flat to the last bits, so candidates tie.
    tiny = 10.0 ** rng.uniform(-15.0, -3.0, (n, 1))
    parts.append(unit[:, None] * (rng.uniform(0.5, 2.0, (n, 3)) + 1j * tiny * rand.real))
    turn = rng.uniform(0.1, 3.0, n)
    radius = 10.0 ** rng.uniform(0.0, 3.0, n)
    end = radius[:, None] * np.stack([np.sin(turn), 1.0 - np.cos(turn)], axis=1)
    speed = radius * turn * (1.0 + tiny[:, 0] * rng.normal(size=n))
    parts.append(ph.hermite_batch([0.0, 0.0], np.zeros(n), speed, end, turn * (1.0 + tiny[:, 0]),
                                  speed, branch=0).w)
    # Mirror-symmetric (w2 = conj(w0), w1 real: |kappa(t)| = |kappa(1 - t)|): the two maxima
    # tie in some last bits, and the first one found must win.
    parts.append(np.stack([rand[:, 0], rand[:, 1].real + 0j, np.conj(rand[:, 0])], axis=1))
    # One, two or all three coefficients zero.
    for k in range(3):
        z = rand.copy()
        z[:, k] = 0.0
        parts.append(z)
        z = np.zeros_like(rand)
        z[:, k] = rand[:, k]
        parts.append(z)
    parts.append(np.zeros((4, 3), dtype=complex))
    parts.append(np.array([[-0.0j, 0.0, -0.0], [complex(-0.0, -0.0), 0.0, 0.0]]))
    # Cusps: w(t0) = 0 inside [0, 1] and at its ends.
    t0 = np.concatenate([rng.uniform(0.0, 1.0, n - 4), [0.0, 1.0, 0.5, 0.25]])
    p, r = rand[:, 0], rand[:, 1]
    parts.append(bernstein(-t0 * p, p - t0 * r, r))
    # Nearly linear w (a2 small): Q of every degree below 5 after the 1e-12 cut.
    eps = 10.0 ** rng.uniform(-16.0, -1.0, n)
    parts.append(bernstein(rand[:, 0], rand[:, 1], eps * rand[:, 2]))
    parts.append(bernstein(rand[:, 0], rand[:, 1], 0.0 * rand[:, 2]))
    # Huge and tiny scales, and beyond (|w|^4 under- or overflows).
    parts.append(rand * 10.0 ** rng.uniform(-6.0, 6.0, (n, 1)))
    parts.extend(rand[:4] * s for s in (1e-80, 1e-160, 1e-300, 1e80, 1e160))
    # Non-finite coefficients.
    bad = rand[:12].copy()
    bad[np.arange(12), np.arange(12) % 3] = [
        np.inf, -np.inf, np.nan, complex(np.inf, 1.0), complex(1.0, np.nan),
        complex(np.inf, np.inf), 1j * np.inf, complex(np.nan, 0.0), 1e308, -1e308, 1e308j, 1e200]
    parts.append(bad)
    return np.concatenate(parts).astype(np.complex128)


def scaled_q(w: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    with np.errstate(all="ignore"):
        return _twin_curvature._scaled_q(w[:, 0], w[:, 1], w[:, 2])[1:]


@pytest.fixture(scope="module")
def random_w() -> np.ndarray:
    return ph.hermite_batch(*random_data(np.random.default_rng(21), 20_000)).w


@pytest.fixture(scope="module")
def special_w() -> np.ndarray:
    return degenerate_w(np.random.default_rng(22))


def test_random_curves_bit_identical(random_w):
    got = _twin_curvature.max_abs_curvature(random_w)
    want = _kernels.max_abs_curvature(random_w)
    for g, w in zip(got, want, strict=True):
        same_bits(g, w)
    assert np.all(np.isfinite(want[0])) and 0 < np.mean(want[1] % 1.0 > 0) < 1


def test_degenerate_curves_bit_identical(special_w):
    # Every degree of Q occurs, so each depth of the derivative cascade is compared.
    assert set(np.unique(scaled_q(special_w)[1])) == set(range(6))
    got = _twin_curvature.max_abs_curvature(special_w)
    want = _kernels.max_abs_curvature(special_w)
    for g, w in zip(got, want, strict=True):
        same_bits(g, w)
    # The cases do reach infinite and NaN maxima (cusps, w = 0, non-finite w).
    assert np.isinf(want[0]).any() and np.isnan(want[0]).any()


@pytest.mark.parametrize("size", [1, 3, _twin_curvature._ROW_BY_ROW])
def test_small_batches_row_by_row_bit_identical(random_w, special_w, size):
    """A few curves at a time take the cascade on Python floats: the same bits."""
    w = np.concatenate([random_w[:600], special_w])
    for lo in range(0, w.shape[0], size):
        got = _twin_curvature.max_abs_curvature(w[lo:lo + size])
        want = _kernels.max_abs_curvature(w[lo:lo + size])
        for g, ww in zip(got, want, strict=True):
            same_bits(g, ww)


def test_scalar_kernel_with_reused_buffers(random_w, special_w):
    """max_curvature row by row equals _max_curvature called in turn on shared scratch
    buffers that start out full of junk, as _curvature_rows uses them."""
    w = np.concatenate([random_w[:300], special_w])
    rng = np.random.default_rng(23)
    buffers = [rng.normal(size=s) * 1e3 for s in (6, (6, 6), 8, 8, 16)]
    want = np.array([_kernels._max_curvature(*row, *buffers) for row in w]).T
    got = _twin_curvature.max_curvature(w[:, 0], w[:, 1], w[:, 2])
    for g, ww in zip(got, want, strict=True):
        same_bits(g, ww)


def test_empty_batch():
    kmax, tmax = _twin_curvature.max_abs_curvature(np.empty((0, 3), dtype=np.complex128))
    assert kmax.shape == tmax.shape == (0,)


def test_candidates_bit_identical(random_w, special_w):
    """Q (scaled, the kernel's q buffer), its degree, and the candidate list of the derivative
    cascade (values, order and count) against the kernel's _unit_roots, row by row."""
    w = np.concatenate([random_w[:300], special_w])
    q, deg = scaled_q(w)
    q = np.stack(q, axis=1)
    buffers = [np.full(s, np.nan) for s in (6, (6, 6), 8, 8, 16)]
    checked = 0
    for i, row in enumerate(w):
        _kernels._max_curvature(*row, *buffers)
        same_bits(q[i], buffers[0])
        want_deg = max((k for k in range(6) if abs(buffers[0][k]) > DEGREE_TOL), default=0)
        assert deg[i] == want_deg
    rows = np.flatnonzero(deg >= 1)
    rows = rows[np.argsort(-deg[rows], kind="stable")]
    with np.errstate(all="ignore"):
        cand, n = _twin_curvature._unit_roots(list(q[rows].T), deg[rows])
    for r, i in enumerate(rows):
        count = _kernels._unit_roots(q[i], deg[i], *buffers[1:])
        assert n[r] == count
        same_bits(cand[r, :count], buffers[4][:count])
        checked += count
    assert checked > 1000


def test_twin_imports_no_numba():
    """The twin is what a cold run uses while the kernels compile: it must not load numba."""
    code = ("import sys\n"
            "import numpy as np\n"
            "from missionopt.geometry import _twin_curvature\n"
            "_twin_curvature.max_abs_curvature(np.array([[1 + 1j, 2 + 0j, 3j]]))\n"
            "print('numba' in sys.modules, 'llvmlite' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
