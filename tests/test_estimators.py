"""Estimators: ph-pso paths are flyable, clear and no shorter than the visibility-graph bound."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from missionopt.paths import LegQuery, get_estimator
from missionopt.paths.tables import estimate_legs, leg_table
from missionopt.paths.verify import verify_path

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def queries(scenario):
    return [LegQuery(u.position, u.heading, t.position, u.min_turn_radius)
            for u in scenario.uavs for t in scenario.targets]


@pytest.fixture(scope="module")
def pso_estimates(queries, world):
    return get_estimator("ph-pso").estimate_many(queries, world, seed=7)


def test_ph_pso_paths_are_flyable_clear_and_interpolate(queries, world, pso_estimates):
    for q, est in zip(queries, pso_estimates, strict=True):
        assert est.feasible and est.path is not None
        x, y, heading = est.path.start_pose()
        assert math.hypot(x - q.start[0], y - q.start[1]) < 1e-6
        assert abs(math.remainder(heading - q.start_heading, 2 * math.pi)) < 1e-9
        gx, gy, arrival = est.path.end_pose()
        assert math.hypot(gx - q.goal[0], gy - q.goal[1]) < 1e-6
        assert abs(math.remainder(arrival - est.arrival_heading, 2 * math.pi)) < 1e-9
        check = verify_path(est.path, world, q.min_turn_radius)
        assert check.curvature_ok, check
        assert check.clear, check
        assert est.length == pytest.approx(est.path.length(), rel=1e-12)


def test_straight_le_visgraph_le_ph_pso(queries, world, pso_estimates):
    straight = get_estimator("straight").estimate_many(queries, world)
    vis = get_estimator("visgraph").estimate_many(queries, world)
    for s, v, p in zip(straight, vis, pso_estimates, strict=True):
        assert s.length <= v.length + 1e-9
        assert v.length <= p.length + 1e-6
    # Two legs of the paper scenario are blocked by an obstacle: visgraph detours there.
    assert any(v.length > s.length + 1.0 for s, v in zip(straight, vis, strict=True))


def test_ph_pso_is_deterministic_for_a_seed(queries, world, pso_estimates):
    again = get_estimator("ph-pso").estimate_many(queries[:4], world, seed=7)
    for a, b in zip(pso_estimates[:4], again, strict=True):
        assert a.length == b.length
        np.testing.assert_array_equal(a.info["x"], b.info["x"])


def test_goal_behind_the_start_is_reached_with_a_loop(world):
    # Goal 80 m behind the UAV: only a loop (excursion node) can reach it flyably.
    q = LegQuery((1500.0, 500.0), 0.0, (1420.0, 500.0), 50.0)
    est = get_estimator("ph-pso").estimate_many([q], world, seed=3)[0]
    assert est.feasible
    assert verify_path(est.path, world, 50.0).ok
    assert est.length > 2 * math.pi * 50.0 * 0.5


def test_entry_sector_is_respected(world):
    q = LegQuery((1500.0, 0.0), math.pi / 2, (1500.0, 1600.0), 50.0, goal_sector=(0.0, 0.3))
    est = get_estimator("ph-pso").estimate_many([q], world, seed=5)[0]
    assert est.feasible
    assert -1e-9 <= est.arrival_heading <= 0.3 + 1e-9


def test_leg_table_shapes_cache_and_order_independence(scenario, world):
    cache: dict = {}
    result = leg_table(scenario, "ph-pso", seed=11, world=world, cache=cache)
    n, m = len(scenario.uavs), len(scenario.targets)
    assert result.table.start_leg.shape == (n, m)
    assert result.table.leg.shape == (n, m, m)
    assert result.table.estimator == "ph-pso"
    assert not result.infeasible()
    straight = leg_table(scenario, "straight", world=world).table
    assert np.all(result.table.start_leg >= straight.start_leg - 1e-9)
    est = result.estimates[("start", 1, 0)]
    assert result.table.start_leg[1, 0] == est.length
    # A cache hit, and the same leg asked alone or in another order gives the same answer.
    size = len(cache)
    queries = [LegQuery(u.position, u.heading, t.position, u.min_turn_radius, None,
                        scenario.params.smooth_weight)
               for u in scenario.uavs[::-1] for t in scenario.targets]
    fresh = estimate_legs(queries, "ph-pso", world, seed=11)
    assert len(cache) == size
    np.testing.assert_array_equal(
        [e.length for e in fresh],
        [result.table.start_leg[i, j] for i in reversed(range(n)) for j in range(m)])


def test_parallel_legs_equal_serial_legs(scenario, world):
    """Worker processes give exactly the serial answers (each leg depends only on its query and
    seed), also for an estimator whose NLP cache was filled before it was sent to them."""
    queries = [LegQuery(u.position, u.heading + turn, t.position, u.min_turn_radius)
               for u in scenario.uavs for t in scenario.targets for turn in (0.0, 1.5)]
    assert len(queries) >= 16
    est = get_estimator("ph-ipopt")
    serial = estimate_legs(queries, est, world, seed=5)
    parallel = estimate_legs(queries, est, world, seed=5, jobs=2)
    assert [e.status for e in parallel] == [e.status for e in serial]
    np.testing.assert_array_equal([e.length for e in parallel], [e.length for e in serial])
    np.testing.assert_array_equal([e.cost for e in parallel], [e.cost for e in serial])
    with pytest.raises(ValueError, match="jobs"):
        estimate_legs(queries, est, world, seed=5, jobs=0)


def test_batched_leg_specs_are_leg_spec_where_the_chord_is_clear(queries, world):
    from missionopt.paths.estimators import leg_specs
    from missionopt.paths.shape import leg_spec

    specs = leg_specs(queries, world)
    assert any(s is None for s in specs) and sum(s is not None for s in specs) > len(specs) // 2
    for q, spec in zip(queries, specs, strict=True):
        one = leg_spec(q, world)
        if spec is None:
            assert len(one.waypoints) > 0
            continue
        assert spec.ref_length == one.ref_length and spec.waypoints.shape == (0, 2)
        assert (spec.start, spec.goal, spec.start_heading) == (one.start, one.goal,
                                                               one.start_heading)
