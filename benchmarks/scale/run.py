"""Swarm scale: the default pipeline (ph-pso, negotiation, cpso) from 6 x 30 to 100 x 300.

    python benchmarks/scale/run.py [--sizes 6x30,20x60,50x150,100x300] [--eager 6x30,20x60]
                                   [--backend numba] [--out benchmarks/scale/results]

For each size it generates one instance (``missionopt generate --uavs N --targets M --count 1
--seed 7``), then solves it in a fresh process with the fast legs (on demand, free-space
table) and, for the sizes in ``--eager``, with today's eager path (``MISSIONOPT_FAST_LEGS=0``)
side by side, so the speed-up is a ratio measured in the same run. Each child reports its
seconds per stage, peak RSS, distinct legs, estimated and planned utility; a fast child also
re-estimates every leg it fetched with the full estimator (the eager path's answer to the
same query and seed) and reports the relative differences. Writes ``results.json``,
``results.md`` (the table) and ``runtime.png`` (log-log wall and CPU seconds against N*M).
The fast path runs the PH kernels of ``--backend`` (default numba); today's eager path runs
the numpy kernels.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, math, resource, sys, time
import numpy as np
from missionopt.pipeline import plan
from missionopt.scenario import load_scenario
from missionopt.limits import distinct_legs, instance_size

scenario = load_scenario(sys.argv[1])
tic = time.perf_counter()
mission = plan(scenario)
wall = time.perf_counter() - tic
out = {"wall": wall, "cpu": mission.cpu_time, "timings": mission.timings,
       "distinct_legs": distinct_legs(instance_size(scenario)),
       "legs_estimated": mission.legs_estimated,
       "estimated_utility": mission.utility,
       "planned_utility": None if mission.planned is None else mission.planned.utility,
       "feasible": mission.feasible, "unplanned": len(mission.unplanned),
       "coalitions": {str(k): list(v) for k, v in mission.allocation.coalitions.items()}}
legs = mission.on_demand
if legs is not None:
    answers = list(legs.fill.cache.values())
    out["from_table"] = sum(a.status == "free-space-table" for a in answers)
    out["queries"] = len(answers)
if legs is not None and sys.argv[2] == "compare":
    from missionopt.paths import get_estimator
    from missionopt.paths.tables import LegsFromPoses

    fill = legs.fill
    full = LegsFromPoses(scenario, get_estimator("ph-pso", freespace=False), fill.world,
                         fill.seed, fill.arrivals)
    requests = list(legs.known)
    fast = np.array([legs.known[r] for r in requests])
    tic = time.perf_counter()
    eager = np.array(full(requests))
    out["compare_seconds"] = time.perf_counter() - tic
    diff = np.abs(fast - eager) / eager
    table = diff[diff > 0]
    out["leg_error"] = {"legs": len(requests), "differ": int(table.size),
                        "median": float(np.median(diff)), "p95": float(np.percentile(diff, 95)),
                        "max": float(diff.max()),
                        "table_median": float(np.median(table)) if table.size else 0.0,
                        "table_p95": float(np.percentile(table, 95)) if table.size else 0.0}
out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(out))
"""


def run_child(instance: Path, fast: bool, compare: bool, backend: str) -> dict:
    # Today's path: the eager table on the numpy kernels.
    env = {**os.environ, "MISSIONOPT_FAST_LEGS": "1" if fast else "0",
           "MISSIONOPT_PH_BACKEND": backend if fast else "numpy"}
    done = subprocess.run([sys.executable, "-c", CHILD, str(instance),
                           "compare" if compare else "plain"],
                          capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1:]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def generate(out: Path, n: int, m: int) -> Path:
    folder = out / "instances"
    subprocess.run([sys.executable, "-m", "missionopt", "generate", "--uavs", str(n),
                    "--targets", str(m), "--count", "1", "--seed", "7", "--out", str(folder)],
                   check=True, capture_output=True)
    return folder / f"mc-{n}x{m}-s7-000.toml"


def table(rows: list[dict]) -> str:
    head = ("| size | N*M | distinct legs | legs estimated | from table | path | estimate s | "
            "allocate s | plan s | total s | CPU s | peak RSS MB | estimated utility | "
            "planned utility |")
    lines = [head, "|" + "---|" * 14]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['size']} | {r['nm']} | | | | {r['path']} | error: "
                         f"{' '.join(r['error'])} ||||||||")
            continue
        t = r["timings"]
        est = "-" if r["estimated_utility"] is None else f"{r['estimated_utility']:.2f}"
        planned = "-" if r["planned_utility"] is None else f"{r['planned_utility']:.2f}"
        lines.append(
            f"| {r['size']} | {r['nm']} | {r['distinct_legs']} | "
            f"{r['legs_estimated'] if r['legs_estimated'] is not None else 'all + rows'} | "
            f"{r.get('from_table', '-')} | "
            f"{r['path']} | {t.get('estimate', 0):.1f} | {t.get('allocate', 0):.1f} | "
            f"{t.get('plan', 0):.1f} | {t['total']:.1f} | {r['cpu']:.1f} | "
            f"{r['peak_rss_mb']:.0f} | "
            f"{est} | {planned} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for name, marker in (("fast", "o"), ("eager", "s")):
        done = [r for r in rows if r["path"] == name and "error" not in r]
        for key, style, what in (("wall", "-", "wall"), ("cpu", "--", "CPU")):
            pts = sorted((r["nm"], r[key]) for r in done)
            if pts:
                ax.loglog(*zip(*pts, strict=True), marker=marker, linestyle=style,
                          label=f"{name} ({what} s)")
    for seconds, (n, m) in ((3, (6, 30)), (15, (20, 60)), (60, (50, 150)), (180, (100, 300))):
        ax.scatter([n * m], [seconds], marker="_", s=200, color="red")
    ax.set_xlabel("UAVs x targets (N*M)")
    ax.set_ylabel("solve time (s)")
    ax.set_title("default pipeline (ph-pso, negotiation, cpso); red: targets")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="6x30,20x60,50x150,100x300")
    parser.add_argument("--eager", default="6x30,20x60")
    parser.add_argument("--compare", default="6x30,20x60,50x150,100x300",
                        help="sizes whose fast legs are re-estimated by the full estimator")
    parser.add_argument("--backend", default=os.environ.get("MISSIONOPT_PH_BACKEND", "numba"),
                        help="PH kernels of the fast path (the eager path runs numpy)")
    parser.add_argument("--out", default="benchmarks/scale/results")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    eager = set(filter(None, args.eager.split(",")))
    compare = set(filter(None, args.compare.split(",")))
    rows: list[dict] = []
    for size in args.sizes.split(","):
        n, m = (int(v) for v in size.split("x"))
        instance = generate(out, n, m)
        for path in ("fast", "eager") if size in eager else ("fast",):
            row = {"size": size, "nm": n * m, "path": path,
                   **run_child(instance, path == "fast", path == "fast" and size in compare,
                               args.backend)}
            rows.append(row)
            print(json.dumps(row), flush=True)
            (out / "results.json").write_text(json.dumps(rows, indent=1) + "\n")
    (out / "results.md").write_text(table(rows) + "\n")
    plot(rows, out / "runtime.png")
    print(table(rows))


if __name__ == "__main__":
    main()
