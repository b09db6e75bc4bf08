"""The cpso planner: simultaneous arrival within 20 ms on flyable, obstacle-free paths."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from missionopt.geometry import World
from missionopt.paths import MemberState, get_planner
from missionopt.paths.shape import check_path
from missionopt.scenario import load_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(MODELS / "paper_5_1.toml")


@pytest.fixture(scope="module")
def world(scenario):
    return World.from_scenario(scenario)


def members_from_start(scenario, ids):
    out = []
    for k, uid in enumerate(ids):
        u = scenario.uav(uid)
        out.append(MemberState(k, u.position, u.heading, 0.0, u.speed, u.min_turn_radius))
    return out


def assert_good(plan, members, world, goal):
    assert plan.synchronised and plan.feasible, plan.message
    assert plan.status == "synchronised"
    assert plan.spread <= 0.020
    times = []
    for m in members:
        path = plan.paths[m.uav]
        check = check_path(path, world, m.min_turn_radius, spacing=1.0)
        assert check.max_curvature <= (1.0 + 1e-6) / m.min_turn_radius
        assert check.clear
        x, y, h = path.start_pose()
        assert math.hypot(x - m.position[0], y - m.position[1]) < 1e-6
        assert abs(math.remainder(h - m.heading, 2 * math.pi)) < 1e-9
        gx, gy, _ = path.end_pose()
        assert math.hypot(gx - goal[0], gy - goal[1]) < 1e-6
        assert plan.leg_lengths[m.uav] == pytest.approx(path.length(), rel=1e-12)
        times.append((m.length_before + path.length()) / m.speed)
    assert max(times) - min(times) == pytest.approx(plan.spread, abs=1e-9)


def test_paper_5_1_coalition_into_t1(scenario, world):
    goal = scenario.target("T1").position
    members = members_from_start(scenario, ["U2", "U4", "U5"])
    plan = get_planner("cpso").plan(0, goal, members, world, seed=1)
    assert_good(plan, members, world, goal)


def test_member_starting_next_to_the_target_is_lengthened(scenario, world):
    goal = scenario.target("T1").position
    close = MemberState(7, (goal[0], goal[1] - 150.0), math.pi / 2, 0.0, 50.0, 50.0)
    members = [*members_from_start(scenario, ["U2"]), close]
    plan = get_planner("cpso").plan(0, goal, members, world, seed=2)
    assert_good(plan, members, world, goal)
    assert plan.info["excursion"][7]
    assert plan.leg_lengths[7] > 5 * 150.0


def test_modified_cpso_accounts_for_length_before(scenario, world):
    goal = scenario.target("T2").position
    u4 = scenario.uav("U4")
    t1 = scenario.target("T1").position
    members = [
        *members_from_start(scenario, ["U1"]),
        MemberState(3, t1, -0.6, 1400.0, u4.speed, u4.min_turn_radius),
    ]
    plan = get_planner("cpso").plan(1, goal, members, world, seed=3)
    assert_good(plan, members, world, goal)
    # The member coming from T1 flew 1400 m already: its leg is shorter by about that much.
    assert plan.leg_lengths[0] - plan.leg_lengths[3] == pytest.approx(1400.0, abs=0.02 * 50)


def test_unknown_option_and_duplicate_members_are_rejected(scenario, world):
    with pytest.raises(ValueError, match="unknown cpso options"):
        get_planner("cpso", swarm=3)
    m = members_from_start(scenario, ["U2"])[0]
    with pytest.raises(ValueError, match="distinct"):
        get_planner("cpso").plan(0, (1500.0, 1600.0), [m, m], world)
