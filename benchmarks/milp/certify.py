"""Certified gaps of the exact method (``milp-cg``) on paper-mc instances, one process.

    python benchmarks/milp/certify.py --time-limit 600 --out benchmarks/milp/certify.jsonl \\
        benchmarks/paper-mc-20/mc-6x10-*.toml
    python benchmarks/milp/certify.py --table benchmarks/milp/certify.jsonl
    python benchmarks/milp/certify.py --gaps negotiation,welfare,pso benchmarks/milp/certify.jsonl

Straight legs, no planner, seed 0. Each line: the instance, status, plan J, certified bound,
gap, wall and CPU seconds (``time.process_time``: the machine is shared, wall times are
inflated), the stages' seconds, the commit and the load average before and after. Instances
already in ``--out`` at the same commit are skipped (resumable); ``--table`` summarises the
last row of each instance.
``--gaps`` runs the named allocators (seed 0, their default budgets) on the instances of result
files and tabulates their certified gaps against the bounds there, per size.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import time
from collections import defaultdict
from pathlib import Path

from missionopt.allocation import AllocationProblem, allocate, evaluate, straight_legs
from missionopt.results import status_word
from missionopt.scenario import load_scenario


def _commit() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, cwd=Path(__file__).parent).stdout.strip()


def _latest(paths: list[Path]) -> list[dict]:
    """The last row of each instance in the files (a rerun supersedes the earlier one)."""
    rows = {}
    for path in paths:
        for line in path.read_text().splitlines():
            if line:
                row = json.loads(line)
                rows[row["instance"]] = row
    return list(rows.values())


def run(paths: list[Path], time_limit: float, out: Path) -> None:
    commit = _commit()
    done = set()
    if out.exists():
        done = {row["instance"] for row in map(json.loads, out.read_text().splitlines())
                if row.get("commit") == commit}
    for path in paths:
        if path.stem in done:
            continue
        scenario = load_scenario(path)
        problem = AllocationProblem.from_scenario(scenario, straight_legs(scenario))
        load = os.getloadavg()[0]
        cpu, wall = time.process_time(), time.perf_counter()
        result = allocate(problem, "milp-cg", seed=0, time_limit=time_limit)
        routes = result.info.get("route_bound", {})
        row = {"instance": path.stem, "targets": problem.n_targets, "time_limit": time_limit,
               "status": status_word(result.termination, result.solution_status),
               "utility": result.info.get("utility"),
               "bound": result.bound, "gap": result.info.get("gap"),
               "lns": result.info.get("lns_utility"), "route_bound": routes.get("bound"),
               "route_converged": routes.get("converged"),
               "milp": result.info.get("milp"), "fixed": result.info.get("fixed"),
               "restarts": result.info.get("restarts"),
               "cpu": time.process_time() - cpu, "wall": time.perf_counter() - wall,
               "timings": result.timings, "commit": commit,
               "load": [load, os.getloadavg()[0]]}
        with out.open("a") as handle:
            handle.write(json.dumps(row) + "\n")
        print(json.dumps({k: row[k] for k in ("instance", "status", "gap", "cpu", "wall")}),
              flush=True)


def table(paths: list[Path]) -> str:
    rows = _latest(paths)
    by_size: dict[int, list[dict]] = defaultdict(list)
    for row in rows:
        by_size[row["targets"]].append(row)
    lines = ["| size | runs | budget s | proven | gap median | gap max | wall median s | "
             "CPU median s | commits |", "|---|---|---|---|---|---|---|---|---|"]
    for m in sorted(by_size):
        group = by_size[m]
        gaps = [r["gap"] for r in group if r["gap"] is not None]
        proven = sum(r["status"] == "optimal" for r in group)
        budgets = sorted({r["time_limit"] for r in group})
        lines.append(
            f"| 6 x {m} | {len(group)} | {'/'.join(f'{b:g}' for b in budgets)} | {proven} | "
            f"{100 * statistics.median(gaps):.4f}% | {100 * max(gaps):.4f}% | "
            f"{statistics.median(r['wall'] for r in group):.1f} | "
            f"{statistics.median(r['cpu'] for r in group):.1f} | "
            f"{', '.join(sorted({r.get('commit', '?') for r in group}))} |")
    return "\n".join(lines)


def gaps(paths: list[Path], solvers: list[str], folder: Path) -> str:
    rows = _latest(paths)
    by_size: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row in rows:
        if row["bound"] is None:
            continue
        scenario = load_scenario(folder / f"{row['instance']}.toml")
        problem = AllocationProblem.from_scenario(scenario, straight_legs(scenario))
        for solver in solvers:
            result = allocate(problem, solver, seed=0)
            verdict = evaluate(problem, result.allocation)
            gap = math.inf if not verdict.feasible else (
                (row["bound"] - verdict.utility) / max(abs(row["bound"]), 1e-9))
            by_size[row["targets"]][solver].append(gap)
        by_size[row["targets"]]["milp-cg"].append(row["gap"])
    names = [*solvers, "milp-cg"]
    lines = ["| size | runs | " + " | ".join(f"{s} gap median (max)" for s in names) + " |",
             "|---|---|" + "---|" * len(names)]
    for m in sorted(by_size):
        cells = []
        for s in names:
            values = by_size[m][s]
            finite = [v for v in values if math.isfinite(v)]
            infeasible = len(values) - len(finite)
            cell = (f"{100 * statistics.median(values):.2f}% ({100 * max(finite):.2f}%)"
                    if not infeasible else f"- ({infeasible} infeasible)")
            cells.append(cell)
        lines.append(f"| 6 x {m} | {len(by_size[m]['milp-cg'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path)
    parser.add_argument("--time-limit", type=float, default=600.0)
    parser.add_argument("--out", type=Path, default=Path("certify.jsonl"))
    parser.add_argument("--table", action="store_true", help="summarise result files")
    parser.add_argument("--gaps", help="allocators (comma-separated) to score against the bounds")
    parser.add_argument("--instances", type=Path, default=Path("benchmarks/paper-mc-20"),
                        help="the folder of the result files' instances (for --gaps)")
    args = parser.parse_args()
    if args.table:
        print(table(args.paths))
    elif args.gaps:
        print(gaps(args.paths, args.gaps.split(","), args.instances))
    else:
        run(args.paths, args.time_limit, args.out)


if __name__ == "__main__":
    main()
