"""Throughput of the PH kernels, numba against numpy in the same run (M curves per second).

    python benchmarks/kernels/kernels.py [--count 100000] [--numpy-count 20000] [--repeats 3]
        [--out benchmarks/kernels/kernels.md]

Kernels (random Hermite data in the paper's Section 5.1 world, moduli 0.2-3 chords):

* ``fixed``: hermite_batch with branch 0 + closed-form lengths + exact max |curvature|;
* ``least-energy``: the same with the branch of least (graded-quadrature) bending energy;
* ``swarm``: what ph-pso and CPSO call per particle and segment - the least-energy branch by
  16-node Gauss-Legendre, then 33 samples: length, max |curvature| at the samples and the
  clearance rule against the world's circles, polygons and region walls;
* ``swarm-exact``: the same with the exact curvature maximum (the re-check of the bests and
  CPSO's length matching);
* ``leg-fitness``: ``LegGroup.evaluate`` on real legs (two legs around the world's circle and
  polygon, three segments each, random particles in the bounds): decision vectors to Hermite
  data, the least-energy branches, the clearance rule and the per-leg sums, feasibility and
  fitness - on numba one fused compiled call. A curve is one segment of one particle.

The numba kernels are timed on one thread and on two (``numba.set_num_threads``), and as two
single-threaded processes running at once (``2 procs``: curves of both per wall second).

The numpy backend is timed on ``--numpy-count`` curves (its per-curve cost does not depend on
the batch size at these sizes). The first numba call (compiling, or loading the on-disk cache)
is timed separately and excluded from the throughput. Throughput per CPU-second (all threads)
is printed too: on a machine shared with other work it is the steadier figure, and the same
rate on two threads as on one says the parallel chunks add no work (two free cores then give
twice the one-thread rate).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numba
import numpy as np

from missionopt.geometry import World, ph
from missionopt.geometry.ph import KeepOuts
from missionopt.paths.base import LegQuery
from missionopt.paths.shape import LegGroup, leg_spec
from missionopt.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def random_data(rng: np.random.Generator, n: int, region: tuple[float, ...]):
    x0, y0, x1, y1 = region
    p0 = rng.uniform((x0, y0), (x1, y1), (n, 2))
    p1 = rng.uniform((x0, y0), (x1, y1), (n, 2))
    chord = np.maximum(np.hypot(*(p1 - p0).T), 1.0)
    th0, th1 = rng.uniform(-np.pi, np.pi, (2, n))
    h0, h1 = chord * rng.uniform(0.2, 3.0, (2, n))
    return p0, th0, h0, p1, th1, h1


def kernels(world: World) -> dict[str, Callable[..., object]]:
    table = KeepOuts.from_world(world)

    def curves(data, branch):
        batch = ph.hermite_batch(*data, branch=branch)
        return batch.lengths, batch.max_curvature

    def swarm(data, exact):
        p0, th0, h0, p1, th1, h1 = data
        z0, z1 = p0[:, 0] + 1j * p0[:, 1], p1[:, 0] + 1j * p1[:, 1]
        w, _ = ph.least_energy_hermite(z0, z1, th0, h0, th1, h1)
        return ph.sample_segments(w, z0, 32, table, world.region, exact)

    return {
        "fixed": lambda d: curves(d, 0),
        "least-energy": lambda d: curves(d, None),
        "swarm": lambda d: swarm(d, False),
        "swarm-exact": lambda d: swarm(d, True),
    }


def leg_particles(world: World, count: int, rng: np.random.Generator
                  ) -> tuple[LegGroup, np.ndarray]:
    """Two legs around the circle and the polygon and ``count`` curves' worth of particles."""
    queries = [LegQuery((300.0, 200.0), 0.3, (3000.0, 3000.0), 80.0),
               LegQuery((350.0, 150.0), 2.5, (3050.0, 3050.0), 60.0)]
    group = LegGroup([leg_spec(q, world) for q in queries], world)
    lo, hi = group.bounds()
    per_leg = max(1, count // (2 * group.n_segments))
    return group, lo[:, None] + rng.random((2, per_leg, group.dim)) * (hi - lo)[:, None]


def _two_process_rate(args: tuple[int, int]) -> float:
    """Curves per second of one single-threaded worker (run two at once)."""
    count, repeats = args
    numba.set_num_threads(1)
    world = World.from_scenario(load_scenario(ROOT / "models/paper_5_1.toml"))
    fn = kernels(world)["swarm"]
    data = random_data(np.random.default_rng(2024), count, world.region)
    fn(data)
    return count / best_time(lambda: fn(data), repeats)[0]


def best_time(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Best wall and best CPU seconds (all threads) of ``repeats`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=100_000)
    parser.add_argument("--numpy-count", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/kernels/kernels.md")
    args = parser.parse_args()

    world = World.from_scenario(load_scenario(ROOT / "models/paper_5_1.toml"))
    rng = np.random.default_rng(2024)
    data = random_data(rng, args.count, world.region)
    small = tuple(a[: args.numpy_count] for a in data)
    group, x = leg_particles(world, args.count, rng)
    x_small = x[:, : max(1, args.numpy_count // (2 * group.n_segments))]
    fns = {name: (lambda fn=fn: fn(data), lambda fn=fn: fn(small), args.count,
                  len(small[0]))
           for name, fn in kernels(world).items()}
    fns["leg-fitness"] = (lambda: group.evaluate(x), lambda: group.evaluate(x_small),
                          x.shape[0] * x.shape[1] * group.n_segments,
                          x_small.shape[0] * x_small.shape[1] * group.n_segments)
    threads = numba.get_num_threads()
    rows = []
    for name, (fast_fn, slow_fn, n_fast, n_slow) in fns.items():
        with ph.use_backend("numba"):
            t0 = time.perf_counter()
            fast_fn()
            first = time.perf_counter() - t0
            numba.set_num_threads(1)
            one, one_cpu = best_time(fast_fn, args.repeats)
            numba.set_num_threads(threads)
            many, many_cpu = best_time(fast_fn, args.repeats)
        with ph.use_backend("numpy"):
            slow, slow_cpu = best_time(slow_fn, args.repeats)
        n, m = n_fast / 1e6, n_slow / 1e6
        rows.append((name, n / one, n / many, n / one_cpu, n / many_cpu, m / slow, m / slow_cpu,
                     first))
        print(f"{name}: numba {n / one:.3f} M/s (1 thread), {n / many:.3f} M/s ({threads}), "
              f"numpy {m / slow:.4f} M/s, first call {first:.2f} s", flush=True)
    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
        procs = sum(pool.map(_two_process_rate, [(args.count, args.repeats)] * 2)) / 1e6

    load = os.getloadavg()[0]
    lines = [
        f"PH kernel throughput, {args.count:,} curves (numpy on {len(small[0]):,}), best of "
        f"{args.repeats}; numba {numba.__version__}, {os.cpu_count()} cores, load average "
        f"{load:.1f} at the end",
        "",
        f"| kernel | numba 1 thread (M curves/s) | numba {threads} threads (M curves/s) | "
        f"numba 1 thread (M curves per CPU-s) | numba {threads} threads (M curves per CPU-s) | "
        "numpy (M curves/s) | numpy (M curves per CPU-s) | speed-up, 1 thread | "
        "first numba call (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, one, many, one_cpu, many_cpu, slow, slow_cpu, first in rows:
        lines.append(f"| {name} | {one:.3f} | {many:.3f} | {one_cpu:.3f} | {many_cpu:.3f} | "
                     f"{slow:.4f} | {slow_cpu:.4f} | {one / slow:.0f}x | {first:.2f} |")
    lines += ["", f"swarm kernel, two single-threaded processes at once: {procs:.3f} M curves/s "
              "together"]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
