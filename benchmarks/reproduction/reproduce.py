"""Run the paper's worked examples (Sections 5.1 and 5.2) and print the numbers that
docs/reproduction.md sets beside the paper's.

    python benchmarks/reproduction/reproduce.py [--seed 0] [--planner cpso]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from missionopt.pipeline import SolveOptions, plan
from missionopt.scenario import load_scenario

MODELS = Path(__file__).resolve().parents[2] / "models"


def describe(name: str, estimator: str, planner: str, seed: int) -> list[str]:
    mission = plan(load_scenario(MODELS / name),
                   SolveOptions(estimator=estimator, planner=planner, seed=seed))
    ids = mission.allocation.to_ids(mission.problem)
    rows = [f"### {name}, estimator {estimator}, planner {planner}, seed {seed}", ""]
    for r in mission.result.rounds or []:
        rows.append(f"- round {r['round']}: manager {r['manager']}, target {r['target']}, "
                    f"coalition {r['coalition']}")
    for target, members in ids["coalitions"].items():
        plan_j = mission.coalition_plans.get(mission.problem.target_ids.index(target))
        lengths = "" if plan_j is None else ", path lengths from start " + ", ".join(
            f"{mission.problem.uav_ids[i]} {mission.scenario.uavs[i].speed * t:.1f} m"
            for i, t in plan_j.arrival_times.items())
        spread = "" if plan_j is None else f", spread {plan_j.spread * 1000:.3f} ms"
        rows.append(f"- {target}: {members}{lengths}{spread}")
    idle = [u for u, seq in ids["sequences"].items() if not seq]
    rows.append(f"- unassigned UAVs: {idle or 'none'}")
    est, planned = mission.estimated, mission.planned
    rows.append(f"- estimated: utility {est.utility:.2f}, mission time {est.mission_time:.2f} s")
    if planned is not None:
        rows.append(f"- planned: utility {planned.utility:.2f}, mission time "
                    f"{planned.mission_time:.2f} s")
    rows.append(f"- runtime {mission.timings['total']:.2f} s")
    return [*rows, ""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--planner", default="cpso")
    args = parser.parse_args()
    lines: list[str] = []
    lines += describe("paper_5_1.toml", "ph-pso", args.planner, args.seed)
    lines += describe("paper_5_2.toml", "straight", args.planner, args.seed)
    lines += describe("paper_5_2.toml", "ph-pso", args.planner, args.seed)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
