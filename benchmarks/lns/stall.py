"""lns's stall criterion, A/B: the old rule (``max_stall=500`` iterations alone, which never
ended a default run) against the defaults (20 quiet iterations and half the time so far),
instance by instance in turn so that both see the same machine load.

Usage::

    python benchmarks/lns/stall.py [--out benchmarks/lns/stall.jsonl] [--seed 0]

Straight-line legs, lns with its default budget (10 s + 10x the negotiation's runtime), on
``benchmarks/small`` and ``benchmarks/paper-mc``. One row per run (CPU seconds by
``time.process_time``, wall seconds, iterations, what stopped it, utility); a summary per suite
at the end.
"""

from __future__ import annotations

import argparse
import glob
import json
import statistics
import time
from pathlib import Path

from missionopt.allocation import AllocationProblem, allocate, evaluate
from missionopt.scenario import load_scenario

RULES = {"old": {"max_stall": 500, "stall_share": 0.0}, "new": {}}


def summary(rows: list[dict]) -> None:
    pairs: dict[str, dict[str, dict]] = {}
    for row in rows:
        pairs.setdefault(row["instance"], {})[row["rule"]] = row
    for suite in ("small", "paper-mc"):
        keys = [k for k, v in pairs.items() if f"/{suite}/" in f"/{k}" and len(v) == 2]
        if not keys:
            continue
        old = [pairs[k]["old"] for k in keys]
        new = [pairs[k]["new"] for k in keys]
        tol = [1e-9 * abs(o["utility"]) for o in old]
        worse = sum(n["utility"] < o["utility"] - t for n, o, t in zip(new, old, tol, strict=True))
        better = sum(n["utility"] > o["utility"] + t for n, o, t in zip(new, old, tol, strict=True))
        print(f"{suite}: {len(keys)} instances, {sum(n['stopped'] == 'stall' for n in new)} "
              f"stopped by the stall criterion; CPU {sum(n['cpu'] for n in new):.0f} s against "
              f"{sum(o['cpu'] for o in old):.0f} s; median wall "
              f"{statistics.median(n['wall'] for n in new):.1f} s against "
              f"{statistics.median(o['wall'] for o in old):.1f} s; utility worse on {worse}, "
              f"better on {better}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/lns/stall.jsonl"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    paths = (sorted(glob.glob("benchmarks/small/cf-*.toml"))
             + sorted(glob.glob("benchmarks/paper-mc/mc-*.toml")))
    rows = []
    with args.out.open("w") as out:
        for path in paths:
            problem = AllocationProblem.from_scenario(load_scenario(path))
            for rule, options in RULES.items():
                wall, cpu = time.perf_counter(), time.process_time()
                result = allocate(problem, "lns", seed=args.seed, **options)
                row = {"instance": path, "rule": rule, "wall": time.perf_counter() - wall,
                       "cpu": time.process_time() - cpu,
                       "iterations": result.info["iterations"],
                       "stopped": result.info.get("stopped"),
                       "start": result.info["start_utility"],
                       "utility": evaluate(problem, result.allocation).utility,
                       "trajectory": result.info["trajectory"]}
                rows.append(row)
                out.write(json.dumps(row) + "\n")
                out.flush()
    summary(rows)


if __name__ == "__main__":
    main()
