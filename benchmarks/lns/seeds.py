"""lns over several seeds against proven optima (issue 9's worst-gap target, seed by seed).

``missionopt bench`` runs each solver once, with one seed; lns is stochastic, so its worst gap
needs several seeds per instance. The optima in ``benchmarks/lns/optima.json`` were proven by
the MILP (started from an lns plan, which only lets it prune earlier; limits of 300 s, 420 s for
``cf-8x6-s986-001``), for ``benchmarks/lns/coalition`` and ``benchmarks/lns/extra``.

Usage::

    python benchmarks/lns/seeds.py [--seeds 0,1] [--optima benchmarks/lns/optima.json]
        [--only PATTERN] [--out benchmarks/lns/seeds.json]

Each run is lns with its default budget (10 s + 10x negotiation's runtime), one at a time.
Prints one line per instance (gap per seed, seconds to the final plan) and a summary.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

from missionopt.allocation import AllocationProblem, allocate, evaluate
from missionopt.scenario import load_scenario


def run(path: str, optimum: float, seeds: list[int]) -> dict[str, Any]:
    problem = AllocationProblem.from_scenario(load_scenario(path))
    runs = []
    for seed in seeds:
        result = allocate(problem, "lns", seed=seed)
        utility = evaluate(problem, result.allocation).utility
        gap = None if utility is None else max(0.0, optimum - utility) / abs(optimum)
        runs.append({"seed": seed, "utility": utility, "gap": gap,
                     "seconds_to_final": result.info["trajectory"][-1][0],
                     "restarts": result.info["restarts"],
                     "iterations": result.info["iterations"]})
    return {"instance": path, "optimum": optimum, "runs": runs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--optima", type=Path, default=Path("benchmarks/lns/optima.json"))
    parser.add_argument("--only", default="", help="only instances whose path contains this")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/lns/seeds.json"))
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    optima = json.loads(args.optima.read_text())
    rows = []
    for path, known in optima.items():
        if args.only not in path:
            continue
        row = run(path, known["optimum"], seeds)
        rows.append(row)
        cells = " ".join(f"{100 * r['gap']:6.2f}% ({r['seconds_to_final']:4.1f} s)"
                         for r in row["runs"])
        print(f"{Path(path).stem:22s} {cells}", flush=True)
    gaps = [r["gap"] for row in rows for r in row["runs"]]
    missing = sum(g is None for g in gaps)
    found = [g for g in gaps if g is not None]
    summary = {"runs": len(gaps), "infeasible": missing,
               "median_gap": statistics.median(found) if found else None,
               "worst_gap": max(found) if found else None,
               "runs_over_3pct": sum(g > 0.03 for g in found),
               "runs_at_optimum": sum(g < 1e-6 for g in found)}
    print(json.dumps(summary))
    args.out.write_text(json.dumps({"seeds": seeds, "summary": summary, "rows": rows},
                                   indent=1))


if __name__ == "__main__":
    main()
