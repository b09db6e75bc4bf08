"""Certified gaps at swarm scale: milp-cg's bound against every allocator's plan, per size.

    python benchmarks/scale/gaps.py run [--instances benchmarks/scale/mc-20x60-s7-000.toml ...]
        [--solvers milp-cg,negotiation,cbba] [--estimator straight] [--planner none]
        [--time-limit 20x60=600,50x150=600,100x300=900] [--out benchmarks/scale/gaps.jsonl]
    python benchmarks/scale/gaps.py table [benchmarks/scale/gaps.jsonl] [--plot gaps.png]

``run`` solves each instance with each solver in its own process (``missionopt solve
INSTANCE --allocator S --estimator E --planner P --time-limit T --seed 0 --json ...``, one
at a time), and appends one row per run to ``--out``: utility, planned utility, bound, status,
wall seconds, the process's peak RSS, the commit and the load average before and after (the
machine is shared: the load says what the wall seconds mean). ``table`` takes the last row of
each (instance, estimator, planner, solver) and prints, per instance and estimator: the
lowest bound any run certified, the best plan, each solver's certified gap (bound - J) /
bound, its wall seconds and peak memory (a solver refused by its documented size limit says
so), milp-cg's planned utility (with a planner) and the load average around its run;
``--plot`` draws the certified gap against the size (N x M) per solver.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from missionopt.results import relative_gap

HERE = Path(__file__).resolve().parent
LIMITS = {"20x60": 600.0, "50x150": 600.0, "100x300": 900.0}


def _size(path: str) -> str:
    match = re.search(r"(\d+)x(\d+)", Path(path).name)
    return match.group(0) if match else Path(path).stem


def _commit() -> str:
    done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, cwd=HERE)
    return done.stdout.strip()


def run(args: argparse.Namespace) -> None:
    limits = dict(LIMITS)
    for item in filter(None, args.time_limit.split(",")):
        size, seconds = item.split("=")
        limits[size] = float(seconds)
    instances = args.instances or sorted(str(p) for p in HERE.glob("mc-*.toml"))
    for instance in instances:
        limit = limits[_size(instance)]
        for solver in args.solvers.split(","):
            with tempfile.TemporaryDirectory() as folder:
                out = Path(folder) / "result.json"
                before = os.getloadavg()
                tick = time.perf_counter()
                child = subprocess.Popen(
                    ["missionopt", "solve", instance, "--allocator", solver, "--estimator",
                     args.estimator, "--planner", args.planner, "--time-limit", str(limit),
                     "--seed", "0", "--json", str(out)],
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                _, status, usage = os.wait4(child.pid, 0)
                wall = time.perf_counter() - tick
                error = child.stderr.read().decode() if child.stderr else ""
                result = json.loads(out.read_text()) if out.exists() else {}
            row = {"instance": Path(instance).name, "size": _size(instance), "solver": solver,
                   "estimator": args.estimator, "planner": args.planner, "time_limit": limit,
                   "exit": os.waitstatus_to_exitcode(status), "status": result.get("status"),
                   "utility": result.get("utility"),
                   "planned_utility": result.get("planned_utility"),
                   "bound": result.get("bound"), "gap": result.get("gap"),
                   "wall": wall, "peak_rss_mb": usage.ru_maxrss / 1024,
                   "cpu": usage.ru_utime + usage.ru_stime, "timings": result.get("timings"),
                   "load_before": before, "load_after": os.getloadavg(),
                   "commit": _commit(), "message": error.strip()[-300:]}
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps({k: row[k] for k in ("instance", "solver", "utility", "bound",
                                                  "wall", "peak_rss_mb", "load_after")}),
                  flush=True)


def _rows(path: str) -> dict[tuple[str, str, str], dict[str, dict]]:
    last: dict[tuple[str, str, str], dict[str, dict]] = defaultdict(dict)
    for line in Path(path).read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            last[(row["instance"], row["estimator"], row["planner"])][row["solver"]] = row
    return last


def table(args: argparse.Namespace) -> None:
    groups = _rows(args.results)
    solvers = sorted({s for runs in groups.values() for s in runs},
                     key=lambda s: (s != "milp-cg", s))
    head = ["instance", "estimator", "bound", "best plan", "planned (milp-cg)"]
    for s in solvers:
        head += [f"{s} gap", f"{s} s", f"{s} MB"]
    head.append("load (milp-cg run)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    points: dict[str, list[tuple[int, float]]] = defaultdict(list)
    for (instance, estimator, _), runs in sorted(
            groups.items(), key=lambda kv: int(kv[0][0].split("x")[0].split("-")[-1])):
        bounds = [r["bound"] for r in runs.values() if r.get("bound") is not None]
        bound = min(bounds) if bounds else None
        plans = [r["utility"] for r in runs.values() if r.get("utility") is not None]
        exact = runs.get("milp-cg", {})
        planned = exact.get("planned_utility")
        cells = [instance, estimator, "-" if bound is None else f"{bound:.2f}",
                 f"{max(plans):.2f}" if plans else "-",
                 "-" if planned is None else f"{planned:.2f}"]
        for s in solvers:
            r = runs.get(s)
            gap = None if r is None else relative_gap(bound, r.get("utility"))
            refused = r is not None and r["exit"] == 2
            cells += ["refused (size limit)" if refused else
                      "-" if gap is None else f"{100 * gap:.2f}%",
                      "-" if r is None else f"{r['wall']:.0f}",
                      "-" if r is None else f"{r['peak_rss_mb']:.0f}"]
            if gap is not None:
                n, m = (int(x) for x in _size(instance).split("x"))
                points[f"{s} ({estimator})"].append((n * m, 100 * gap))
        cells.append(f"{exact['load_before'][0]:.1f}-{exact['load_after'][0]:.1f}"
                     if exact else "-")
        lines.append("| " + " | ".join(cells) + " |")
    print("\n".join(lines))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for label, xy in sorted(points.items()):
            xy.sort()
            ax.plot([x for x, _ in xy], [y for _, y in xy], "o-", label=label)
        ax.set_xscale("log")
        ax.set_xlabel("UAVs x targets")
        ax.set_ylabel("certified gap to milp-cg's bound (%)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    go = sub.add_parser("run")
    go.add_argument("--instances", nargs="*")
    go.add_argument("--solvers", default="milp-cg,negotiation,cbba")
    go.add_argument("--estimator", default="straight")
    go.add_argument("--planner", default="none")
    go.add_argument("--time-limit", default="")
    go.add_argument("--out", default=str(HERE / "gaps.jsonl"))
    show = sub.add_parser("table")
    show.add_argument("results", nargs="?", default=str(HERE / "gaps.jsonl"))
    show.add_argument("--plot")
    args = parser.parse_args()
    (run if args.command == "run" else table)(args)


if __name__ == "__main__":
    sys.exit(main())
