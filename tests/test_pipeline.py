"""The hierarchical pipeline on straight-line estimates (no geometry needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from missionopt.allocation import evaluate
from missionopt.cli import main
from missionopt.pipeline import SolveOptions, flight_order, plan
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import load_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"
REQUIRED_KEYS = {"coalitions", "sequences", "unserved", "consumption", "utility",
                 "mission_time", "arrival_times", "feasible", "violations", "status", "bound",
                 "gap", "rounds", "timings", "estimated", "planned", "paths", "tracks"}


def test_paper_first_round_with_straight_estimates() -> None:
    mission = plan(load_scenario(MODELS / "paper_5_1.toml"),
                   SolveOptions(estimator="straight", planner="none"))
    first = mission.result.rounds[0]
    assert first["manager"] == "U5"
    assert set(first["coalition"]) == {"U2", "U4", "U5"}
    assert mission.feasible
    assert mission.estimated.utility == pytest.approx(
        evaluate(mission.problem, mission.allocation).utility)


def test_solve_json_has_the_fixed_keys(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    code = main(["solve", str(MODELS / "paper_5_2.toml"), "--estimator", "straight",
                 "--planner", "none", "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert set(doc) >= REQUIRED_KEYS
    assert {frozenset(m) for m in doc["coalitions"].values()} == {
        frozenset({"U1", "U3"}), frozenset({"U2", "U4"})}
    assert doc["feasible"] is True and doc["status"] == "feasible"
    assert doc["bound"] is None and doc["gap"] is None
    assert doc["mission_time"] == max(doc["arrival_times"].values())


def test_infeasible_mission_exits_3_with_reason(tmp_path: Path) -> None:
    text = (MODELS / "paper_5_2.toml").read_text().replace(
        "requirement = [4, 4]\nvalue = 90.0", "requirement = [9, 4]\nvalue = 90.0")
    scenario_file = tmp_path / "short.toml"
    scenario_file.write_text(text)
    out = tmp_path / "r.json"
    code = main(["solve", str(scenario_file), "--estimator", "straight", "--planner", "none",
                 "--json", str(out)])
    assert code == 3
    doc = json.loads(out.read_text())
    assert doc["feasible"] is False and doc["status"] == "infeasible"
    assert "T2" in doc["reason"] and doc["utility"] is None


def test_flight_order_respects_sequences() -> None:
    mission = plan(load_scenario(MODELS / "forest_fire.toml"),
                   SolveOptions(estimator="straight", planner="none"))
    order = flight_order(mission.allocation, mission.estimated.arrival_times)
    position = {j: n for n, j in enumerate(order)}
    for seq in mission.allocation.sequences:
        assert [position[j] for j in seq] == sorted(position[j] for j in seq)


def test_a_planner_that_finds_no_path_is_backed_up_by_its_declared_backup() -> None:
    from missionopt.paths import CoalitionPlan, register_planner

    class NoPaths:
        name = "no-paths"

        def plan(self, target, goal, members, world, **_options):
            return CoalitionPlan(target, {}, {}, {}, {}, float("inf"), False, False,
                                 "no-path", "nothing flyable")

    register_planner("no-paths", backup="cpso")(NoPaths)
    mission = plan(load_scenario(MODELS / "paper_5_2.toml"),
                   SolveOptions(estimator="straight", planner="no-paths"))
    assert set(mission.coalition_plans) == {0, 1}
    assert all(p.synchronised for p in mission.coalition_plans.values())
    assert any("planned by cpso instead" in w for w in mission.warnings)
    assert mission.planned is not None and mission.planned.feasible


def test_a_spent_time_limit_leaves_coalitions_unplanned_not_targets_unserved() -> None:
    mission = plan(load_scenario(MODELS / "forest_fire.toml"),
                   SolveOptions(estimator="ph-pso", planner="cpso", time_limit=0.2))
    assert mission.feasible
    assert not mission.allocation.unserved
    assert mission.unplanned, "a 0.2 s budget cannot plan nine UAVs' paths"
    assert set(mission.unplanned) | set(mission.coalition_plans) == set(
        mission.allocation.coalitions)
    doc = mission.to_json()
    assert doc["planned"]["unplanned"] == [mission.problem.target_ids[j]
                                           for j in mission.unplanned]
    assert any("not planned" in w for w in doc["warnings"])


def test_round_plan_next_legs_replace_later_estimates() -> None:
    from missionopt.allocation import AllocationProblem, RoundPlan, allocate

    problem = AllocationProblem.from_scenario(load_scenario(MODELS / "paper_5_1.toml"))
    u4, t1, t2 = 3, 0, 1

    def hook(target, coalition, previous):
        lengths = {i: problem.travel_time(i, previous[i], target) * problem.speed[i]
                   for i in coalition}
        arrival = max(lengths[i] / problem.speed[i] for i in coalition)
        grown = {i: float(problem.speed[i] * arrival) for i in coalition}
        far = {i: np.full(problem.n_targets, 1e5) for i in coalition if i == u4}
        return RoundPlan(grown, far)

    plain = allocate(problem, "negotiation")
    steered = allocate(problem, "negotiation", feedback=hook)
    assert u4 in plain.allocation.coalitions[t1] and u4 in steered.allocation.coalitions[t1]
    assert steered.rounds[0]["reestimated"] == ["U4"]
    # Round 2 prices U4's next leg with the hook's 100 km instead of the table's 781 m.
    assert plain.rounds[1]["pre_allocations"]["U4"] == ["T2", pytest.approx(8.32, abs=0.01)]
    assert steered.rounds[1]["pre_allocations"]["U4"][1] < 1e-20
    assert steered.allocation.coalitions[t2] == plain.allocation.coalitions[t2]


# U1 sits in a corner pocket whose 15 m exit closes once obstacles grow by the 10 m safety
# margin: the file is valid (raw free space is connected) and the straight estimate sends U1.
POCKET = """name = "pocket"
[region]
bounds = [0.0, 0.0, 1000.0, 1000.0]
[[uavs]]
id = "U1"
position = [100.0, 100.0]
heading = 0.0
resources = [1]
[[uavs]]
id = "U2"
position = [900.0, 100.0]
heading = 0.0
resources = [1]
[[targets]]
id = "T1"
position = [500.0, 500.0]
requirement = [1]
value = 10.0
[[obstacles]]
polygon = [[0.0, 200.0], [300.0, 200.0], [300.0, 250.0], [0.0, 250.0]]
[[obstacles]]
polygon = [[250.0, 0.0], [300.0, 0.0], [300.0, 185.0], [250.0, 185.0]]
"""


@pytest.mark.parametrize("allocator", ["negotiation", "milp"])
@pytest.mark.parametrize("planner", ["cpso", "ipopt"])
def test_a_coalition_no_planner_can_fly_is_an_infeasible_mission_with_its_json(
        tmp_path: Path, allocator: str, planner: str) -> None:
    # Was exit 3 with no JSON written (or, with ipopt, an internal error: NoPathError).
    path = tmp_path / "pocket.toml"
    path.write_text(POCKET)
    out = tmp_path / "r.json"
    code = main(["solve", str(path), "--estimator", "straight", "--planner", planner,
                 "--allocator", allocator, "--json", str(out)])
    assert code == 3
    doc = json.loads(out.read_text())
    assert doc["feasible"] is False and doc["status"] == "infeasible"
    assert doc["utility"] is None and doc["planned_utility"] is None
    assert doc["coalitions"] == {"T1": ["U1"]}
    assert "no flyable path for U1" in doc["reason"]
    assert any("T1:" in v and "U1" in v for v in doc["violations"])
    assert doc["planned"]["feasible"] is False and doc["planned"]["unplanned"] == ["T1"]
    assert not any("time limit" in w for w in doc["warnings"])


WALL_START = """
name = "wall-start"
[params]
serve_all = true
[region]
bounds = [0.0, 0.0, 1000.0, 1000.0]
[[uavs]]
id = "U1"
position = [0.0, 500.0]
heading = 3.14159
resources = [1]
[[targets]]
id = "T1"
position = [1000.0, 500.0]
requirement = [1]
value = 10.0
"""


def test_paths_that_break_the_region_or_curvature_make_the_mission_infeasible(
        tmp_path: Path) -> None:
    # A UAV on the west wall heading west cannot turn inside the region. Was exit 0 with
    # planned.feasible true and only a warning; the unflyable paths stay in the file.
    path = tmp_path / "wall.toml"
    path.write_text(WALL_START)
    out = tmp_path / "r.json"
    code = main(["solve", str(path), "--estimator", "straight", "--planner", "cpso",
                 "--json", str(out)])
    assert code == 3
    doc = json.loads(out.read_text())
    assert doc["feasible"] is False and doc["status"] == "infeasible"
    assert doc["planned"]["feasible"] is False and doc["planned"]["unplanned"] == []
    assert "not flyable" in doc["reason"]
    assert list(doc["paths"]) == ["U1"]


def test_a_solver_stopped_before_any_plan_reports_time_limit_not_infeasible(
        tmp_path: Path) -> None:
    # Was status "infeasible" with only "not served" reasons, as if the mission could not be
    # served; the MILP does this on forest_fire.toml with --time-limit 3.
    from missionopt.allocation import Allocation, AllocatorResult, register_allocator

    def no_incumbent(problem, **_options):  # type: ignore[no-untyped-def]
        return AllocatorResult(Allocation.empty(problem), "test-no-incumbent",
                               termination=Termination.TIME_LIMIT,
                               solution_status=SolutionStatus.NONE, bound=100.0,
                               message="time limit reached without an incumbent")

    register_allocator("test-no-incumbent-alone", no_incumbent)
    register_allocator("test-no-incumbent", no_incumbent, fallback="negotiation")
    scenario = load_scenario(MODELS / "paper_5_1.toml")
    # The fallback is the registration's: without one the stopped result stands.
    alone = plan(scenario, SolveOptions(estimator="straight", planner="none",
                                        allocator="test-no-incumbent-alone"))
    assert not alone.feasible and alone.status == "time_limit"
    mission = plan(scenario, SolveOptions(estimator="straight", planner="none",
                                          allocator="test-no-incumbent"))
    # The negotiation heuristic's plan stands in, so the mission is feasible (exit 0).
    assert mission.feasible and mission.status == "time_limit"
    doc = mission.to_json()
    assert doc["status"] == "time_limit" and doc["feasible"] is True
    assert doc["utility"] is not None and doc["bound"] == 100.0
    assert doc["solver"]["message"] == ("time limit reached without an incumbent; no feasible "
                                        "plan of its own, so the plan is the negotiation "
                                        "heuristic's")
    # A mission short of resources stays infeasible whatever the solver's status.
    short = tmp_path / "short.toml"
    short.write_text(POCKET.replace("requirement = [1]", "requirement = [3]"))
    mission = plan(load_scenario(short), SolveOptions(estimator="straight", planner="none",
                                                      allocator="test-no-incumbent"))
    assert mission.status == "infeasible"
    assert "total resources short" in mission.to_json()["reason"]


def test_round_plans_are_reused_and_match_planning_afresh(registrations: None) -> None:
    """The negotiation's rounds plan every coalition; the pipeline takes those plans instead of
    planning again, and they equal what planning the same allocation afresh gives."""
    from missionopt.allocation import AllocatorResult, register_allocator

    def replay(problem, *, seed=None, budget=None, allocation=None):
        return AllocatorResult(allocation, "test-replay", termination=Termination.OPTIMAL,
                               solution_status=SolutionStatus.FEASIBLE, seed=seed)

    register_allocator("test-replay", replay, options={"allocation": "the plan to return"})

    scenario = load_scenario(MODELS / "paper_5_2.toml")
    rounds = plan(scenario, SolveOptions(estimator="straight", planner="cpso", seed=3))
    assert rounds.coalition_plans
    assert sorted(rounds.reused) == sorted(rounds.allocation.coalitions)
    afresh = plan(scenario, SolveOptions(estimator="straight", planner="cpso", seed=3,
                                         allocator="test-replay",
                                         allocator_options={"allocation": rounds.allocation}))
    assert afresh.reused == [] and afresh.allocation == rounds.allocation
    assert set(afresh.coalition_plans) == set(rounds.coalition_plans)
    for j, p in rounds.coalition_plans.items():
        assert p.leg_lengths == afresh.coalition_plans[j].leg_lengths


def test_a_target_near_a_wall_is_reached_with_a_heading_that_can_turn_inside() -> None:
    """T4 of this generated instance lies 24.6 m from the south wall. The planner used to
    arrive there heading south-east, from where no flyable leg to T2 exists inside the region
    (T2 came out 43 s unsynchronised); arrivals near a wall now keep to its escape sector."""
    import math

    from missionopt.bench import generate_scenario

    rng = np.random.default_rng(np.random.SeedSequence(21, spawn_key=(2,)))
    scenario = generate_scenario(rng, uavs=5, targets=4, obstacles=4, coalitions=True)
    assert scenario.targets[3].position[1] < 25.0
    mission = plan(scenario, SolveOptions(estimator="straight", planner="cpso", seed=0))
    assert mission.feasible
    assert all(p.synchronised and p.feasible for p in mission.coalition_plans.values())
    for heading in mission.coalition_plans[3].arrival_headings.values():
        assert math.sin(heading) >= -1e-9


RANGE_SHORT = """
name = "range-short"
[params]
serve_all = true
[region]
bounds = [0.0, 0.0, 3000.0, 3000.0]
[[uavs]]
id = "U1"
position = [100.0, 100.0]
heading = 0.0
resources = [1]
max_range = 5000.0
[[uavs]]
id = "U2"
position = [200.0, 100.0]
heading = 0.0
resources = [1]
max_range = 500.0
[[targets]]
id = "T1"
position = [2000.0, 2000.0]
requirement = [2]
value = 10.0
"""


def test_a_target_out_of_range_of_the_uavs_it_needs_is_named_in_the_reason(tmp_path) -> None:
    # U2 is needed (T1 takes both units) but cannot reach T1 within its 500 m range. Was only
    # "T1: not served, but serve_all requires every target".
    path = tmp_path / "range.toml"
    path.write_text(RANGE_SHORT)
    out = tmp_path / "r.json"
    assert main(["solve", str(path), "--estimator", "straight", "--planner", "none",
                 "--json", str(out)]) == 3
    reason = json.loads(out.read_text())["reason"]
    assert "can reach them within range" in reason and "T1" in reason


def test_lns_replans_only_the_coalitions_its_search_changed(registrations: None) -> None:
    """lns plans its negotiation start round by round; after the search the pipeline reuses
    the plans of coalitions flown from unchanged member states and plans the others. The
    result equals planning lns's allocation from scratch."""
    from missionopt.allocation import AllocatorResult, register_allocator

    def replay(problem, *, seed=None, budget=None, allocation=None):
        return AllocatorResult(allocation, "test-replay", termination=Termination.OPTIMAL,
                               solution_status=SolutionStatus.FEASIBLE, seed=seed)

    register_allocator("test-replay", replay, options={"allocation": "the plan to return"})
    scenario = load_scenario(Path(__file__).resolve().parents[1] / "benchmarks" / "small"
                             / "cf-4x3-s43-002.toml")
    searched = plan(scenario, SolveOptions(estimator="straight", planner="cpso", seed=0,
                                           allocator="lns",
                                           allocator_options={"iterations": 30}))
    served = set(searched.allocation.coalitions)
    assert searched.reused and set(searched.reused) < served  # some kept, some changed
    assert searched.result.info["planning_seconds"] > 0.0
    afresh = plan(scenario, SolveOptions(estimator="straight", planner="cpso", seed=0,
                                         allocator="test-replay",
                                         allocator_options={"allocation": searched.allocation}))
    assert set(afresh.coalition_plans) == served == set(searched.coalition_plans)
    for j in served:
        assert searched.coalition_plans[j].leg_lengths == afresh.coalition_plans[j].leg_lengths
