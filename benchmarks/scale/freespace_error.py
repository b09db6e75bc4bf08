"""Error of the free-space table against the full ``ph-pso`` estimator on random legs.

    python benchmarks/scale/freespace_error.py [--legs 10000] [--seed 141] [--out FILE]

Legs in an empty world: R_min uniform in [20, 100] m, chord d R_min with d log-uniform in
[1, 128] (the table's range), start anywhere in a 10 km square, bearing and start heading
uniform. Random legs are drawn until ``--legs`` of them fall where the table answers; each is
then solved by the full estimator
(one seeded run, as the eager table does) and the relative error |table - full| / full is
summarised (median, 95th percentile, max), with the share of drawn legs the table answered and
the same statistics per band of the cell's length over the chord. Writes a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from missionopt.geometry import World
from missionopt.paths.base import LegQuery, spawn_seeds
from missionopt.paths.estimators import PHPSOEstimator
from missionopt.paths.freespace import canonical, shipped_table, table_answers


def random_legs(rng: np.random.Generator, count: int) -> list[LegQuery]:
    radius = rng.uniform(20.0, 100.0, count)
    chord = radius * 2.0 ** rng.uniform(0.0, 7.0, count)
    start = rng.uniform(0.0, 10_000.0, (count, 2))
    bearing = rng.uniform(-math.pi, math.pi, count)
    heading = rng.uniform(-math.pi, math.pi, count)
    goal = start + chord[:, None] * np.column_stack([np.cos(bearing), np.sin(bearing)])
    return [LegQuery(tuple(start[k]), float(heading[k]), tuple(goal[k]), float(radius[k]))
            for k in range(count)]


def stats(error: np.ndarray) -> dict[str, float]:
    if not error.size:
        return {"legs": 0}
    return {"legs": int(error.size), "median": float(np.median(error)),
            "p95": float(np.percentile(error, 95)), "max": float(error.max())}


def cell_ratio(queries: list[LegQuery]) -> np.ndarray:
    """The longest corner (length over chord) of each query's cell."""
    table = shipped_table()
    _, d, rel = canonical(queries)
    a = np.clip(np.searchsorted(table.log2_d, np.log2(d), side="right") - 1, 0,
                len(table.log2_d) - 2)
    b = np.clip(np.searchsorted(table.phi, np.abs(rel), side="right") - 1, 0,
                len(table.phi) - 2)
    r = table.ratio
    return np.maximum.reduce([r[a, b], r[a + 1, b], r[a, b + 1], r[a + 1, b + 1]])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--legs", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=141)
    parser.add_argument("--out", default="benchmarks/scale/freespace_error.json")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    world = World([])
    covered: list[tuple[LegQuery, float]] = []
    drawn = answered = 0
    while len(covered) < args.legs:
        batch = random_legs(rng, 2000)
        answers = table_answers(batch, world)
        drawn += len(batch)
        answered += sum(a is not None for a in answers)
        covered += [(q, a.length) for q, a in zip(batch, answers, strict=True) if a is not None]
    covered = covered[: args.legs]
    tic = time.perf_counter()
    queries = [q for q, _ in covered]
    full = PHPSOEstimator(freespace=False).estimate_seeded(
        queries, world, spawn_seeds(args.seed, len(queries)))
    seconds = time.perf_counter() - tic
    table = np.array([length for _, length in covered])
    exact = np.array([e.length for e in full])
    error = np.abs(table - exact) / exact
    signed = (table - exact) / exact
    ratio = cell_ratio(queries)
    bands = {}
    for lo, hi in ((1.0, 1.1), (1.1, 1.2), (1.2, 1.3), (1.3, 1.5), (1.5, math.inf)):
        inside = (ratio > lo) & (ratio <= hi) if lo > 1.0 else ratio <= hi
        bands[f"({lo}, {hi}]"] = {**stats(error[inside]),
                                  "table_shorter": int(np.sum(signed[inside] < 0)),
                                  "table_longer": int(np.sum(signed[inside] > 0))}
    summary = {
        "legs": len(covered), "drawn": drawn, "answered_share": answered / drawn,
        **{k: v for k, v in stats(error).items() if k != "legs"},
        "mean_signed": float(signed.mean()),
        "table_shorter": int(np.sum(signed < 0)), "table_longer": int(np.sum(signed > 0)),
        "by_cell_ratio": bands,
        "full_infeasible": int(sum(not e.feasible for e in full)),
        "full_estimator_seconds": seconds, "seed": args.seed,
    }
    print(json.dumps(summary, indent=1))
    with open(args.out, "w") as f:
        json.dump(summary, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
