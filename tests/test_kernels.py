"""The PH kernels on both backends against the frozen plain-numpy reference (tests/ph_reference.py).

Every number must agree to 1e-12 relative (the branch choice exactly) on random Hermite data,
and the swarm fitness of real legs must be the same on both backends.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import ph_reference as ref
import pytest

from missionopt.geometry import ph
from missionopt.geometry.ph import KeepOuts
from missionopt.paths.base import LegQuery
from missionopt.paths.shape import LegGroup, leg_spec

RTOL = 1e-12
COUNT = 4000


def random_data(rng: np.random.Generator, n: int, bounds=(-1000.0, -1000.0, 1000.0, 1000.0)):
    """Hermite data (p0, theta0, h0, p1, theta1, h1): ends in ``bounds``, any headings, moduli
    0.2-3 chords (the PSO's ratio bounds), a few near-degenerate chords."""
    x0, y0, x1, y1 = bounds
    lo, hi = np.array([x0, y0]), np.array([x1, y1])
    p0 = rng.uniform(lo, hi, (n, 2))
    p1 = rng.uniform(lo, hi, (n, 2))
    p1[: n // 50] = p0[: n // 50] + rng.normal(0.0, 1e-3, (n // 50, 2))
    chord = np.maximum(np.hypot(*(p1 - p0).T), 1.0)
    th0, th1 = rng.uniform(-np.pi, np.pi, (2, n))
    h0, h1 = chord * rng.uniform(0.2, 3.0, (2, n))
    return p0, th0, h0, p1, th1, h1


def close(a, b, scale=None) -> float:
    """Largest difference relative to |b| (or to ``scale``)."""
    a, b = np.asarray(a), np.asarray(b)
    s = np.abs(b) if scale is None else scale
    both_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
    d = np.where(both_inf, 0.0, np.abs(a - b) / np.maximum(s, 1e-300))
    return float(np.max(d)) if d.size else 0.0


def curvature_tolerance(w, t):
    """1e-12, or the rounding error of evaluating |kappa| = |N| / |w|^4 at t where that is
    larger: near a cusp |w(t)| is a small difference of the coefficients of w (condition
    number sum |a_k| / |w(t)|), and any two root finders' t differ in the last bits."""
    a0, a1, a2 = ref._power_w(w)
    wt = a0 + t * (a1 + t * a2)
    cond = (np.abs(a0) + np.abs(a1) + np.abs(a2)) / np.abs(wt)
    return np.maximum(RTOL, 4.0 * np.finfo(float).eps * cond)


def within(a, b, tol) -> bool:
    return bool(np.all(np.abs(np.asarray(a) - b) <= tol * np.abs(b)))


@pytest.fixture(params=ph.BACKENDS)
def backend(request):
    with ph.use_backend(request.param):
        yield request.param


@pytest.mark.parametrize("branch", [None, 0, 1, 2, 3])
def test_hermite_batch_matches_reference(backend, branch):
    data = random_data(np.random.default_rng(11), COUNT)
    w_ref, z0_ref, chosen, energy = ref.hermite_batch(*data, branch=branch)
    batch = ph.hermite_batch(*data, branch=branch)
    np.testing.assert_array_equal(batch.branch, chosen)
    size = np.abs(w_ref).max(axis=1, keepdims=True)
    assert close(batch.w, w_ref, size) <= RTOL
    assert np.array_equal(batch.p0, z0_ref)
    assert close(batch.lengths, ref._lengths(w_ref)) <= RTOL
    kmax, tmax = ref._max_abs_curvature(w_ref)
    # Branches 1-3 are often near-cusp loops (see curvature_tolerance); 0 and the chosen one
    # hold to 1e-12 plainly.
    tol = RTOL if branch in (None, 0) else curvature_tolerance(w_ref, tmax)
    assert within(batch.max_curvature, kmax, tol)
    if energy is not None:
        assert close(batch.bending_energy, energy) <= RTOL


def test_curve_kernels_match_reference(backend):
    """Lengths, exact curvature maxima (value and where) and graded energies of given w."""
    rng = np.random.default_rng(12)
    w = ref.hermite_batch(*random_data(rng, COUNT))[0]
    # Curves with a straight piece or constant curvature make the extremum polynomial vanish.
    line = ph.hermite([0.0, 0.0], 0.0, 100.0, [100.0, 0.0], 0.0, 100.0).control_points
    arc = ph.hermite([0.0, 0.0], 0.0, 90.0, [60.0, 60.0], np.pi / 2, 90.0)
    extra = np.array([[c.w0, c.w1, c.w2] for c in (ph.PHQuintic.from_control_points(line),
                                                   arc)])
    w = np.concatenate([w, extra])
    assert close(ph._lengths(w), ref._lengths(w)) <= RTOL
    kmax, tmax = ph._max_abs_curvature(w)
    kref, tref = ref._max_abs_curvature(w)
    assert within(kmax, kref, curvature_tolerance(w, tref))
    # The parameter may differ only where |kappa| is (nearly) equal at both.
    at = np.abs(ref._curvature_at(w, tmax[:, None]))[:, 0]
    assert within(at, kref, curvature_tolerance(w, tref))
    assert close(ph._bending_energy(w), ref._bending_energy(w)) <= RTOL


def test_swarm_kernels_match_reference(backend, world):
    """The PSO's inner loop: least-energy branch, sampled (and exact) curvature, clearance
    and wall deficits against the paper world's circles and polygons."""
    rng = np.random.default_rng(13)
    p0, th0, h0, p1, th1, h1 = random_data(rng, COUNT, world.region)
    z0, z1 = p0[:, 0] + 1j * p0[:, 1], p1[:, 0] + 1j * p1[:, 1]
    w_ref, e_ref = ref.least_energy_hermite(z0, z1, th0, h0, th1, h1)
    w, energy = ph.least_energy_hermite(z0, z1, th0, h0, th1, h1)
    size = np.abs(w_ref).max(axis=1, keepdims=True)
    assert close(w, w_ref, size) <= RTOL
    assert close(energy, e_ref) <= RTOL

    keep = world.keep_out_constraints()
    table = KeepOuts.from_world(world)
    assert len(keep) == len(table.kinds) and 0 < table.kinds.sum() < len(keep)
    for exact in (False, True):
        got = ph.sample_segments(w_ref, z0, 32, table, world.region, exact)
        want = ref.sample_segments(w_ref, z0, 32, keep, table.boxes, world.region, exact)
        assert close(got.length, want[0]) <= RTOL
        assert close(got.max_curvature, want[1]) <= RTOL
        # Deficits are sums of distances in a 3.2 km world (often exactly 0): relative to 1 km.
        assert close(got.clearance_deficit, want[2], np.maximum(want[2], 1e3)) <= RTOL
        assert close(got.region_deficit, want[3], np.maximum(want[3], 1e3)) <= RTOL
        np.testing.assert_array_equal(got.clearance_deficit > 0, want[2] > 0)
        np.testing.assert_array_equal(got.region_deficit > 0, want[3] > 0)
        assert close(got.end_curvatures, want[4]) <= RTOL
    # The random segments do meet obstacles and walls, so the deficits were exercised.
    assert (want[2] > 0).mean() > 0.2 and (want[3] > 0).mean() > 0.05


# Legs of every layout the estimators and CPSO build: waypoints around the circle and the
# polygon (K = 2), a clear corridor (K = 0), an excursion node (CPSO's detours and ph-pso's
# loops), an entry sector, and a goal behind the start.
LAYOUT_CASES = {
    "waypoints": ([((300.0, 200.0), 0.3, (3000.0, 3000.0), 80.0, None),
                   ((350.0, 150.0), 2.5, (3050.0, 3050.0), 60.0, None)], 0.0),
    "clear": ([((200.0, 2000.0), 0.0, (1500.0, 2600.0), 50.0, None),
               ((300.0, 2200.0), -2.0, (1200.0, 2500.0), 80.0, None)], 0.0),
    "excursion": ([((300.0, 200.0), 1.0, (3000.0, 3000.0), 80.0, None),
                   ((400.0, 300.0), -1.0, (3100.0, 3000.0), 80.0, None)], 600.0),
    "sector": ([((200.0, 2000.0), 0.5, (1500.0, 2600.0), 50.0, (0.5, 1.5)),
                ((300.0, 2200.0), 3.0, (1000.0, 2300.0), 60.0, (-1.0, 0.0))], 0.0),
    "behind": ([((1500.0, 2600.0), 0.0, (1400.0, 2600.0), 80.0, None)], 400.0),
}


def layout_group(world, case: str) -> LegGroup:
    """The legs of ``LAYOUT_CASES[case]``, one after another (150 m flown before each)."""
    rows, reach = LAYOUT_CASES[case]
    return LegGroup([leg_spec(LegQuery(a, h, b, r, goal_sector=sector), world,
                              excursion_reach=reach, length_before=150.0 * k)
                     for k, (a, h, b, r, sector) in enumerate(rows)], world)


@pytest.mark.parametrize("case", sorted(LAYOUT_CASES))
def test_leg_fitness_matches_reference(backend, world, case):
    """LegGroup.evaluate (what ph-pso and CPSO minimise; one fused compiled call on the numba
    backend) against the frozen numpy evaluate: same feasibility, numbers to 1e-12."""
    group = layout_group(world, case)
    specs = group.specs
    lo, hi = group.bounds()
    rng = np.random.default_rng(14)
    x = lo[:, None] + rng.random((len(specs), 300, group.dim)) * (hi - lo)[:, None]
    x[:, :3] = group.seeds()[:, :3]
    x[:, 3] = lo  # on the bounds, as the PSO's absorbing walls leave many particles
    keep, boxes = world.keep_out_constraints(), KeepOuts.from_world(world).boxes
    index = np.arange(len(specs))[::-1]  # a leg subset in any order, as minimize passes it
    for exact in (False, True):
        got = group.evaluate(x[index], index, exact=exact)
        want = ref.leg_fitness(group, x[index], index, keep, boxes, world.region, exact)
        np.testing.assert_array_equal(got.feasible, want["feasible"])
        for name in ("length", "energy", "cost", "curvature", "fitness", "arrival_heading",
                     "join_jump", "join_penalty"):
            assert close(getattr(got, name), want[name]) <= RTOL, name
        # Violations are sums of deficits (often exactly 0): relative to their scale.
        for name in ("curvature_violation", "clearance_violation", "region_violation",
                     "violation"):
            scale = np.maximum(np.abs(want[name]), 1.0)
            assert close(getattr(got, name), want[name], scale) <= RTOL, name
    assert 0 < want["feasible"].sum() < want["feasible"].size
    if case in ("waypoints", "excursion"):
        assert (want["clearance_violation"] > 0).any()
    # decode gives exactly the curves evaluate scored.
    best = int(np.argmin(got.fitness[0]))
    path = group.decode(x[index][0, best], int(index[0]))
    assert close(path.length(), got.length[0, best]) <= RTOL


def test_fused_fitness_parallel_equals_serial(world):
    """Large particle batches run in parallel chunks, small ones in the calling thread."""
    from missionopt.geometry import _kernels

    rows, _ = LAYOUT_CASES["waypoints"]
    group = LegGroup([leg_spec(LegQuery(a, h, b, r), world) for a, h, b, r, _ in rows], world)
    lo, hi = group.bounds()
    n = _kernels.PARALLEL_MIN // group.n_segments + 1
    x = lo[:, None] + np.random.default_rng(16).random((2, n, group.dim)) * (hi - lo)[:, None]
    with ph.use_backend("numba"):
        many = group.evaluate(x)
        few = group.evaluate(x[:1, :7], np.array([0]))
    for name in ("fitness", "length", "violation", "feasible", "curvature"):
        np.testing.assert_array_equal(getattr(many, name)[:1, :7], getattr(few, name))


def test_backend_selection(monkeypatch):
    monkeypatch.delenv("MISSIONOPT_PH_BACKEND", raising=False)
    assert ph.backend() == "numba"
    monkeypatch.setenv("MISSIONOPT_PH_BACKEND", "numpy")
    assert ph.backend() == "numpy"
    with ph.use_backend("numba"):
        assert ph.backend() == "numba"
    assert ph.backend() == "numpy"
    monkeypatch.setenv("MISSIONOPT_PH_BACKEND", "fortran")
    with pytest.raises(ValueError, match="MISSIONOPT_PH_BACKEND='fortran'"):
        ph.backend()
    with pytest.raises(ValueError, match="PH backend"), ph.use_backend("cuda"):
        pass


def test_parallel_and_serial_rows_agree_exactly(world):
    """Large batches run in parallel chunks, small ones in the calling thread: same numbers."""
    from missionopt.geometry import _kernels

    rng = np.random.default_rng(15)
    p0, th0, h0, p1, th1, h1 = random_data(rng, 2 * _kernels.PARALLEL_MIN, world.region)
    z0, z1 = p0[:, 0] + 1j * p0[:, 1], p1[:, 0] + 1j * p1[:, 1]
    table = KeepOuts.from_world(world)
    with ph.use_backend("numba"):
        w, energy = ph.least_energy_hermite(z0, z1, th0, h0, th1, h1)
        w_few, energy_few = ph.least_energy_hermite(z0[:7], z1[:7], th0[:7], h0[:7], th1[:7],
                                                    h1[:7])
        many = ph.sample_segments(w, z0, 32, table, world.region, True)
        few = ph.sample_segments(w[:7], z0[:7], 32, table, world.region, True)
    np.testing.assert_array_equal(w[:7], w_few)
    np.testing.assert_array_equal(energy[:7], energy_few)
    for name in ("length", "max_curvature", "clearance_deficit", "region_deficit",
                 "end_curvatures"):
        np.testing.assert_array_equal(getattr(many, name)[:7], getattr(few, name))


@pytest.mark.parametrize("shared_rng", [False, True])
def test_swarm_loops_bit_identical(shared_rng):
    """PSO (paths.pso) gives the same positions and bests on both backends, to the bit: the
    compiled update and bests repeat numpy's operations element by element."""
    from missionopt.paths.pso import PSOOptions, minimize

    def rosenbrock(x, index):  # shifted per problem; problem 1's optimum lies off its box
        y = x - index[:, None, None] * 0.5
        return np.sum(100.0 * (y[..., 1:] - y[..., :-1] ** 2) ** 2 + (1.0 - y[..., :-1]) ** 2,
                      axis=-1)

    lower, upper = np.full((3, 4), -2.0), np.full((3, 4), 2.0)
    upper[1] = 0.5  # so the bests of problem 1 sit on its bounds: clipping is exercised
    seeds = np.zeros((3, 2, 4))
    results = {}
    for name in ph.BACKENDS:
        rng = (np.random.default_rng(3) if shared_rng
               else [np.random.default_rng(k) for k in range(3)])
        with ph.use_backend(name):
            results[name] = minimize(rosenbrock, lower, upper, rng,
                                     PSOOptions(population=20, iterations=60,
                                                stall_iterations=15), seeds)
    fast, slow = results["numba"], results["numpy"]
    for field in ("best_x", "best_f", "pbest_x", "pbest_f", "iterations"):
        np.testing.assert_array_equal(getattr(fast, field), getattr(slow, field))
    assert fast.status == slow.status and "stalled" in fast.status
    assert np.any(fast.pbest_x[1] == 0.5)


def test_paths_without_ph_legs_never_import_numba():
    """The compiled backend is the default, but numba loads (and compiles, on a cold cache)
    only when a PH kernel runs: a solve with straight legs and no planner does not."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from missionopt.pipeline import SolveOptions, plan\n"
            "from missionopt.scenario import load_scenario\n"
            "plan(load_scenario('models/paper_5_1.toml'), SolveOptions(estimator='straight',"
            " planner='none', seed=0))\n"
            "print('numba' in sys.modules)\n"
            "from missionopt.geometry import ph\n"
            "ph.PHQuintic(1 + 0j, 1 + 0j, 1 + 0j, 0j).length()\n"
            "print('numba' in sys.modules)\n")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                         check=True, env={**os.environ, "MISSIONOPT_PH_BACKEND": "numba"})
    assert out.stdout.split() == ["False", "True"]



_ONE_SIGNATURE = """
import sys
import numpy as np
from numba.core.registry import CPUDispatcher
from missionopt.geometry import _kernels, kernel_cache
from missionopt.paths import _swarm_kernels
from missionopt.pipeline import SolveOptions, plan
from missionopt.scenario import load_scenario

kernel_cache._run_small_problems()
modules = (_kernels, _swarm_kernels)
before = {n: d.signatures[:] for m in modules for n, d in vars(m).items()
          if isinstance(d, CPUDispatcher)}
assert _kernels._unit_roots.signatures, "a cache was loaded: nothing compiled"
# A parallel variant compiled for its serial body's types serves a large batch.
_kernels._length_par.compile(_kernels._length_rows.signatures[0][:-2])
_kernels.lengths(np.ones((_kernels.PARALLEL_MIN, 3), dtype=np.complex128))
assert len(_kernels._length_par.signatures) == 1, _kernels._length_par.signatures
plan(load_scenario(sys.argv[1]), SolveOptions(seed=0))
after = {n: d.signatures for m in modules for n, d in vars(m).items()
         if isinstance(d, CPUDispatcher)}
print({n: [str(s) for s in sigs] for n, sigs in after.items()
       if len(sigs) > 1 or (n in before and sigs != before[n] and n != "_length_par")})
"""


def test_the_cache_fill_compiles_what_a_solve_calls_once_each(tmp_path):
    """On an empty kernel cache, the background fill's small problems compile every kernel the
    paper model's solve then calls, for the same argument types (the solve compiles nothing
    more), and each kernel once: a second specialisation, e.g. for a literal argument, is a
    second compile. In a process of its own, so that the kernels are compiled, not loaded."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "MISSIONOPT_COLD_START": "compile"}
    out = subprocess.run([sys.executable, "-c", _ONE_SIGNATURE,
                          str(Path(__file__).resolve().parents[1] / "models" / "paper_5_1.toml")],
                         capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "{}"
