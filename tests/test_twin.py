"""The numpy twin of the compiled kernels gives their results to the bit, and serves the
numba backend while numba's cache is cold (geometry.kernel_cache)."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pty
import select
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from processes import alive_where, default_sigint, finish
from test_kernels import LAYOUT_CASES, layout_group, random_data

from missionopt.geometry import _kernels, _twin, kernel_cache, ph
from missionopt.geometry.ph import KeepOuts
from missionopt.paths.shape import JOIN_WEIGHT, PENALTY
from missionopt.pipeline import SolveOptions, plan

MODELS = Path(__file__).resolve().parents[1] / "models"


def assert_same_bits(got, want) -> None:
    """Equal arrays, NaN where NaN, and the same sign of every zero."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape and got.dtype == want.dtype
    if got.dtype.kind == "c":
        assert_same_bits(got.real, want.real)
        assert_same_bits(got.imag, want.imag)
        return
    np.testing.assert_array_equal(got, want)
    if got.dtype.kind == "f":
        np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


def hermite_data(world, n: int, seed: int):
    p0, th0, h0, p1, th1, h1 = random_data(np.random.default_rng(seed), n, world.region)
    return p0[:, 0] + 1j * p0[:, 1], p1[:, 0] + 1j * p1[:, 1], th0, th1, h0, h1


def degenerate_data():
    """Equal end points, zero and huge moduli, headings on the branch cuts of the half-angle
    wrap: the inputs where NaN, infinities and signed zeros appear."""
    z = np.array([0j, 5 + 5j, 1e6 + 0j, -0.0 - 0.0j, 3 - 4j, 0j, 100 + 0j, 1 + 1j])
    z1 = np.array([0j, 5 + 5j, -1e6 + 0j, 1e-300 + 0j, 3 - 4j, 100 + 0j, 0j, 1 + 1j + 1e-13])
    th0 = np.array([0.0, np.pi, -np.pi, 0.0, 3 * np.pi, -0.0, np.pi / 2, 1e300])
    th1 = np.array([np.pi, -np.pi, 0.0, -0.0, np.pi, 0.0, -np.pi / 2, 0.0])
    h0 = np.array([0.0, 1.0, 1e300, 1e-300, 0.0, 50.0, 0.0, np.inf])
    h1 = np.array([0.0, 0.0, 1.0, 1e-300, 2.0, 50.0, 1e-12, 1.0])
    return z, z1, th0, th1, h0, h1


@pytest.mark.parametrize("data", ["random", "degenerate"])
def test_hermite_and_curve_kernels_are_bit_identical(world, data):
    args = hermite_data(world, 20000, 21) if data == "random" else degenerate_data()
    assert_same_bits(_twin.hermite_branches(*args), _kernels.hermite_branches(*args))
    for graded in (False, True):
        for got, want in zip(_twin.hermite_least_energy(*args, graded),
                             _kernels.hermite_least_energy(*args, graded), strict=True):
            assert_same_bits(got, want)
    w = _kernels.hermite_branches(*args).reshape(-1, 3)
    assert_same_bits(_twin.lengths(w), _kernels.lengths(w))
    assert_same_bits(_twin.bending_energy(w), _kernels.bending_energy(w))
    if data == "degenerate":  # the inputs do reach the non-finite cases
        assert not np.isfinite(_kernels.bending_energy(w)).all()


def test_segment_sampling_is_bit_identical(world):
    z0, *rest = hermite_data(world, 20000, 22)
    w = _kernels.hermite_least_energy(z0, *rest, False)[0]
    keep = KeepOuts.from_world(world)
    t = np.linspace(0.0, 1.0, 33)
    region = np.asarray(world.region, dtype=float)
    for exact in (False, True):
        args = (w, z0, t, exact, keep.boxes, keep.kinds, keep.circles, keep.planes,
                keep.plane_start, region)
        want = _kernels.sample_segments(*args)
        assert_same_bits(_twin.sample_segments(*args), want)
        # Segments meet the circles, the polygons and the walls.
        assert (want[:, 2] > 0).mean() > 0.1 and (want[:, 3] > 0).mean() > 0.05


@pytest.mark.parametrize("case", sorted(LAYOUT_CASES))
def test_fused_fitness_is_bit_identical(world, case):
    group = layout_group(world, case)
    specs = group.specs
    lo, hi = group.bounds()
    x = lo[:, None] + np.random.default_rng(23).random((len(specs), 400, group.dim)) * (hi - lo)[
        :, None]
    x[:, 0] = lo  # on the bounds, as the swarms' absorbing walls leave many particles
    rows_x = np.ascontiguousarray(x).reshape(-1, group.dim)
    leg = np.repeat(np.arange(len(specs)), x.shape[1])
    for got, want in zip(_twin.leg_curves(rows_x, leg, *group._leg_arrays()),
                         _kernels.leg_curves(rows_x, leg, *group._leg_arrays()), strict=True):
        assert_same_bits(got, want)
    keep = group._keep_outs
    for exact in (False, True):
        args = (rows_x, leg, *group._leg_arrays(), group.ref_length, group.length_before,
                group.weight, PENALTY, JOIN_WEIGHT, group._samples_t, exact, keep.boxes,
                keep.kinds, keep.circles, keep.planes, keep.plane_start, group._region)
        want = _kernels.leg_fitness(*args)
        assert_same_bits(_twin.leg_fitness(*args), want)
    assert 0 < want[:, 10].sum() < want.shape[0]  # feasible and infeasible particles


@pytest.fixture
def cold_cache(monkeypatch):
    """The numba backend in ``twin`` mode on a cache that looks cold, with no background fill."""
    monkeypatch.setenv(kernel_cache.COLD_START_ENV, "twin")
    monkeypatch.setattr(kernel_cache, "_chosen", {})
    monkeypatch.setattr(kernel_cache, "cached", lambda: False)
    started = []
    monkeypatch.setattr(kernel_cache, "start_fill", lambda: started.append(1))
    yield started
    kernel_cache._chosen.clear()


def test_a_solve_on_a_cold_cache_equals_the_compiled_solve(scenario, cold_cache):
    options = SolveOptions(seed=3)
    with ph.use_backend("numba"):
        twin = plan(scenario, options).to_json()
        assert kernel_cache.kernels() is _twin and not kernel_cache.compiled()
        assert cold_cache == []  # the background compile waits for the command's end
        kernel_cache.fill_after_command()
        assert cold_cache == [1]
        kernel_cache._chosen.clear()
        os.environ[kernel_cache.COLD_START_ENV] = "compile"
        compiled = plan(scenario, options).to_json()
        assert kernel_cache.kernels() is _kernels
    for result in (twin, compiled):
        result.pop("timings")
    assert json.dumps(twin, sort_keys=True) == json.dumps(compiled, sort_keys=True)


def test_a_warm_cache_or_compile_mode_runs_the_compiled_kernels(monkeypatch):
    monkeypatch.setattr(kernel_cache, "_chosen", {})
    monkeypatch.setattr(kernel_cache, "start_fill", lambda: pytest.fail("no fill needed"))
    monkeypatch.setenv(kernel_cache.COLD_START_ENV, "twin")
    monkeypatch.setattr(kernel_cache, "cached", lambda: True)
    assert kernel_cache.kernels() is _kernels
    monkeypatch.setenv(kernel_cache.COLD_START_ENV, "compile")
    monkeypatch.setattr(kernel_cache, "cached", lambda: False)
    assert kernel_cache.kernels() is _kernels
    monkeypatch.setenv(kernel_cache.COLD_START_ENV, "later")
    with pytest.raises(ValueError, match="MISSIONOPT_COLD_START='later'"):
        kernel_cache.kernels()


def test_an_unreadable_cache_counts_as_warm(monkeypatch):
    """numba's cache layout is not public: where it cannot be read, numba compiles as usual."""
    monkeypatch.setattr(kernel_cache, "_has_entry", lambda d: d._no_such_attribute)
    assert kernel_cache.cached() is True


def test_the_fill_runs_detached_in_the_background(monkeypatch, tmp_path):
    """Its own session, its input /dev/null and its output a log in the cache folder (a
    caller reading our output does not wait for it), in compile mode."""
    probe = tmp_path / "probe.py"
    report = tmp_path / "report.json"
    probe.write_text(
        "import json, os, sys\n"
        f"json.dump({{'sid': os.getsid(0), 'pid': os.getpid(), 'argv': sys.argv[1:],\n"
        f"           'mode': os.environ.get({kernel_cache.COLD_START_ENV!r}),\n"
        "           'streams': [os.path.realpath(f'/proc/self/fd/{fd}') for fd in (0, 1, 2)]},\n"
        f"          open({str(report)!r}, 'w'))\n")
    monkeypatch.setattr(sys, "executable", str(probe))
    probe.chmod(0o755)
    probe.write_text(f"#!{sys.base_prefix}/bin/python3\n" + probe.read_text())
    monkeypatch.setenv(kernel_cache.COLD_START_ENV, "twin")
    folder = tmp_path / "cache"
    monkeypatch.setattr(kernel_cache, "_cache_folder", lambda: str(folder))
    pid = kernel_cache.start_fill()
    assert pid is not None
    os.waitpid(pid, 0)
    seen = json.loads(report.read_text())
    assert seen["sid"] == seen["pid"] == pid
    assert seen["argv"] == ["-m", "missionopt.geometry.kernel_cache"]
    assert seen["mode"] == "compile"
    log = str(folder / kernel_cache._LOG_NAME)
    assert seen["streams"] == [os.devnull, log, log]


def test_a_second_fill_leaves_at_once(monkeypatch, tmp_path):
    monkeypatch.setattr(kernel_cache, "_cache_folder", lambda: str(tmp_path))
    monkeypatch.setattr(kernel_cache, "cached", lambda: False)
    monkeypatch.setattr(kernel_cache, "fill", lambda: pytest.fail("the lock is held"))
    monkeypatch.setattr(os, "nice", lambda n: 0)
    with open(tmp_path / kernel_cache._LOCK_NAME, "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        assert kernel_cache._fill_under_lock() == 0
    filled = []
    monkeypatch.setattr(kernel_cache, "fill", lambda: filled.append(1))
    assert kernel_cache._fill_under_lock() == 0 and filled == [1]


def _fills_for(cache: Path) -> list[int]:
    """Live background compiles into the numba cache folder ``cache``."""

    def fill(pid: int) -> bool:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        return (b"missionopt.geometry.kernel_cache" in cmdline
                and f"NUMBA_CACHE_DIR={cache}".encode() in environ)

    return alive_where(fill)


def _cold_solve(cache: Path, **popen: object) -> subprocess.Popen:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), kernel_cache.COLD_START_ENV: "twin"}
    return subprocess.Popen([sys.executable, "-m", "missionopt", "solve",
                             str(MODELS / "paper_5_1.toml")], env=env, stdout=subprocess.DEVNULL,
                            preexec_fn=default_sigint, start_new_session=True, **popen)


def test_a_cold_run_leaves_one_background_compile_when_it_ends(tmp_path):
    run = _cold_solve(tmp_path, stderr=subprocess.PIPE, text=True)
    status, _ = finish(run, 120.0, "the cold solve did not end")
    fills = _fills_for(tmp_path)
    try:
        assert status == 0 and len(fills) == 1
        assert os.getsid(fills[0]) == fills[0]  # detached from the run's session
    finally:
        for pid in fills:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)


def test_an_interrupted_cold_run_starts_no_background_compile(tmp_path):
    """Ctrl-C leaves no process behind: the compile starts only after a finished command.
    The run is interrupted once it says (on a terminal) that it computes with the twin."""
    leader, follower = pty.openpty()
    run = _cold_solve(tmp_path, stderr=follower)
    os.close(follower)
    said = b""
    try:
        while b"compile in the background after it" not in said:
            ready, _, _ = select.select([leader], [], [], 60.0)
            assert ready, f"no notice from the cold run: {said!r}"
            said += os.read(leader, 4096)
        run.send_signal(signal.SIGINT)
        status = run.wait(30.0)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(run.pid, signal.SIGKILL)
        os.close(leader)
    assert status == 130
    assert _fills_for(tmp_path) == []


def test_the_twin_is_used_only_where_numpy_rounds_as_the_compiled_kernels(monkeypatch):
    from missionopt.geometry import _twin_ops

    assert _twin_ops.faithful_here()  # this machine: the bit-identity tests above hold here
    real_sin = np.sin
    monkeypatch.setattr(_twin_ops.np, "sin", lambda x: np.nextafter(real_sin(x), np.inf))
    assert not _twin_ops.faithful_here()
    monkeypatch.setattr(_twin_ops, "faithful_here", lambda: False)
    monkeypatch.setattr(kernel_cache, "_chosen", {})
    monkeypatch.setattr(kernel_cache, "cached", lambda: False)
    monkeypatch.setenv(kernel_cache.COLD_START_ENV, "twin")
    assert kernel_cache.kernels() is _kernels  # numba compiles, as in compile mode
