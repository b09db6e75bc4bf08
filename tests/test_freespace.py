"""The free-space table of ph-pso (issue 14): scale-free decision vectors whose curves are
re-checked exactly on every query, so an answer is always a flyable path in its world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from missionopt.geometry import World
from missionopt.paths.base import LegQuery, spawn_seeds
from missionopt.paths.estimators import PHPSOEstimator
from missionopt.paths.freespace import shipped_table, table_answers
from missionopt.paths.verify import verify_path
from missionopt.scenario import Obstacle


def _leg(start=(1000.0, 1000.0), heading=0.7, bearing=0.2, chord=800.0, radius=50.0,
         **extra) -> LegQuery:
    goal = (start[0] + chord * math.cos(bearing), start[1] + chord * math.sin(bearing))
    return LegQuery(start, heading, goal, radius, **extra)


def _answer(leg: LegQuery, world: World):
    return table_answers([leg], world)[0]


def test_the_answer_depends_only_on_chord_over_radius_and_relative_heading() -> None:
    world = World([])
    base = _answer(_leg(), world)
    assert base is not None and base.length > 800.0
    moved = _leg(start=(-5000.0, 7000.0), heading=0.7 + 2.0, bearing=0.2 + 2.0)
    scaled = _leg(chord=1600.0, radius=100.0)
    mirrored = _leg(heading=0.2 - (0.7 - 0.2))
    for other, scale in ((moved, 1.0), (scaled, 2.0), (mirrored, 1.0)):
        answer = _answer(other, world)
        assert answer is not None
        assert answer.length == pytest.approx(scale * base.length, rel=1e-9)


def test_an_answer_is_its_curve_flyable_in_its_world() -> None:
    world = World([Obstacle(center=(1400.0, 1500.0), radius=60.0)], region=(0, 0, 3000, 3000))
    rng = np.random.default_rng(3)
    answered = 0
    for _ in range(40):
        leg = _leg(start=tuple(rng.uniform(300.0, 2700.0, 2)), heading=rng.uniform(-3, 3),
                   bearing=rng.uniform(-3, 3), chord=rng.uniform(200.0, 1500.0))
        if not all(0 < c < 3000 for c in leg.goal) or world.collides(np.array([leg.goal]))[0]:
            continue
        answer = _answer(leg, world)
        if answer is None:
            continue
        answered += 1
        assert answer.path is not None and world.segment_clear(leg.start, leg.goal)
        assert verify_path(answer.path, world, leg.min_turn_radius).ok
        assert answer.length == pytest.approx(answer.path.length(), rel=1e-12)
        x, y, heading = answer.path.start_pose()
        assert math.dist((x, y), leg.start) < 1e-6
        assert abs(math.remainder(heading - leg.start_heading, 2 * math.pi)) < 1e-9
        assert math.dist(answer.path.end_pose()[:2], leg.goal) < 1e-6
    assert answered >= 10


def test_a_curve_that_would_touch_an_obstacle_or_wall_goes_to_the_full_estimator() -> None:
    leg = _leg(bearing=0.0)  # the curve bulges to +y, off the chord y = 1000
    free = _answer(leg, World([]))
    assert free is not None
    pts = free.path.sample_by_arclength(5.0)
    top = pts[int(np.argmax(pts[:, 1]))]
    assert top[1] > 1030.0
    near = World([Obstacle(center=(top[0], top[1] + 15.0), radius=20.0)])
    assert near.segment_clear(leg.start, leg.goal)
    assert _answer(leg, near) is None
    mirror = World([Obstacle(center=(top[0], 2000.0 - top[1] - 15.0), radius=20.0)])
    assert _answer(leg, mirror) is not None  # as close, on the side the curve does not go
    assert _answer(leg, World([], region=(0.0, 0.0, 5000.0, top[1] - 5.0))) is None
    # The clearance rule certifies the arcs between samples, ~27 m apart here.
    assert _answer(leg, World([], region=(0.0, 0.0, 5000.0, top[1] + 20.0))) is not None


def test_a_sector_is_answered_when_the_free_arrival_heading_lies_in_it() -> None:
    free = _answer(_leg(), World([]))
    h = free.arrival_heading
    inside = _answer(_leg(goal_sector=(h - 0.1, h + 0.1)), World([]))
    assert inside is not None and inside.length == free.length
    wrapped = _answer(_leg(goal_sector=(h - 0.1 + 2 * math.pi, h + 0.1 + 2 * math.pi)),
                      World([]))
    assert wrapped is not None
    assert _answer(_leg(goal_sector=(h + 0.1, h + 1.0)), World([])) is None


def test_legs_the_table_does_not_cover_go_to_the_full_estimator() -> None:
    leg = _leg()
    mid = ((leg.start[0] + leg.goal[0]) / 2, (leg.start[1] + leg.goal[1]) / 2)
    on_chord = World([Obstacle(center=(mid[0], mid[1] + 20.0), radius=30.0)])
    assert _answer(leg, on_chord) is None
    free = World([])
    assert _answer(_leg(smooth_weight=0.5), free) is None
    assert _answer(_leg(chord=50.0 * 300), free) is None  # beyond the table
    assert _answer(_leg(chord=60.0, heading=0.2 + 3.0), free) is None  # needs a loop


def test_the_committed_table_is_verified_where_it_is_used() -> None:
    table = shipped_table()
    assert table.smooth_weight == 0.8 and table.seed == 14
    assert np.all(table.centre_error[table.good] <= table.tolerance)
    corners = np.isfinite(table.x[..., 0])
    assert not np.any(table.good & ~(corners[:-1, :-1] & corners[1:, 1:]))
    assert table.good.mean() > 0.5
    # Interpolation reproduces the nodes.
    a, b = np.meshgrid(np.arange(len(table.log2_d)), np.arange(len(table.phi)), indexing="ij")
    x, _ = table.lookup(2.0 ** table.log2_d[a.ravel()], table.phi[b.ravel()])
    finite = np.isfinite(x).all(axis=1)
    assert finite.sum() > 0.5 * finite.size
    assert np.allclose(x[finite], table.x.reshape(-1, 3)[finite], rtol=1e-12, atol=1e-15)


def test_table_answers_agree_with_the_full_estimator() -> None:
    world = World([])
    rng = np.random.default_rng(4)
    legs = [_leg(heading=float(h), chord=float(c))
            for h, c in zip(rng.uniform(-3.0, 3.0, 6), rng.uniform(300.0, 3000.0, 6),
                            strict=True)]
    legs.append(_leg(chord=60.0, heading=0.2 + 3.0))  # needs a loop: not in the table
    fast = PHPSOEstimator(freespace=True).estimate_seeded(legs, world, spawn_seeds(1, len(legs)))
    full = PHPSOEstimator().estimate_seeded(legs, world, spawn_seeds(1, len(legs)))
    table = [f.status == "free-space-table" for f in fast]
    assert 2 <= sum(table) < len(legs)
    for f, e, from_table in zip(fast, full, table, strict=True):
        if from_table:
            assert f.length == pytest.approx(e.length, rel=0.02)
        else:  # the full estimator's own answer, same query and seed
            assert f.length == e.length
