"""Tests of the obstacle world: collisions, clearance, sampled and exact checks, shortest paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from missionopt.geometry.world import NoPathError, World
from missionopt.scenario.model import Obstacle, Params, Scenario

U_SHAPE = Obstacle(vertices=((0, 0), (10, 0), (10, 10), (7, 10), (7, 3), (3, 3), (3, 10), (0, 10)))
SQUARE = Obstacle(vertices=((0, 0), (2, 0), (2, 2), (0, 2)))
CIRCLE = Obstacle(center=(0.0, 0.0), radius=2.0)


def four_obstacle_world() -> World:
    obstacles = [
        Obstacle(vertices=((800, 900), (1100, 900), (1100, 1300), (800, 1300))),
        Obstacle(center=(2400, 1500), radius=200),
        Obstacle(
            vertices=(
                (1500, 2000),
                (2000, 2000),
                (2000, 2100),
                (1600, 2100),
                (1600, 2600),
                (1500, 2600),
            )
        ),
        Obstacle(center=(1000, 2500), radius=250),
    ]
    return World(obstacles, margin=10.0, region=(0, 0, 3200, 3200))


def free_points(world: World, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = world.bounds
    pts = rng.uniform((xmin, ymin), (xmax, ymax), size=(8 * n, 2))
    return pts[~world.collides(pts)][:n]


# ---------------------------------------------------------------- U-shaped obstacle


def test_u_shape_path_goes_around_with_known_length():
    world = World([U_SHAPE], margin=0.5)
    start, goal = np.array([5.0, 6.0]), np.array([5.0, -5.0])
    assert not world.segment_clear(start, goal)
    length, waypoints = world.shortest_path(start, goal)
    # Out of the mouth over an arm tip (3.5 or 6.5, 10.5), down the outer side, to the goal.
    expected = math.hypot(1.5, 4.5) + 4.0 + 11.0 + math.hypot(5.5, 4.5)
    assert length == pytest.approx(expected, rel=1e-12)
    assert length > np.linalg.norm(goal - start)
    np.testing.assert_allclose(waypoints[0], start)
    np.testing.assert_allclose(waypoints[-1], goal)
    assert np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1)) == pytest.approx(length)
    assert world.path_clear(waypoints, spacing=0.5)
    assert world.polyline_clear(waypoints)


@pytest.mark.parametrize("margin", [0.0, 0.5])
def test_square_detour_is_tangent_lengths(margin):
    world = World([SQUARE], margin=margin)
    length, waypoints = world.shortest_path((-1.0, 1.0), (3.0, 1.0))
    rise, run = 1.0 + margin, 1.0 - margin
    assert length == pytest.approx(2 * math.hypot(run, rise) + 2 + 2 * margin, rel=1e-12)
    assert len(waypoints) == 4


def test_circle_detour_close_to_geodesic_and_clear():
    world = World([CIRCLE], margin=0.5)
    d, r = 5.0, 2.5
    geodesic = 2 * math.sqrt(d * d - r * r) + r * (math.pi - 2 * math.acos(r / d))
    length, waypoints = world.shortest_path((-d, 0.0), (d, 0.0))
    # The circumscribing polygon keeps the path outside; the excess is bounded by 1/cos(pi/n).
    assert geodesic <= length <= geodesic / math.cos(math.pi / world.circle_sides)
    assert world.polyline_clear(waypoints)
    assert world.clearance(waypoints).min() >= -1e-9


# ---------------------------------------------------------------- no path


def test_enclosed_start_raises_no_path():
    walls = [
        Obstacle(vertices=((-5, -5), (5, -5), (5, -4), (-5, -4))),
        Obstacle(vertices=((-5, 4), (5, 4), (5, 5), (-5, 5))),
        Obstacle(vertices=((-5, -5), (-4, -5), (-4, 5), (-5, 5))),
        Obstacle(vertices=((4, -5), (5, -5), (5, 5), (4, 5))),
    ]
    world = World(walls, margin=0.2)
    with pytest.raises(NoPathError, match="enclosed"):
        world.shortest_path((0.0, 0.0), (20.0, 0.0))
    with pytest.raises(NoPathError, match="enclosed"):
        world.pairwise_lengths(np.array([[20.0, 0.0]]), np.array([[0.0, 0.0]]))
    assert np.isinf(world.pairwise_lengths([[0.0, 0.0]], [[20.0, 0.0]], unreachable="inf")).all()


def test_mouth_closed_by_margin_and_region_wall_enclose():
    # The U's mouth (4 m wide) closes at margin 2.5: the inside becomes a hole.
    with pytest.raises(NoPathError):
        World([U_SHAPE], margin=2.5).shortest_path((5.0, 8.0), (5.0, -10.0))
    # An obstacle from wall to wall cuts the region in two.
    wall = Obstacle(vertices=((-1, 4), (11, 4), (11, 6), (-1, 6)))
    with pytest.raises(NoPathError):
        World([wall], region=(0, 0, 10, 10)).shortest_path((5.0, 1.0), (5.0, 9.0))


def test_end_inside_obstacle_or_outside_region_raises():
    world = World([SQUARE], margin=0.5, region=(-10, -10, 10, 10))
    with pytest.raises(NoPathError, match="inside obstacle 0"):
        world.shortest_path((2.3, 1.0), (5.0, 5.0))
    with pytest.raises(NoPathError, match="outside the region"):
        world.shortest_path((5.0, 5.0), (50.0, 5.0))
    assert issubclass(NoPathError, ValueError)


# ---------------------------------------------------------------- points


def test_collides_polygon_and_circle_with_margin():
    world = World([SQUARE, Obstacle(center=(10.0, 0.0), radius=1.0)], margin=0.5)
    inside = np.array([[1.0, 1.0], [2.4, 1.0], [-0.4, -0.4], [10.0, 1.4], [11.2, 0.0]])
    outside = np.array([[2.6, 1.0], [-0.6, 1.0], [10.0, 1.6], [5.0, 0.0], [11.0, 1.2]])
    assert world.collides(inside).all()
    assert not world.collides(outside).any()
    # Strictly inside: points on the inflated boundary are free.
    assert not world.collides(np.array([[2.5, 1.0], [10.0, 1.5]])).any()


def test_collides_respects_region():
    world = World([SQUARE], region=(-5, -5, 5, 5))
    pts = np.array([[6.0, 0.0], [0.0, -5.5], [4.0, 4.0]])
    np.testing.assert_array_equal(world.collides(pts), [True, True, False])
    np.testing.assert_array_equal(world.collides(pts, respect_region=False), [False] * 3)


def test_clearance_circle_exact_and_polygon_sign():
    world = World([CIRCLE], margin=0.5)
    pts = np.array([[5.0, 0.0], [0.0, 1.0], [3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(world.clearance(pts), [2.5, -1.5, 2.5, -2.5], atol=1e-12)
    square = World([SQUARE], margin=0.5)
    np.testing.assert_allclose(
        square.clearance(np.array([[1.0, 1.0], [4.0, 1.0], [3.5, 3.5]])),
        [-1.5, 1.5, math.sqrt(2)],
        atol=1e-12,
    )
    np.testing.assert_allclose(square.nearest_obstacle_distance([[1.0, 1.0], [4.0, 1.0]]), [0, 1.5])
    np.testing.assert_allclose(
        square.nearest_obstacle_distance([[4.0, 1.0]], inflated=False), [2.0]
    )


# ---------------------------------------------------------------- paths


def test_path_clear_catches_polyline_cutting_a_corner():
    world = World([SQUARE])
    # y = x + 1.8 clips the corner (0, 2) by a chord of length 0.28 (depth 0.14).
    cutting = np.array([[-1.0, 0.8], [1.0, 2.8]])
    assert not world.polyline_clear(cutting)
    assert not world.segment_clear(*cutting)
    assert not world.path_clear(cutting, spacing=0.05)
    assert not world.path_clear(cutting, spacing=0.5, strict=True)
    hit = world.first_collision(cutting, spacing=0.05)
    assert hit is not None and hit.obstacle == 0
    assert hit.arc_length == pytest.approx(math.hypot(1.0, 1.0), abs=0.06)
    # y = x + 2.2 passes the corner at distance 0.2 / sqrt(2).
    passing = np.array([[-1.0, 1.2], [1.0, 3.2]])
    assert world.polyline_clear(passing)
    assert world.path_clear(passing, spacing=0.1, strict=True)
    assert world.first_collision(passing, spacing=0.1) is None


class _Arc:
    """A path object of the kind ph.py provides: a half circle of radius 3 around the origin."""

    def sample_by_arclength(self, ds: float) -> np.ndarray:
        n = max(2, math.ceil(3 * math.pi / ds) + 1)
        t = np.linspace(0.0, math.pi, n)
        return 3.0 * np.column_stack([np.cos(t), np.sin(t)])


def test_path_objects_with_sample_by_arclength():
    assert World([CIRCLE], margin=0.5).path_clear(_Arc(), spacing=0.1, strict=True)
    assert not World([CIRCLE], margin=1.5).path_clear(_Arc(), spacing=0.1)
    assert World([CIRCLE], margin=0.5).path_clearance(_Arc(), 0.1) == pytest.approx(0.5)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-4.0, 6.0), min_size=4, max_size=4), st.sampled_from([0.05, 0.3, 1.0]))
def test_strict_sampled_check_certifies_the_segment(coords, spacing):
    world = World([SQUARE, Obstacle(center=(4.0, 4.0), radius=1.0)], margin=0.2)
    segment = np.array(coords).reshape(2, 2)
    if world.path_clear(segment, spacing=spacing, strict=True):
        assert world.polyline_clear(segment)
    if not world.polyline_clear(segment):
        assert not world.path_clear(segment, spacing=spacing, strict=True)


def test_visibility_path_never_shorter_than_straight_and_equal_when_clear():
    world = four_obstacle_world()
    starts, goals = free_points(world, 8, seed=1), free_points(world, 12, seed=2)
    table = world.pairwise_lengths(starts, goals)
    straight = np.linalg.norm(starts[:, None, :] - goals[None, :, :], axis=2)
    assert np.all(table >= straight - 1e-9)
    n_detours = 0
    for i, a in enumerate(starts):
        for j, b in enumerate(goals):
            length, waypoints = world.shortest_path(a, b)
            assert length == pytest.approx(table[i, j], rel=1e-12)
            if world.segment_clear(a, b):
                assert length == pytest.approx(straight[i, j], rel=1e-12)
                assert len(waypoints) == 2
            else:
                n_detours += 1
                assert length > straight[i, j]
                assert world.polyline_clear(waypoints)
    assert n_detours > 0


def test_graph_is_cached_and_visible_respects_region():
    world = four_obstacle_world()
    assert world.graph is world.graph
    assert world.graph.number_of_edges() > 0
    assert world.visible((100.0, 100.0), (3000.0, 100.0))
    assert not world.visible((100.0, 100.0), (3300.0, 100.0))
    assert not world.visible((700.0, 1100.0), (1200.0, 1100.0))


def test_from_scenario_uses_safety_margin_and_region():
    scenario = Scenario(
        name="w",
        params=Params(safety_margin=7.0),
        region=(0.0, 0.0, 100.0, 100.0),
        uavs=(),
        targets=(),
        obstacles=(Obstacle(center=(50.0, 50.0), radius=10.0),),
    )
    world = World.from_scenario(scenario)
    assert world.margin == 7.0 and world.bounds == (0.0, 0.0, 100.0, 100.0)
    assert World.from_scenario(scenario, margin=0.0).clearance([[50.0, 65.0]])[0] == 5.0
    free = world.free_space()
    assert free.area == pytest.approx(100.0**2 - math.pi * 17.0**2, rel=1e-3)


# ---------------------------------------------------------------- NLP descriptions


@pytest.mark.parametrize("obstacle", [U_SHAPE, SQUARE])
def test_convex_parts_cover_the_inflated_polygon(obstacle):
    world = World([obstacle], margin=0.5)
    parts = world.convex_parts()
    polygon = world.inflated_shapes[0]
    area = 0.0
    for A, b in parts:
        np.testing.assert_allclose(np.linalg.norm(A, axis=1), 1.0)
        piece = shapely.Polygon(_vertices_of(A, b))
        assert piece.is_valid
        area += piece.area
    assert area == pytest.approx(polygon.area, rel=1e-9)
    rng = np.random.default_rng(3)
    xmin, ymin, xmax, ymax = polygon.bounds
    pts = rng.uniform((xmin - 1, ymin - 1), (xmax + 1, ymax + 1), size=(4000, 2))
    inside = shapely.contains_xy(polygon, pts[:, 0], pts[:, 1])
    in_some = np.zeros(len(pts), dtype=bool)
    for A, b in parts:
        in_some |= np.all(pts @ A.T <= b + 1e-9, axis=1)
    np.testing.assert_array_equal(in_some, inside)
    keep_outs = world.keep_out_constraints()
    separation = np.max(np.column_stack([-c.separation(pts) for c in keep_outs]), axis=1)
    np.testing.assert_array_equal(separation > 0, in_some)


def _vertices_of(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vertices of a convex polygon given by consecutive edge lines (CCW order)."""
    nxt = np.roll(np.arange(len(b)), -1)
    return np.array(
        [
            np.linalg.solve(np.vstack([A[i], A[j]]), [b[i], b[j]])
            for i, j in zip(range(len(b)), nxt, strict=True)
        ]
    )


def test_keep_outs_for_circles_are_exact():
    world = World([CIRCLE, SQUARE], margin=0.5)
    keep_outs = world.keep_out_constraints()
    assert [c.obstacle for c in keep_outs] == [0, 1]
    circle = keep_outs[0]
    np.testing.assert_allclose(circle.center, [0.0, 0.0])
    assert circle.radius == 2.5
    np.testing.assert_allclose(circle.separation(np.array([[5.0, 0.0]])), [2.5])


def test_escape_sector_points_along_or_away_from_a_wall_and_round_a_corner():
    world = World([], region=(0.0, 0.0, 1000.0, 1000.0))
    assert world.escape_sector((500.0, 500.0), 50.0) is None
    lo, hi = world.escape_sector((500.0, 20.0), 50.0)  # south wall: east, north or west
    assert (lo, hi) == pytest.approx((0.0, math.pi))
    # North-east corner, 40 m and 30 m from the walls: not the south-west quarter (arriving
    # there means coming from the corner) but headings whose turning circle fits inside.
    lo, hi = world.escape_sector((960.0, 970.0), 50.0)
    assert 0.0 < hi - lo < math.pi / 2
    for heading in np.linspace(lo, hi, 7):
        normal = np.array([-math.sin(heading), math.cos(heading)])
        centres = np.array([960.0, 970.0]) + 50.0 * np.array([normal, -normal])
        assert ((centres >= 50.0 - 1e-6) & (centres <= 950.0 + 1e-6)).all(axis=1).any()
    assert not lo <= -0.75 * math.pi <= hi and not lo <= 1.25 * math.pi <= hi
    narrow = World([], region=(0.0, 0.0, 60.0, 1000.0))
    assert narrow.escape_sector((30.0, 500.0), 50.0) is None  # facing walls: nothing helps
    assert World([]).escape_sector((0.0, 0.0), 50.0) is None


def test_tangent_graph_gives_the_full_visibility_graph_lengths():
    """Dropping edges not tangent at both ends and testing through the STR tree changes no
    query length against the full graph on the union of planning polygons."""
    import networkx as nx
    import shapely

    rng = np.random.default_rng(4)
    obstacles = [Obstacle(center=(float(x), float(y)), radius=float(r))
                 for x, y, r in zip(rng.uniform(300, 2700, 12), rng.uniform(300, 2700, 12),
                                    rng.uniform(40, 160, 12), strict=True)]
    obstacles.append(Obstacle(vertices=((1000.0, 1000.0), (1800.0, 1100.0), (1200.0, 1300.0),
                                        (1900.0, 1700.0), (900.0, 1600.0))))  # non-convex
    world = World(obstacles, margin=10.0, region=(0.0, 0.0, 3000.0, 3000.0))
    nodes = world._graph_nodes
    geom = world._planning_geometry
    full = nx.Graph()
    full.add_nodes_from(range(len(nodes)))
    for a in range(len(nodes)):
        for b in range(a + 1, len(nodes)):
            line = shapely.LineString([nodes[a], nodes[b]])
            if not (line.crosses(geom) or line.within(geom)):
                full.add_edge(a, b, weight=float(np.linalg.norm(nodes[a] - nodes[b])))
    assert world.graph.number_of_edges() < full.number_of_edges()
    points = []
    while len(points) < 16:
        p = rng.uniform(0, 3000, 2)
        if not world.collides(p[None])[0]:
            points.append(p)
    for p, q in zip(points[:8], points[8:], strict=True):
        length, _ = world.shortest_path(p, q)
        if world.segment_clear(p, q):
            continue
        g = full.copy()
        for name, end in (("p", p), ("q", q)):
            g.add_node(name)
            for k, node in enumerate(nodes):
                if world.segment_clear(end, node):
                    g.add_edge(name, k, weight=float(np.linalg.norm(node - end)))
        assert length == pytest.approx(nx.shortest_path_length(g, "p", "q", weight="weight"),
                                       rel=1e-12)
