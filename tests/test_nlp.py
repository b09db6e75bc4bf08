"""ph-ipopt estimator and ipopt coalition planner: flyable, clear, synchronised, honest."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from missionopt.geometry import World
from missionopt.paths import LegQuery, MemberState, get_estimator, get_planner
from missionopt.paths.nlp import geometric_seed, leg_cost
from missionopt.paths.shape import leg_spec
from missionopt.scenario import load_scenario

MODEL = Path(__file__).resolve().parents[1] / "models" / "paper_5_1.toml"
R_MIN = 50.0
SPEED = 50.0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(MODEL)


@pytest.fixture(scope="module")
def world(scenario):
    return World.from_scenario(scenario)


def _pose(scenario, uav_id):
    uav = next(u for u in scenario.uavs if u.id == uav_id)
    return tuple(uav.position), uav.heading


def _goal(scenario, target_id):
    return tuple(next(t for t in scenario.targets if t.id == target_id).position)


def _assert_flyable_and_clear(path, world, start=None, heading=None, goal=None):
    assert path.max_curvature() <= (1.0 + 1e-6) / R_MIN
    jumps = path.curvature_jumps()
    assert (jumps.max() if jumps.size else 0.0) <= 1e-3 / R_MIN
    assert world.path_clear(path, spacing=1.0, strict=True)
    x0, y0, h0 = path.start_pose()
    if start is not None:
        assert np.allclose((x0, y0), start, atol=1e-6)
        assert abs(math.remainder(h0 - heading, 2 * math.pi)) < 1e-7
    if goal is not None:
        assert np.allclose(path.end_pose()[:2], goal, atol=1e-6)


@pytest.mark.parametrize(("uav_id", "target_id"), [("U1", "T1"), ("U2", "T1"), ("U6", "T2")])
def test_ph_ipopt_leg_is_flyable_clear_and_no_worse_than_its_seed(scenario, world, uav_id,
                                                                    target_id):
    start, heading = _pose(scenario, uav_id)
    goal = _goal(scenario, target_id)
    query = LegQuery(start, heading, goal, R_MIN)
    est = get_estimator("ph-ipopt").estimate_many([query], world, seed=0)[0]
    assert est.status == "optimal" and est.feasible
    _assert_flyable_and_clear(est.path, world, start, heading, goal)
    assert est.length == pytest.approx(est.path.length())
    spec = leg_spec(query, world)
    seed_path = geometric_seed(spec, world).path()
    assert est.cost <= leg_cost(seed_path, query, spec.ref_length) + 1e-12
    # The answer is at least as long as the obstacle-free polyline lower bound.
    assert est.length >= spec.ref_length - 1e-6


def test_ph_ipopt_respects_an_entry_sector(scenario, world):
    start, heading = _pose(scenario, "U3")
    sector = (0.5 * math.pi, 0.75 * math.pi)
    query = LegQuery(start, heading, _goal(scenario, "T1"), R_MIN, goal_sector=sector)
    est = get_estimator("ph-ipopt").estimate_many([query], world, seed=0)[0]
    assert est.status == "optimal"
    arrival = est.path.end_pose()[2]
    assert sector[0] - 1e-7 <= math.remainder(arrival, 2 * math.pi) <= sector[1] + 1e-7
    _assert_flyable_and_clear(est.path, world)


def test_forced_ipopt_failure_reports_and_falls_back_to_pso(scenario, world):
    start, heading = _pose(scenario, "U6")
    query = LegQuery(start, heading, _goal(scenario, "T1"), R_MIN)
    pso_options = {"iterations": 30}
    est = get_estimator("ph-ipopt", max_iter=1, pso_options=pso_options).estimate_many(
        [query], world, seed=5)[0]
    assert est.status == "fallback-pso"
    assert est.info["ipopt_status"] == "Maximum_Iterations_Exceeded"
    assert [t["seed"] for t in est.info["tries"]] == ["screened", "ph-pso"]
    pso = get_estimator("ph-pso", **pso_options).estimate_many([query], world, seed=5)[0]
    assert est.length == pytest.approx(pso.length)
    assert est.feasible == pso.feasible


def _members(scenario, spec):
    out = []
    for uav, (uav_id, before) in enumerate(spec):
        pos, heading = _pose(scenario, uav_id)
        out.append(MemberState(uav, pos, heading, before, SPEED, R_MIN))
    return out


def _assert_synchronised(plan, members, world):
    assert plan.synchronised and plan.feasible, plan.message
    assert plan.spread <= 1e-3
    for m in members:
        path = plan.paths[m.uav]
        _assert_flyable_and_clear(path, world, m.position, m.heading)
        assert plan.arrival_times[m.uav] == pytest.approx(
            (m.length_before + path.length()) / m.speed, rel=1e-12)
    times = list(plan.arrival_times.values())
    assert max(times) - min(times) == pytest.approx(plan.spread)


def test_ipopt_planner_synchronises_paper_t1_coalition(scenario, world):
    members = _members(scenario, [("U2", 0.0), ("U4", 0.0), ("U5", 0.0)])
    goal = _goal(scenario, "T1")
    plan = get_planner("ipopt").plan(0, goal, members, world, smooth_weight=0.8)
    _assert_synchronised(plan, members, world)
    for path in plan.paths.values():
        assert np.allclose(path.end_pose()[:2], goal, atol=1e-6)
    # Every member reaches no earlier than its own shortest flyable leg allows.
    for uav, (t_min, _) in plan.info["reachable_times"].items():
        assert plan.arrival_times[uav] >= t_min * (1.0 - 0.05)


def test_ipopt_planner_accounts_for_length_before(scenario, world):
    members = _members(scenario, [("U2", 0.0), ("U4", 900.0), ("U5", 0.0)])
    plan = get_planner("ipopt").plan(1, _goal(scenario, "T1"), members, world)
    _assert_synchronised(plan, members, world)
    lengths = plan.leg_lengths
    # U4 has already flown 900 m: its leg is 900 m shorter than the others' at equal speed.
    assert lengths[0] - lengths[1] == pytest.approx(900.0, abs=1e-3)


def test_unsynchronisable_coalition_is_reported_with_its_spread(scenario, world):
    # Without holding loops no excursion can add ~50 km to U2's leg.
    members = _members(scenario, [("U2", 0.0), ("U5", 50_000.0)])
    plan = get_planner("ipopt", loops=False).plan(0, _goal(scenario, "T1"), members, world,
                                                  seed=0)
    assert not plan.synchronised
    assert plan.status == "unsynchronised"
    assert "cannot reach" in plan.message
    times = list(plan.arrival_times.values())
    assert plan.spread == pytest.approx(max(times) - min(times))
    assert plan.spread > 900.0


def test_clear_corridor_pointing_at_the_goal_is_the_straight_segment(world):
    start, goal = (1500.0, 100.0), (1500.0, 900.0)
    est = get_estimator("ph-ipopt").estimate_many(
        [LegQuery(start, math.pi / 2, goal, R_MIN)], world, seed=0)[0]
    assert est.status == "optimal" and est.info["tries"][0]["seed"] == "straight"
    assert est.length == pytest.approx(800.0, rel=1e-12)
    assert est.path.bending_energy() == pytest.approx(0.0, abs=1e-15)
    _assert_flyable_and_clear(est.path, world, start, math.pi / 2, goal)



def test_goal_at_the_start_is_a_flyable_loop(world):
    """A zero-length chord has no bearing: the answer is a loop back to the start pose's
    position that respects the turning radius (as ph-pso answers), not a crash."""
    start = (1500.0, 100.0)
    est = get_estimator("ph-ipopt").estimate_many(
        [LegQuery(start, math.pi / 2, start, R_MIN)], world, seed=0)[0]
    assert est.status == "optimal" and est.feasible
    assert est.length > 2.0 * math.pi * R_MIN
    _assert_flyable_and_clear(est.path, world, start, math.pi / 2, start)


PAPER_5_2 = Path(__file__).resolve().parents[1] / "models" / "paper_5_2.toml"


@pytest.mark.parametrize(("target_id", "uav_ids"), [("T1", ("U1", "U3")), ("T2", ("U4", "U2"))])
def test_ipopt_planner_synchronises_members_that_must_lengthen_a_lot(target_id, uav_ids):
    """Paper 5.2 with straight-line allocation: U3 (T1) and U2 (T2) are far closer to their
    target than their partner behind the walls, so they must fly a long extra way."""
    scen = load_scenario(PAPER_5_2)
    world = World.from_scenario(scen)
    members = []
    for k, uav_id in enumerate(uav_ids):
        pos, heading = _pose(scen, uav_id)
        members.append(MemberState(k, pos, heading, 0.0, SPEED, R_MIN))
    goal = _goal(scen, target_id)
    plan = get_planner("ipopt").plan(0, goal, members, world, seed=0)
    assert plan.synchronised and plan.feasible, plan.message
    assert plan.spread <= 1e-3
    lengths = sorted(plan.leg_lengths.values())
    assert lengths[-1] == pytest.approx(lengths[0], rel=1e-9)
    for k, m in enumerate(members):
        _assert_flyable_and_clear(plan.paths[k], world, m.position, m.heading, goal)
    # The short member really was lengthened: far beyond its straight-line distance.
    short = min(range(len(members)), key=lambda k: math.dist(members[k].position, goal))
    assert plan.leg_lengths[short] > 1.5 * math.dist(members[short].position, goal)
