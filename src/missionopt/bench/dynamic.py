"""Bench runs of dynamic scenarios (files with ``[[events]]``) and their summary.

``missionopt simulate`` per (instance, solver, seed), and the per-allocator summary of what
the flights achieved."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

from ..registry import NO_PLANNER
from .rows import mission_row

DYNAMIC_COLUMNS = ("achieved_utility", "clairvoyant_utility", "regret", "replans",
                   "replan_time", "max_replan_time", "max_spread", "unserved_targets")


def execute_dynamic(spec: Any, scenario: Any) -> dict[str, Any]:
    """Simulate ``scenario`` with the spec's allocator: the initial plan's row (as a static
    run's) plus the flight's achieved utility, regret, replans, replanning time and worst
    arrival spread. ``time_limit`` budgets each plan and replan."""
    from ..dynamic import simulate_mission
    from ..pipeline import SolveOptions

    # Dynamic runs need flyable paths: with the bench's planner none they use solve's default.
    planner = spec.planner if spec.planner != NO_PLANNER else SolveOptions().planner
    options = SolveOptions(estimator=spec.estimator, allocator=spec.solver, planner=planner,
                           seed=spec.estimator_seed, time_limit=spec.time_limit,
                           allocator_options=dict(spec.options))
    tic = time.perf_counter()
    result = simulate_mission(scenario, options)
    runtime = time.perf_counter() - tic
    row = mission_row(spec, result.initial, runtime)
    a = result.achieved
    row.update({"flown_planner": planner, "achieved_utility": a["utility"],
                "clairvoyant_utility": a["clairvoyant_utility"], "regret": a["regret"],
                "replans": a["replans"], "replan_time": a["replan_runtime"],
                "max_replan_time": a["max_replan_runtime"], "max_spread": a["max_spread"],
                "unserved_targets": len(a["unserved"]), "events": len(scenario.events)})
    return row


def _mean(values: Sequence[float]) -> float | None:
    return sum(values) / len(values) if values else None


def dynamic_summary(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (suite, solver): runs, means of achieved utility, regret (over runs where it is
    defined), replans and replanning time, the longest replan and the worst arrival spread."""
    cells: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for row in rows:
        if row.get("achieved_utility") is not None:
            cells[(row["suite"], row["solver"])].append(row)
    out = []
    for (suite, solver), cell in sorted(cells.items()):
        regrets = [r["regret"] for r in cell if r.get("regret") is not None]
        out.append({
            "suite": suite, "solver": solver, "runs": len(cell),
            "achieved_utility_mean": _mean([r["achieved_utility"] for r in cell]),
            "regret_mean": _mean(regrets), "regret_runs": len(regrets),
            "replans_mean": _mean([r["replans"] for r in cell]),
            "replan_time_mean": _mean([r["replan_time"] / max(r["replans"], 1) for r in cell]),
            "replan_time_max": max(r["max_replan_time"] for r in cell),
            "max_spread": max(r["max_spread"] for r in cell),
            "unserved_mean": _mean([r["unserved_targets"] for r in cell])})
    return out


def format_dynamic_summary(summary: Sequence[Mapping[str, Any]]) -> str:
    """The dynamic summary as a text table ("" when no run had events)."""
    if not summary:
        return ""

    def fmt(value: Any, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    header = ("suite", "solver", "runs", "achieved", "regret", "(runs)", "replans",
              "replan s", "max replan s", "max spread ms", "unserved")
    lines = [header] + [(
        s["suite"], s["solver"], str(s["runs"]), fmt(s["achieved_utility_mean"], ".2f"),
        fmt(s["regret_mean"], ".2f"), str(s["regret_runs"]), fmt(s["replans_mean"], ".1f"),
        fmt(s["replan_time_mean"], ".2f"), fmt(s["replan_time_max"], ".2f"),
        fmt(1000 * s["max_spread"], ".3g"), fmt(s["unserved_mean"], ".1f"))
        for s in summary]
    widths = [max(len(line[c]) for line in lines) for c in range(len(header))]
    text = ["  ".join(v.ljust(w) if c < 2 else v.rjust(w)
                      for c, (v, w) in enumerate(zip(line, widths, strict=True)))
            for line in lines]
    text.append("dynamic runs (missionopt simulate): means per run; regret = clairvoyant - "
                "achieved utility, over the runs where the hindsight plan is defined; replan "
                "s = mean time per replan")
    return "\n".join(["", "dynamic missions:", *text])
