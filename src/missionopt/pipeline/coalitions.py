"""Coalition path planning inside a solve: Algorithm 1 line 12's hook, planners, backups."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..allocation import (
    AllocationProblem,
    RoundPlan,
)
from ..budget import Budget, stage_budget, too_short
from ..faults import check_coalition_plan, solver_call
from ..registry import backup_planner
from ..scenario import Scenario
from .options import SolveOptions


class CoalitionPlanning:
    """Plans coalitions in flight order, keeping each UAV's pose and planned length, within
    the solve's ``budget``."""

    def __init__(self, scenario: Scenario, options: SolveOptions, seed: int | None,
                 budget: Budget, world: Any = None,
                 start_lengths: np.ndarray | None = None) -> None:
        from ..geometry import World
        from ..paths import get_planner

        self.scenario = scenario
        self.world = World.from_scenario(scenario) if world is None else world
        self.planner = get_planner(options.planner, **options.planner_options)
        backup = backup_planner(options.planner)
        self.backup = None if backup is None else get_planner(backup)
        self.seed = seed
        self.budget = budget
        self.pose = {i: (u.position, u.heading) for i, u in enumerate(scenario.uavs)}
        self.start_lengths = (np.zeros(len(scenario.uavs)) if start_lengths is None
                              else np.asarray(start_lengths, dtype=float))
        self.length_before = {i: float(a) for i, a in enumerate(self.start_lengths)}
        self.plans: dict[int, Any] = {}
        # Each planned target's members' (pose, length flown) and earliest common arrival
        # when it was planned.
        self.inputs: dict[int, tuple[dict[int, Any], float]] = {}
        self.reused: list[int] = []
        self.elapsed = 0.0
        self.out_of_time = False
        self.notes: list[str] = []
        self.failed: dict[int, str] = {}
        # Legs from a target re-estimated from the UAV's real arrival heading (Algorithm 1
        # line 12 feeding later rounds); None for estimators blind to headings.
        self.reestimator: Any = None
        self.next_rows: dict[tuple[int, int | None], np.ndarray] = {}
        # With legs on demand: each planned member's arrival heading at the target, read by
        # the legs' fill instead of re-estimating whole rows.
        self.legs: Any = None
        self.arrivals: dict[tuple[int, int], float] = {}
        # The model's timing (windows, services, waits) once the problem exists; each
        # planned (or advanced) target's common arrival time, read by the waits after it.
        self.timing: AllocationProblem | None = None
        self.times: dict[int, float] = {}

    def not_before(self, j: int) -> float:
        """The earliest common arrival at j the model allows: its window's earliest time and
        t_a + gap for each wait a -> j on a target already planned (0 on the paper's model)."""
        problem = self.timing
        if problem is None or not problem.timed:
            return 0.0
        return max([float(problem.earliest[j]),
                    *(self.times[a] + gap for a, b, gap in problem.waits
                      if b == j and a in self.times)])

    def plan_target(self, j: int, coalition: tuple[int, ...], budget: Budget) -> Any:
        """The coalition's plan within ``budget`` (its share of the solve's), or None
        (recorded in ``failed``) when no planner finds paths for all members; the members
        then stand at the target, heading along their approach. None, counted out of time,
        when ``budget`` cut the planners short.
        Paths that break the curvature bound or the clearance are kept (for inspection) but
        recorded in ``failed`` too: such a mission cannot be flown."""
        from ..geometry import NoPathError
        from ..paths import MemberState, spawn_seeds
        from ..paths.tables import arrival_sector

        target = self.scenario.targets[j]
        radius = max(self.scenario.uavs[i].min_turn_radius for i in coalition)
        members = [MemberState(uav=i, position=self.pose[i][0], heading=self.pose[i][1],
                               length_before=self.length_before[i],
                               speed=self.scenario.uavs[i].speed,
                               min_turn_radius=self.scenario.uavs[i].min_turn_radius)
                   for i in sorted(coalition)]  # the plan must not depend on the members' order
        seed = None if self.seed is None else spawn_seeds(self.seed + 7919 * j, 1)[0]
        self.inputs[j] = self._state(coalition, j)
        not_before = self.not_before(j)
        timed = {"not_before": not_before} if not_before > 0 else {}
        tic = time.perf_counter()
        planners = [self.planner] + ([self.backup] if self.backup is not None else [])
        unflyable = None  # the first plan whose paths exist but break curvature or clearance
        notes_before = len(self.notes)
        for planner in planners:
            if planner is not self.planner and budget.expired():
                continue  # no time for the backup: the coalition counts as not planned
            try:
                name = str(getattr(planner, "name", type(planner).__name__))
                with solver_call("planner", name, planner):
                    plan = planner.plan(j, target.position, members, self.world,
                                        goal_sector=arrival_sector(target, self.world, radius),
                                        smooth_weight=self.scenario.params.smooth_weight,
                                        seed=seed, budget=budget, **timed)
                plan = check_coalition_plan(name, planner, plan, j, coalition)
                missing, message = [i for i in coalition if i not in plan.paths], plan.message
            except NoPathError as exc:  # a planner that raises instead of reporting
                missing, message = list(coalition), str(exc)
            if not missing and plan.feasible:
                break
            if missing:
                self.notes.append(f"{target.id}: {planner.name} found no flyable path for "
                                  + ", ".join(self.scenario.uavs[i].id for i in missing)
                                  + (f" ({message})" if message else ""))
            else:
                unflyable = unflyable or plan
                self.notes.append(f"{target.id}: {planner.name}'s paths are not flyable"
                                  + (f" ({message})" if message else ""))
        else:
            if budget.expired():
                # Cut short by its budget, not shown unflyable: scored on estimated legs.
                del self.notes[notes_before:]
                self.elapsed += time.perf_counter() - tic
                self.out_of_time = True
                return None
            self.failed[j] = "; ".join(self.notes[-len(planners):])
            if unflyable is None:
                self.elapsed += time.perf_counter() - tic
                self._stand_at(j, coalition)
                return None
            # Keep the unflyable paths in the result (to be inspected); the mission fails.
            plan = unflyable
        if j not in self.failed and planner is not self.planner:
            self.notes.append(f"{target.id}: planned by {planner.name} instead")
        self.elapsed += time.perf_counter() - tic
        self._adopt(j, coalition, plan)
        return plan

    def _state(self, coalition: tuple[int, ...], j: int) -> tuple[dict[int, Any], float]:
        return {i: (self.pose[i], self.length_before[i]) for i in coalition}, self.not_before(j)

    def _stand_at(self, j: int, coalition: tuple[int, ...]) -> None:
        """Members of a coalition nobody could fly stand at the target, heading along their
        approach."""
        target = self.scenario.targets[j].position
        for i in coalition:
            (x, y), heading = self.pose[i]
            dx, dy = target[0] - x, target[1] - y
            self.pose[i] = (target, math.atan2(dy, dx) if dx or dy else heading)

    def _adopt(self, j: int, coalition: tuple[int, ...], plan: Any) -> None:
        self.plans[j] = plan
        for i in coalition:
            self.length_before[i] += float(plan.leg_lengths[i])
            self.pose[i] = (self.scenario.targets[j].position, float(plan.arrival_headings[i]))
        self.times[j] = plan.arrival_time
        self._leave(j, coalition)

    def _leave(self, j: int, coalition: tuple[int, ...]) -> None:
        """Members loiter (fly) while they serve j: the service counts as flown before their
        next leg, which is not lengthened by it (the recursion adds the service itself)."""
        service = 0.0 if self.timing is None else float(self.timing.service[j])
        if service > 0:
            for i in coalition:
                self.length_before[i] += self.scenario.uavs[i].speed * service

    def reuse(self, earlier: CoalitionPlanning, j: int, coalition: tuple[int, ...]) -> bool:
        """Take ``earlier``'s plan of target ``j`` when it was made for the same members
        starting from the same poses and lengths flown as now: it is then exactly what planning
        again would give. False otherwise (a coalition nobody could fly is planned again: how
        far its members got depends on the caller's estimate)."""
        plan = earlier.plans.get(j)
        state = self._state(coalition, j)
        if plan is None or set(plan.paths) != set(coalition) or earlier.inputs.get(j) != state:
            return False
        if j in earlier.failed:  # flown, but not flyable: the mission still fails on it
            self.failed[j] = earlier.failed[j]
        self.inputs[j] = state
        self._adopt(j, coalition, plan)
        self.reused.append(j)
        return True

    def advance_unplanned(self, j: int, coalition: tuple[int, ...], legs: Mapping[int, float]
                          ) -> dict[int, float]:
        """Members fly estimated ``legs`` into j to a synchronised arrival, not before the
        model allows: the lengths flown."""
        speed = {i: self.scenario.uavs[i].speed for i in coalition}
        arrival = max((self.length_before[i] + legs[i]) / speed[i] for i in coalition)
        not_before = self.not_before(j)
        if not_before > arrival:
            arrival = not_before
        grown = {i: float(speed[i] * arrival - self.length_before[i]) for i in coalition}
        for i in coalition:
            self.length_before[i] += grown[i]
        self.times[j] = arrival
        self._leave(j, coalition)
        return grown

    def estimated_leg(self, problem: AllocationProblem, i: int, previous: int | None,
                      j: int) -> float:
        """UAV i's estimated leg into j (the table's start leg less its start length)."""
        own = self.start_lengths[i] if previous is None else 0.0
        return problem.travel_time(i, previous, j) * float(problem.speed[i]) - float(own)

    def feedback(self, problem: AllocationProblem):
        """Algorithm 1 line 12. Once the budget is spent, rounds get synchronised estimates
        instead of planned paths, and the pipeline reports those coalitions as unplanned."""
        self.timing = problem

        def estimated_leg(i: int, previous: int | None, target: int) -> float:
            if self.legs is not None:
                return float(self.legs.get([(i, previous, target)])[0])
            row = self.next_rows.get((i, previous))
            if row is not None:
                return float(row[target])
            return self.estimated_leg(problem, i, previous, target)

        def hook(target: int, coalition: tuple[int, ...],
                 previous: Mapping[int, int | None]) -> dict[int, float] | RoundPlan:
            left = max(problem.n_targets - len(self.plans), 1)
            share = stage_budget(self.budget, "rounds", left=left)
            plan = None
            if self.out_of_time or too_short(share):
                self.out_of_time = True
            else:
                plan = self.plan_target(target, tuple(coalition), share)
            if plan is None:
                return self.advance_unplanned(target, tuple(coalition), {
                    i: estimated_leg(i, previous[i], target) for i in coalition})
            lengths = {i: float(plan.leg_lengths[i]) for i in coalition}
            if self.legs is not None:
                for i in coalition:
                    self.arrivals[(i, target)] = float(plan.arrival_headings[i])
                return RoundPlan(lengths, reposed=tuple(coalition))
            if self.reestimator is None:
                return lengths
            still_open = [k for k in range(problem.n_targets)
                          if k not in self.plans and k != target]
            next_legs = {}
            for i in coalition:
                row = problem.leg[i, target].copy()
                row[still_open] = self.reestimator(i, target, plan.arrival_headings[i],
                                                   still_open, row[still_open])
                next_legs[i] = self.next_rows[(i, target)] = row
            return RoundPlan(lengths, next_legs)

        return hook
