"""MILP speed and bound quality on coalition-forcing instances (issue 3's targets).

Two loads, straight-line legs, every utility from the one evaluator:

* ``6x4``: ``tests/instances.py`` ``random_problem(seed, 6, 4, force_coalitions=True)`` for
  seeds 0..count-1, solved to proven optimality (``--limit`` s each, default 60).
* ``8x5``/``8x6``: ``benchmarks/lns/compare.py``'s coalition instances (``generate_scenario``,
  seed 9, k = 0..3) under a 30 s limit: how far the certified bound stays above the plan.

Usage::

    python benchmarks/milp/bench.py [--count 12] [--large 4] [--limit 60] [--large-limit 30]
        [--out benchmarks/milp/results.json]

Wall time (``perf_counter``) and CPU time (``process_time``) per solve, build included.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "benchmarks" / "lns")]

from compare import instance  # noqa: E402
from instances import random_problem  # noqa: E402

from missionopt.allocation import AllocationProblem, allocate, evaluate  # noqa: E402
from missionopt.results import status_word  # noqa: E402


def solve(problem: AllocationProblem, limit: float) -> dict[str, Any]:
    wall, cpu = time.perf_counter(), time.process_time()
    result = allocate(problem, "milp", seed=0, time_limit=limit)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    utility = evaluate(problem, result.allocation).utility
    bound = result.bound
    gap = None if utility is None or bound is None else (bound - utility) / max(1.0, abs(utility))
    return {"name": problem.name,
            "status": status_word(result.termination, result.solution_status),
            "utility": utility, "bound": bound,
            "gap": gap, "wall": wall, "cpu": cpu, "nodes": result.info.get("nodes"),
            "iterations": result.info.get("iterations")}


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| load | n | optimal | wall median / max s | CPU median / max s | "
             "gap median / worst | nodes median |", "|---|---|---|---|---|---|---|"]
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(row["load"], []).append(row)
    for load, group in groups.items():
        gaps = [r["gap"] if r["gap"] is not None else float("inf") for r in group]
        walls, cpus = [r["wall"] for r in group], [r["cpu"] for r in group]
        lines.append(
            f"| {load} | {len(group)} | {sum(r['status'] == 'optimal' for r in group)} | "
            f"{statistics.median(walls):.1f} / {max(walls):.1f} | "
            f"{statistics.median(cpus):.1f} / {max(cpus):.1f} | "
            f"{100 * statistics.median(gaps):.2f}% / {100 * max(gaps):.2f}% | "
            f"{statistics.median(r['nodes'] or 0 for r in group):.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=12)
    parser.add_argument("--large", type=int, default=4)
    parser.add_argument("--limit", type=float, default=60.0)
    parser.add_argument("--large-limit", type=float, default=30.0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/milp/results.json")
    args = parser.parse_args()
    loads = [("6x4", random_problem(seed, 6, 4, force_coalitions=True), args.limit)
             for seed in range(args.count)]
    loads += [(f"{n}x{m}", instance(9, n, m, k, coalitions=True), args.large_limit)
              for n, m in [(8, 5), (8, 6)] for k in range(args.large)]
    rows = []
    for load, problem, limit in loads:
        row = {"load": load, **solve(problem, limit)}
        rows.append(row)
        print(f"{load} {row['name']}: {row['status']} J {row['utility']:.4f} "
              f"bound {row['bound']:.4f} gap {100 * (row['gap'] or 0):.3f}% "
              f"wall {row['wall']:.1f}s cpu {row['cpu']:.1f}s nodes {row['nodes']}", flush=True)
    args.out.write_text(json.dumps(rows, indent=1))
    print(table(rows))


if __name__ == "__main__":
    main()
