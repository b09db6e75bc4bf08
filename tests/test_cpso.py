"""The cpso planner: simultaneous arrival within 20 ms on flyable, obstacle-free paths."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from missionopt.geometry import World
from missionopt.paths import MemberState, get_planner
from missionopt.paths.verify import verify_path
from missionopt.pipeline import SolveOptions, plan
from missionopt.scenario import load_scenario
from missionopt.scenario.model import Obstacle

MODELS = Path(__file__).resolve().parents[1] / "models"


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
    raw = World(world.obstacles, margin=0.0, region=world.region)
    times = []
    for m in members:
        path = plan.paths[m.uav]
        check = verify_path(path, world, m.min_turn_radius)
        assert check.max_curvature <= (1.0 + 1e-6) / m.min_turn_radius
        assert check.clear
        assert raw.path_clear(path)
        x, y, h = path.start_pose()
        assert math.hypot(x - m.position[0], y - m.position[1]) < 1e-6
        assert abs(math.remainder(h - m.heading, 2 * math.pi)) < 1e-9
        gx, gy, _ = path.end_pose()
        assert math.hypot(gx - goal[0], gy - goal[1]) < 1e-6
        assert plan.leg_lengths[m.uav] == pytest.approx(path.length(), rel=1e-12)
        times.append((m.length_before + path.length()) / m.speed)
    assert max(times) - min(times) == pytest.approx(plan.spread, abs=1e-9)
    # Curvature-continuous after the G2 repair.
    for m in members:
        jumps = plan.paths[m.uav].curvature_jumps()
        assert jumps.size == 0 or jumps.max() <= 1e-3 / m.min_turn_radius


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
    assert plan.info["mechanism"][7] in {"excursion", "loop"}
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


def test_small_lengthening_is_matched_exactly(scenario, world):
    """5.1's T2: U1 and U3 from their starts, U4 from T1 after ~1653 m (the pipeline's
    coalition, which once came out 8-12 m short and unsynchronised)."""
    goal = scenario.target("T2").position
    u4 = scenario.uav("U4")
    members = [*members_from_start(scenario, ["U3", "U1"]),
               MemberState(3, scenario.target("T1").position, -1.700422463277199,
                           1652.8429091478897, u4.speed, u4.min_turn_radius)]
    plan = get_planner("cpso").plan(1, goal, members, world, seed=2672662549)
    assert_good(plan, members, world, goal)
    assert plan.info["mechanism"][3] == "natural"


def random_case(seed):
    """2-4 members in a 3000 m square with 2-4 obstacles; some come from a previous target
    with length_before > 0, speeds and turning radii differ."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(rng.integers(2, 5)):
        cx, cy = rng.uniform(600, 2400, 2)
        if rng.random() < 0.5:
            obstacles.append(Obstacle(center=(cx, cy), radius=float(rng.uniform(100, 250))))
        else:
            w, h = rng.uniform(150, 500, 2) / 2
            obstacles.append(Obstacle(vertices=((cx - w, cy - h), (cx + w, cy - h),
                                                (cx + w, cy + h), (cx - w, cy + h))))
    world = World(obstacles, margin=10.0, region=(0.0, 0.0, 3000.0, 3000.0))

    def free_point():
        while True:
            p = rng.uniform(200, 2800, 2)
            if world.nearest_obstacle_distance(p[None])[0] > 150:
                return (float(p[0]), float(p[1]))

    goal = free_point()
    members = [MemberState(i, free_point(), float(rng.uniform(-math.pi, math.pi)),
                           float(rng.uniform(300, 2000)) if rng.random() < 0.4 else 0.0,
                           float(rng.choice([40.0, 50.0, 60.0])), float(rng.choice([40.0, 50.0])))
               for i in range(rng.integers(2, 5))]
    return goal, members, world


@pytest.mark.parametrize("seed", range(12))
def test_random_coalitions_with_obstacles_are_synchronised(seed):
    """Seeds 9 and 10 need a member to fly 2-17x its natural length (346 m -> 5.8 km,
    1.6 -> 3.3 km): only a holding loop reaches that."""
    goal, members, world = random_case(seed)
    plan = get_planner("cpso").plan(0, goal, members, world, seed=seed)
    assert_good(plan, members, world, goal)
    lengths = plan.info["natural_lengths"]
    # Nobody flies shorter than its own natural path; the latest one keeps it.
    assert all(plan.leg_lengths[u] >= lengths[u] * (1 - 1e-9) for u in lengths)
    if seed == 9:
        assert "loop" in plan.info["mechanism"].values()


def test_member_that_cannot_lengthen_enough_is_reported_unsynchronised():
    """In a corridor 100 m wide no loop of radius >= 50 m fits and weaving gains little: the
    member that must fly 3 km more is reported with its real spread instead of pretending."""
    world = World([], margin=0.0, region=(0.0, 0.0, 3000.0, 100.0))
    goal = (1000.0, 50.0)
    members = [MemberState(0, (100.0, 50.0), 0.0, 0.0, 50.0, 50.0),
               MemberState(1, (100.0, 50.0), 0.0, 3000.0, 50.0, 50.0)]
    plan = get_planner("cpso").plan(0, goal, members, world, seed=9)
    assert not plan.synchronised and plan.status == "unsynchronised"
    assert plan.spread > 1.0 and f"{plan.spread:.3f} s" in plan.message
    times = plan.arrival_times
    assert max(times.values()) - min(times.values()) == pytest.approx(plan.spread)
    assert not plan.info["reached"][0]


@pytest.mark.parametrize(("estimator", "coalitions"), [
    ("ph-pso", {"T1": {"U3", "U4"}, "T2": {"U1", "U2"}}),
    ("straight", {"T1": {"U1", "U3"}, "T2": {"U2", "U4"}}),
])
def test_section_5_2_coalitions_are_synchronised(estimator, coalitions):
    mission = plan(load_scenario(MODELS / "paper_5_2.toml"),
                   SolveOptions(estimator=estimator, seed=0))
    ids = [u.id for u in mission.scenario.uavs]
    raw = World.from_scenario(mission.scenario, margin=0.0)
    for j, cp in mission.coalition_plans.items():
        target = mission.scenario.targets[j]
        assert {ids[i] for i in cp.paths} == coalitions[target.id]
        assert cp.synchronised and cp.feasible, cp.message
        assert cp.spread <= 0.020
        for i, path in cp.paths.items():
            radius = mission.scenario.uavs[i].min_turn_radius
            assert path.max_curvature() <= (1 + 1e-6) / radius
            assert raw.path_clear(path)
    if estimator == "straight":
        # The straight estimate puts U3 with the far U1: U3 must lengthen by hundreds of metres.
        t1 = next(j for j, t in enumerate(mission.scenario.targets) if t.id == "T1")
        cp = mission.coalition_plans[t1]
        u3 = ids.index("U3")
        assert cp.leg_lengths[u3] > cp.info["natural_lengths"][u3] + 300.0


def test_unknown_option_and_duplicate_members_are_rejected(scenario, world):
    with pytest.raises(ValueError, match="planner 'cpso' has no option 'swarm'"):
        get_planner("cpso", swarm=3)
    m = members_from_start(scenario, ["U2"])[0]
    with pytest.raises(ValueError, match="distinct"):
        get_planner("cpso").plan(0, (1500.0, 1600.0), [m, m], world)


@pytest.mark.parametrize("name", ["cpso", "ipopt"])
def test_planners_refuse_an_empty_or_repeated_coalition(name, world):
    planner = get_planner(name)
    member = MemberState(uav=0, position=(0.0, 0.0), heading=0.0, length_before=0.0,
                         speed=50.0, min_turn_radius=50.0)
    with pytest.raises(ValueError, match="at least one member"):
        planner.plan(0, (1500.0, 1600.0), [], world)
    with pytest.raises(ValueError, match="distinct uav ids"):
        planner.plan(0, (1500.0, 1600.0), [member, member], world)


@pytest.mark.parametrize(("start", "heading", "goal"), [
    # From generated paper-mc instances (Fig. 6 sweep): targets deep in a corner of the
    # 3200 m region, which the old quarter sector (away from both walls) made unreachable.
    ((2971.0, 908.7), 0.7381, (3159.2, 22.4)),  # 6x20-s20-013 T14: 41 m and 22 m from walls
    ((539.3, 2945.9), 2.9522, (29.6, 3175.4)),  # 6x20-s20-065 T10: 30 m and 25 m
])
def test_a_target_in_a_corner_is_reached_along_a_turning_circle_inside(start, heading, goal):
    from missionopt.paths.tables import arrival_sector
    from missionopt.scenario.model import Target

    world = World([], region=(0.0, 0.0, 3200.0, 3200.0))
    sector = arrival_sector(Target(id="T", position=goal, requirement=(1,), value=1.0),
                            world, 50.0)
    member = MemberState(uav=0, position=start, heading=heading, length_before=0.0,
                         speed=50.0, min_turn_radius=50.0)
    result = get_planner("cpso").plan(0, goal, [member], world, goal_sector=sector, seed=0)
    assert result.feasible, result.message
    assert sector[0] - 1e-9 <= result.arrival_headings[0] <= sector[1] + 1e-9


def test_a_tight_turn_past_an_obstacle_gets_a_larger_natural_swarm():
    """Fig. 6 sweep, 6x10-s10-015: a leg out of a previous target 62 m from a circle, heading
    so that the turn towards the goal sweeps past it; the default natural swarm (and its
    reseeds) found no flyable path."""
    goal = (716.7, 859.6)
    world = World([Obstacle(center=(1563.6, 346.8), radius=176.8)], margin=10.0,
                  region=(0.0, 0.0, 3200.0, 3200.0))
    member = MemberState(uav=0, position=(1759.5, 483.9), heading=-2.3749, length_before=0.0,
                         speed=50.0, min_turn_radius=50.0)
    result = get_planner("cpso").plan(0, goal, [member], world, seed=0)
    assert result.feasible, result.message
