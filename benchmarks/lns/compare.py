"""lns vs negotiation vs the MILP's certified bound (issue 9's targets).

Three parts, straight-line legs throughout, every utility from the one evaluator:

* ``coalition``: coalition-forcing instances (``missionopt generate --coalitions``) of 5-8 UAVs x
  4-6 targets; gap = (MILP bound - utility) / |MILP bound| for negotiation, lns and the MILP's
  own incumbent, with runtimes. The reference MILP starts from lns's plan; "best known" is the
  best plan any of the three found.
* ``paper-mc``: the paper's Monte Carlo sizes, 6 UAVs x 10-30 targets; lns's improvement over
  negotiation per size (the MILP proves nothing there).
* ``large``: 30 UAVs x 100 targets under a 60 s budget.

Usage::

    python benchmarks/lns/compare.py [--parts coalition,paper-mc,large] [--count 2]
        [--milp-limit 120] [--seed 9] [--out benchmarks/lns/results.json]

Instances are drawn in memory with ``missionopt.bench.generate_scenario`` from
``SeedSequence(seed, spawn_key=(N, M, k))``. lns runs with its default budget (10 s + 10x the
negotiation's runtime, stopping early after 150 iterations without improvement) and seed 0.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from missionopt.allocation import AllocationProblem, allocate, evaluate
from missionopt.allocation.lns import DEFAULT_BASE_SECONDS, DEFAULT_NEGOTIATION_FACTOR
from missionopt.bench.generate import generate_scenario
from missionopt.results import status_word

COALITION_SIZES = [(5, 4), (6, 4), (6, 5), (7, 5), (8, 5), (8, 6)]
PAPER_SIZES = [(6, 10), (6, 15), (6, 20), (6, 25), (6, 30)]


def instance(seed: int, uavs: int, targets: int, k: int, coalitions: bool) -> AllocationProblem:
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(uavs, targets, k)))
    scenario = generate_scenario(rng, uavs=uavs, targets=targets, obstacles=0,
                                 coalitions=coalitions, name=f"{uavs}x{targets}-{k}")
    return AllocationProblem.from_scenario(scenario)


def run(problem: AllocationProblem, solver: str, **options: Any) -> dict[str, Any]:
    tick = time.perf_counter()
    result = allocate(problem, solver, seed=0, **options)
    seconds = time.perf_counter() - tick
    verdict = evaluate(problem, result.allocation)
    return {"utility": verdict.utility,
            "status": status_word(result.termination, result.solution_status), "seconds": seconds,
            "bound": result.bound, "iterations": result.info.get("iterations"),
            "allocation": result.allocation}


def gap(bound: float, utility: float | None) -> float | None:
    return None if utility is None else max(0.0, bound - utility) / max(1e-12, abs(bound))


def coalition_part(seed: int, count: int, milp_limit: float) -> list[dict[str, Any]]:
    rows = []
    for uavs, targets in COALITION_SIZES:
        for k in range(count):
            problem = instance(seed, uavs, targets, k, coalitions=True)
            neg = run(problem, "negotiation")
            lns = run(problem, "lns")
            # The reference: the MILP started from lns's plan (its bound is certified whatever
            # the start; the start only lets HiGHS prune from the first node).
            milp = run(problem, "milp", time_limit=milp_limit, start=lns["allocation"])
            bound = milp["bound"]
            budget = DEFAULT_BASE_SECONDS + DEFAULT_NEGOTIATION_FACTOR * neg["seconds"]
            best = max(u for u in (milp["utility"], lns["utility"], neg["utility"])
                       if u is not None)
            row = {"size": f"{uavs}x{targets}", "k": k, "negotiation": neg, "lns": lns,
                   "milp": milp, "gap_negotiation": gap(bound, neg["utility"]),
                   "gap_lns": gap(bound, lns["utility"]), "gap_milp": gap(bound, milp["utility"]),
                   "best_known": best, "lns_below_best": gap(best, lns["utility"]),
                   "lns_budget": budget, "lns_budget_ok": lns["seconds"] <= budget + 0.5}
            rows.append(row)
            print(f"{row['size']} #{k}: neg {neg['utility']:.3f} lns {lns['utility']:.3f} "
                  f"milp {milp['utility']} bound {bound:.3f} ({milp['status']}) "
                  f"gaps {row['gap_negotiation']:.4f} {row['gap_lns']:.4f} | "
                  f"{neg['seconds']:.3f}s {lns['seconds']:.1f}s {milp['seconds']:.1f}s",
                  flush=True)
    return rows


def paper_part(seed: int, count: int) -> list[dict[str, Any]]:
    rows = []
    for uavs, targets in PAPER_SIZES:
        for k in range(count):
            problem = instance(seed, uavs, targets, k, coalitions=False)
            neg = run(problem, "negotiation")
            lns = run(problem, "lns")
            improvement = (lns["utility"] - neg["utility"]) / abs(neg["utility"])
            rows.append({"size": f"{uavs}x{targets}", "k": k, "negotiation": neg, "lns": lns,
                         "improvement": improvement})
            print(f"{uavs}x{targets} #{k}: neg {neg['utility']:.3f} lns {lns['utility']:.3f} "
                  f"(+{100 * improvement:.2f}%) {neg['seconds']:.3f}s {lns['seconds']:.1f}s",
                  flush=True)
    return rows


def large_part(seed: int) -> list[dict[str, Any]]:
    problem = instance(seed, 30, 100, 0, coalitions=False)
    neg = run(problem, "negotiation")
    lns = run(problem, "lns", time_limit=60.0)
    improvement = (lns["utility"] - neg["utility"]) / abs(neg["utility"])
    print(f"30x100: neg {neg['utility']:.3f} lns {lns['utility']:.3f} (+{100 * improvement:.2f}%) "
          f"{neg['seconds']:.2f}s {lns['seconds']:.1f}s", flush=True)
    return [{"size": "30x100", "negotiation": neg, "lns": lns, "improvement": improvement}]


def summary(results: dict[str, list[dict[str, Any]]]) -> str:
    lines = []
    if results.get("coalition"):
        lines += ["| size | n | MILP proved | negotiation gap median / worst | "
                  "lns gap median / worst | lns below best known, worst | "
                  "negotiation s | lns s (median / max) | MILP s (median) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        groups: dict[str, list[dict[str, Any]]] = {}
        for row in results["coalition"]:
            groups.setdefault(row["size"], []).append(row)
        every = results["coalition"]
        for size, rows in [*groups.items(), ("all", every)]:
            neg = [r["gap_negotiation"] for r in rows]
            lns = [r["gap_lns"] for r in rows]
            lns_seconds = [r["lns"]["seconds"] for r in rows]
            proved = sum(r["milp"]["status"] == "optimal" for r in rows)
            lines.append(
                f"| {size} | {len(rows)} | {proved} | {100 * statistics.median(neg):.2f}% / "
                f"{100 * max(neg):.2f}% | {100 * statistics.median(lns):.2f}% / "
                f"{100 * max(lns):.2f}% | {100 * max(r['lns_below_best'] for r in rows):.2f}% | "
                f"{statistics.median(r['negotiation']['seconds'] for r in rows):.3f} | "
                f"{statistics.median(lns_seconds):.1f} / {max(lns_seconds):.1f} | "
                f"{statistics.median(r['milp']['seconds'] for r in rows):.1f} |")
        lines.append("")
    for part in ("paper-mc", "large"):
        if results.get(part):
            lines += ["| size | n | lns vs negotiation: mean / min improvement | "
                      "never worse | negotiation s | lns s (median) |", "|---|---|---|---|---|---|"]
            groups = {}
            for row in results[part]:
                groups.setdefault(row["size"], []).append(row)
            for size, rows in groups.items():
                imp = [r["improvement"] for r in rows]
                lines.append(
                    f"| {size} | {len(rows)} | {100 * statistics.mean(imp):.2f}% / "
                    f"{100 * min(imp):.2f}% | {all(i >= -1e-12 for i in imp)} | "
                    f"{statistics.median(r['negotiation']['seconds'] for r in rows):.3f} | "
                    f"{statistics.median(r['lns']['seconds'] for r in rows):.1f} |")
            lines.append("")
    return "\n".join(lines)


def _plan_json(value: Any) -> Any:
    """Plans go into the results file as their sequences (UAV index -> target indices)."""
    sequences = getattr(value, "sequences", None)
    if sequences is None:
        raise TypeError(f"not JSON serialisable: {type(value).__name__}")
    return [list(seq) for seq in sequences]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default="coalition,paper-mc,large")
    parser.add_argument("--count", type=int, default=2, help="instances per size")
    parser.add_argument("--milp-limit", type=float, default=120.0,
                        help="seconds for the reference MILP (its bound certifies the gaps)")
    parser.add_argument("--seed", type=int, default=9)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/lns/results.json"))
    args = parser.parse_args()
    parts = args.parts.split(",")
    results: dict[str, list[dict[str, Any]]] = {}
    if "coalition" in parts:
        results["coalition"] = coalition_part(args.seed, args.count, args.milp_limit)
    if "paper-mc" in parts:
        results["paper-mc"] = paper_part(args.seed, args.count)
    if "large" in parts:
        results["large"] = large_part(args.seed)
    args.out.write_text(json.dumps(results, indent=1, default=_plan_json))
    print(summary(results))


if __name__ == "__main__":
    main()
