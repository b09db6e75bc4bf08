"""Fig. 6 at the paper's size: summarise a ``missionopt bench`` folder of straight and ph-pso runs.

    for m in 10 15 20 25 30; do
      missionopt generate --uavs 6 --targets $m --count 100 --seed $m --obstacles 4 \
                          --out paper-mc-100/m$m
    done
    for m in 10 15 20 25 30; do
      for e in ph-pso straight; do
        missionopt bench --instances paper-mc-100/m$m --solvers negotiation --estimator $e \
                         --planner cpso --jobs 2 --time-limit 600 --out fig6 --resume
      done
    done
    python benchmarks/scale/fig6.py fig6/results.jsonl [--plot fig6.png]

Prints, per number of targets: runs, feasible runs, mean planned mission time and planned
utility over the instances both estimators planned feasibly (paired), the mean paired
difference PH - straight with its 95% confidence half-width (1.96 standard errors), and the
mean runtime per run. ``--plot`` draws both panels of the paper's Fig. 6 (mission time,
utility) against the number of targets.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from statistics import mean, stdev


def _ok(r: dict) -> bool:
    return bool(r.get("feasible")) and r.get("planned_utility") is not None


def _paired(s: dict, p: dict, column: str, keys: list[str]) -> tuple[float, float]:
    """Mean of PH - straight over ``keys`` and its 95% half-width."""
    diffs = [p[k][column] - s[k][column] for k in keys]
    if len(diffs) < 2:
        return (diffs[0] if diffs else math.nan), math.nan
    return mean(diffs), 1.96 * stdev(diffs) / math.sqrt(len(diffs))


def summarise(rows: list[dict]) -> list[dict]:
    by: dict[tuple[int, str], dict[str, dict]] = defaultdict(dict)
    for r in rows:
        by[(r["n_targets"], r["estimator"])][r["instance"]] = r
    out = []
    for m in sorted({m for m, _ in by}):
        s, p = by.get((m, "straight"), {}), by.get((m, "ph-pso"), {})
        both = [k for k in s if k in p and _ok(s[k]) and _ok(p[k])]
        line = {"targets": m, "runs": (len(s), len(p)),
                "feasible": (sum(map(_ok, s.values())), sum(map(_ok, p.values()))),
                "paired": len(both),
                "runtime": (mean(r["runtime"] for r in s.values()) if s else math.nan,
                            mean(r["runtime"] for r in p.values()) if p else math.nan)}
        for column in ("mission_time", "planned_utility"):
            line[column] = (mean(s[k][column] for k in both) if both else math.nan,
                            mean(p[k][column] for k in both) if both else math.nan)
            line[column + "_diff"] = _paired(s, p, column, both)
        out.append(line)
    return out


def _table(lines: list[dict]) -> str:
    head = ("| targets | runs (straight / PH) | feasible (straight / PH, paired) | "
            "straight: mission time (s) | PH: mission time (s) | PH - straight (s) | "
            "straight: planned utility | PH: planned utility | PH - straight | "
            "runtime per run (s, straight / PH) |\n|---|---|---|---|---|---|---|---|---|---|")
    body = []
    for x in lines:
        dt, dt_ci = x["mission_time_diff"]
        du, du_ci = x["planned_utility_diff"]
        body.append(
            f"| {x['targets']} | {x['runs'][0]} / {x['runs'][1]} | {x['feasible'][0]} / "
            f"{x['feasible'][1]} ({x['paired']}) | {x['mission_time'][0]:.1f} | "
            f"{x['mission_time'][1]:.1f} | {dt:+.1f} ± {dt_ci:.1f} | "
            f"{x['planned_utility'][0]:.1f} | {x['planned_utility'][1]:.1f} | "
            f"{du:+.1f} ± {du_ci:.1f} | {x['runtime'][0]:.1f} / {x['runtime'][1]:.1f} |")
    return "\n".join([head, *body])


def _plot(lines: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    targets = [x["targets"] for x in lines]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    panels = (("mission_time", "(a) average mission completion time (s)"),
              ("planned_utility", "(b) average system utility"))
    for ax, (column, title) in zip(axes, panels, strict=True):
        for k, (label, style) in enumerate((("straight line", "o--"), ("PH curve", "s-"))):
            ax.plot(targets, [x[column][k] for x in lines], style, label=label)
        ax.set_xticks(targets)
        ax.set_xlabel("number of targets")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    paired = ", ".join(str(x["paired"]) for x in lines)
    fig.suptitle(f"6 UAVs, planned (negotiation + cpso), instances both planned: {paired}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", help="a bench folder's results.jsonl")
    parser.add_argument("--plot", help="write the two-panel figure here (png)")
    args = parser.parse_args()
    with open(args.results) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    lines = summarise(rows)
    print(_table(lines))
    if args.plot:
        _plot(lines, args.plot)


if __name__ == "__main__":
    main()
