"""The path planner on the model beyond the paper: windows, services and precedence waits."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from missionopt.allocation import Allocation
from missionopt.geometry import World
from missionopt.paths.verify import verify_path
from missionopt.pipeline import SolveOptions, flight_order, plan
from missionopt.scenario import Rule, load_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"

EARLIEST, SERVICE, GAP = 50.0, 3.0, 5.0


@pytest.fixture(scope="module")
def windowed():
    """Section 5.1 with T1 not before 50 s (its coalition's natural arrival is ~33 s) and
    served for 3 s, T2 at least 5 s after T1, and U5 in both coalitions."""
    base = load_scenario(MODELS / "paper_5_1.toml")
    t1 = replace(base.targets[0], earliest=EARLIEST, service=SERVICE)
    scenario = replace(base, targets=(t1, *base.targets[1:]), constraints=(
        Rule("precedence", before="T1", after="T2", gap=GAP),
        Rule("require", uav="U5", target="T1"), Rule("require", uav="U5", target="T2")))
    return plan(scenario, SolveOptions(estimator="straight", allocator="brute"))


def test_planned_arrival_waits_for_the_window_and_the_plan_is_flyable(windowed) -> None:
    mission = windowed
    tid = mission.problem.target_ids
    t1, t2 = tid.index("T1"), tid.index("T2")
    u5 = mission.problem.uav_ids.index("U5")
    assert mission.allocation.sequences[u5] == (t1, t2)
    first = mission.coalition_plans[t1]
    natural = max(first.info["natural_lengths"][i] / float(mission.problem.speed[i])
                  for i in first.paths)
    assert natural < EARLIEST - 5.0  # the window binds: the members had to lengthen
    for i, t in first.arrival_times.items():
        assert t == pytest.approx(EARLIEST, abs=1e-6), i
    assert mission.planned is not None and mission.planned.feasible, mission.planned.violations
    planned = mission.planned.arrival_times
    assert planned[t1] == pytest.approx(EARLIEST, abs=1e-6)
    assert planned[t2] >= planned[t1] + GAP - 1e-9
    # U5 leaves T1 once served: its leg into T2 is flown after the service, not lengthened by it.
    second = mission.coalition_plans[t2]
    speed = float(mission.problem.speed[u5])
    assert second.arrival_times[u5] == pytest.approx(
        first.arrival_times[u5] + SERVICE + second.leg_lengths[u5] / speed, abs=1e-9)
    assert planned[t2] == pytest.approx(second.arrival_time, abs=1e-6)
    world = World.from_scenario(mission.scenario)
    for p in (first, second):
        assert p.feasible and p.synchronised
        for i, path in p.paths.items():
            assert path.length() == pytest.approx(p.leg_lengths[i], rel=1e-12)
            radius = mission.scenario.uavs[i].min_turn_radius
            assert verify_path(path, world, radius).ok


def test_flight_order_plans_a_precedence_before_its_successor() -> None:
    # Two single-UAV targets: by time T0 comes first, but T1 must be planned before T0.
    allocation = Allocation(coalitions={0: (0,), 1: (1,)}, sequences=((0,), (1,)),
                            consumption={}, unserved=())
    times = {0: 10.0, 1: 20.0}
    assert flight_order(allocation, times) == [0, 1]
    assert flight_order(allocation, times, ((1, 0, 0.0),)) == [1, 0]
