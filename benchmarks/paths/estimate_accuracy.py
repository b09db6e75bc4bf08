"""How close the estimated leg lengths are to the lengths finally planned.

For random coalition-forcing scenarios, solve with an estimator and a planner, and compare
every flown leg's estimate with the planner's *natural* (shortest flyable, before any
lengthening for simultaneous arrival) length of that leg, flown from the real arrival pose.

    python benchmarks/paths/estimate_accuracy.py [--count 20] [--planner cpso] [--estimator ph-pso]
"""

from __future__ import annotations

import argparse

import numpy as np

from missionopt.bench.generate import generate_scenario
from missionopt.pipeline import SolveOptions, plan


def natural_lengths(coalition_plan, speed: np.ndarray) -> dict[int, float]:
    """Each member's shortest flyable leg, as the planner reports it (empty if it does not)."""
    info = coalition_plan.info
    if "natural_lengths" in info:  # cpso
        return dict(info["natural_lengths"])
    if "reachable_times" in info:  # ipopt: earliest arrival of each member
        out = {}
        for i, (earliest, _latest) in info["reachable_times"].items():
            before = speed[i] * coalition_plan.arrival_times[i] - coalition_plan.leg_lengths[i]
            out[i] = speed[i] * earliest - before
        return out
    return {}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--uavs", type=int, default=5)
    parser.add_argument("--targets", type=int, default=3)
    parser.add_argument("--estimator", default="ph-pso")
    parser.add_argument("--planner", default="cpso")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    errors, first_leg = [], []
    unreported = 0
    for k in range(args.count):
        rng = np.random.default_rng(np.random.SeedSequence(args.seed, spawn_key=(k,)))
        scenario = generate_scenario(rng, uavs=args.uavs, targets=args.targets,
                                     coalitions=True, name=f"acc-{k}")
        mission = plan(scenario, SolveOptions(estimator=args.estimator, planner=args.planner,
                                              allocator="negotiation", seed=k))
        problem, allocation = mission.problem, mission.allocation
        for j, coalition_plan in mission.coalition_plans.items():
            previous = {i: (None if allocation.sequences[i].index(j) == 0 else
                            allocation.sequences[i][allocation.sequences[i].index(j) - 1])
                        for i in coalition_plan.paths}
            natural = natural_lengths(coalition_plan, problem.speed)
            unreported += len(coalition_plan.paths) - len(natural)
            for i, length in natural.items():
                estimate = (problem.start_leg[i, j] if previous[i] is None
                            else problem.leg[i, previous[i], j])
                errors.append((estimate - length) / length)
                first_leg.append(previous[i] is None)
    errors_arr, first = np.abs(np.array(errors)), np.array(first_leg)
    print(f"{args.count} scenarios ({args.uavs} UAVs x {args.targets} targets, coalition-"
          f"forcing), estimator {args.estimator}, planner {args.planner}: {len(errors)} legs"
          f" ({unreported} legs without a reported natural length left out)")
    print("| legs | count | median error | 90th percentile | worst | within 5% |")
    print("|---|---|---|---|---|---|")
    for label, mask in (("all legs", np.ones_like(first)), ("first legs", first),
                        ("later legs", ~first)):
        e = errors_arr[mask]
        if len(e):
            print(f"| {label} | {len(e)} | {np.median(e):.2%} | {np.percentile(e, 90):.2%} | "
                  f"{np.max(e):.2%} | {np.mean(e <= 0.05):.0%} |")


if __name__ == "__main__":
    main()
