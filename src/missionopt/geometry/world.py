"""The obstacle world: inflated obstacles, collision and clearance checks, visibility-graph paths.

Obstacles are grown by a safety margin. Circles are kept exact (centre, radius + margin) for
collision, clearance and segment tests. Polygons are grown with mitred corners
(``Obstacle.shape(margin)``): a polygon that contains the true margin set (points within
``margin`` of the obstacle), so every check against it is conservative and it stays a polygon for
the visibility graph and the convex half-plane description.

Sampled path checks. A check that only looks at samples ``ds`` apart along the path can miss a
penetration between two samples: a smooth path bending with radius ``R`` past a straight edge, or a
straight path past a circular obstacle of radius ``R``, can dip up to about ``ds**2 / (8 R)`` (the
sagitta of a chord of length ``ds``); a straight path cutting a sharp corner of interior angle
``a`` can dip up to ``ds / (2 tan(a / 2))`` (``ds / 2`` at a right angle). Because clearance is
1-Lipschitz along the path, every point of the path is within ``ds / 2`` of a sample, so a path
whose samples all have clearance ``>= ds / 2`` is clear everywhere: ``path_clear(..., strict=True)``
certifies this way. Equivalently, inflate the obstacles by the sampling error.

Visibility graph. Each circle is replaced by a regular polygon *circumscribing* the inflated
circle (its edges are tangent to the circle), so a polyline through its vertices stays outside
the true circle; the cost is a length excess of at most a factor ``1 / cos(pi / circle_sides)``
on the arcs. Nodes are the convex corners of the union of these planning polygons (reflex corners
never lie on a shortest path); edges join mutually visible nodes whose segment is tangent to
the obstacle at both ends (a shortest path bends round each corner it visits, so no other edge
can lie on one: the query lengths are those of the full graph, node-to-node distances may be
longer). Visibility is tested only for those pairs, each against the polygons whose bounding
boxes it meets (an STR tree): 30 circles build in 0.2 s instead of 24 s. All-pairs distances
on that static graph are computed once, so a query only links its two end points to the graph.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import networkx as nx
import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry.polygon import orient

if TYPE_CHECKING:
    from missionopt.scenario.model import Obstacle, Scenario

Bounds = tuple[float, float, float, float]

# Relative tolerance for "strictly inside" a circle, so points exactly on a tangent are free.
_CIRCLE_TOL = 1e-9
# Node pairs tested at a time while building the visibility graph.
_PAIR_CHUNK = 1 << 20
# Headings sampled by the corner escape sector, and the turning circle it first tries (x R_min).
_HEADINGS = np.linspace(-math.pi, math.pi, 720, endpoint=False)
_CORNER_SLACK = 1.2


class NoPathError(ValueError):
    """No obstacle-free path exists between two points."""


@runtime_checkable
class SampledPath(Protocol):
    def sample_by_arclength(self, ds: float) -> np.ndarray: ...


PathLike = SampledPath | np.ndarray | Sequence[Sequence[float]]


@dataclass(frozen=True)
class Collision:
    """First sampled point of a path in collision; ``obstacle`` is None when it left the region."""

    arc_length: float
    point: np.ndarray
    obstacle: int | None


@dataclass(frozen=True)
class CircleKeepOut:
    """Keep-out disc of an inflated circle: feasible where ``|x - center| >= radius``."""

    obstacle: int
    center: np.ndarray
    radius: float

    def separation(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance to the disc boundary (negative inside)."""
        return np.linalg.norm(_as_points(points) - self.center, axis=1) - self.radius


@dataclass(frozen=True)
class ConvexKeepOut:
    """One convex piece ``{x : A x <= b}`` of an inflated polygon (rows of ``A`` are unit normals).

    Feasible where ``max_i(A_i x - b_i) >= 0``. That max is piecewise smooth: inside the piece it
    is exactly minus the distance to the piece boundary; outside it is a lower bound on the
    distance. A non-convex polygon is the union of several such pieces and a point must be outside
    every one of them.
    """

    obstacle: int
    A: np.ndarray
    b: np.ndarray

    def separation(self, points: np.ndarray) -> np.ndarray:
        return np.max(_as_points(points) @ self.A.T - self.b, axis=1)


class World:
    """Inflated obstacles in an optional rectangular region ``(xmin, ymin, xmax, ymax)``."""

    def __init__(
        self,
        obstacles: Sequence[Obstacle],
        margin: float = 0.0,
        region: Sequence[float] | None = None,
        circle_sides: int = 32,
    ) -> None:
        if not math.isfinite(margin) or margin < 0:
            raise ValueError(f"margin must be a finite number >= 0, got {margin}")
        if circle_sides < 8:
            raise ValueError(f"circle_sides must be at least 8, got {circle_sides}")
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        self.margin = float(margin)
        self.region: Bounds | None = None
        if region is not None:
            xmin, ymin, xmax, ymax = (float(v) for v in region)
            if not (xmin < xmax and ymin < ymax):
                raise ValueError(f"region must be (xmin, ymin, xmax, ymax), min < max: {region}")
            self.region = (xmin, ymin, xmax, ymax)
        self.circle_sides = int(circle_sides)

        self.raw_shapes = [ob.shape(0.0) for ob in self.obstacles]
        self.inflated_shapes = [ob.shape(self.margin) for ob in self.obstacles]
        self._circle_index = np.array(
            [k for k, ob in enumerate(self.obstacles) if ob.is_circle], dtype=np.int64
        )
        self._polygon_index = np.array(
            [k for k, ob in enumerate(self.obstacles) if not ob.is_circle], dtype=np.int64
        )
        self._centers = np.array(
            [self.obstacles[k].center for k in self._circle_index], dtype=float
        ).reshape(-1, 2)
        self._radii = np.array(
            [float(self.obstacles[k].radius) + self.margin for k in self._circle_index]  # type: ignore[arg-type]
        )
        self._polygons = [self.inflated_shapes[k] for k in self._polygon_index]
        self._polygon_boundaries = [p.boundary for p in self._polygons]
        for geom in self._polygons + self._polygon_boundaries:
            shapely.prepare(geom)
        self._polygon_union = shapely.union_all(self._polygons) if self._polygons else None
        if self._polygon_union is not None:
            shapely.prepare(self._polygon_union)

    @classmethod
    def from_scenario(cls, scenario: Scenario, margin: float | None = None) -> World:
        """The scenario's obstacles and region; margin defaults to ``params.safety_margin``."""
        if margin is None:
            margin = scenario.params.safety_margin
        return cls(scenario.obstacles, margin=margin, region=scenario.region)

    # ---------------------------------------------------------------- point queries

    @property
    def bounds(self) -> Bounds | None:
        """The region, else the bounds of the inflated obstacles, else None."""
        if self.region is not None:
            return self.region
        if not self.inflated_shapes:
            return None
        xmin, ymin, xmax, ymax = shapely.total_bounds(self.inflated_shapes)
        return (float(xmin), float(ymin), float(xmax), float(ymax))

    def collides(self, points: np.ndarray, respect_region: bool = True) -> np.ndarray:
        """True where a point is strictly inside an inflated obstacle (or outside the region)."""
        pts = _as_points(points)
        hit = np.zeros(len(pts), dtype=bool)
        if len(self._radii):
            hit |= np.any(self._circle_signed(pts) < 0.0, axis=1)
        if self._polygon_union is not None:
            hit |= shapely.contains_xy(self._polygon_union, pts[:, 0], pts[:, 1])
        if respect_region and self.region is not None:
            hit |= ~self._in_region(pts)
        return hit

    def clearance(self, points: np.ndarray, respect_region: bool = False) -> np.ndarray:
        """Signed distance to the nearest inflated obstacle boundary (negative inside).

        Exact for circles and for the (mitred) inflated polygons. Inside overlapping obstacles it
        is the most negative of the per-obstacle values. With ``respect_region`` the distance to
        the region walls (negative outside) is included. ``+inf`` when there is nothing to hit.
        """
        pts = _as_points(points)
        per_obstacle = self._signed_per_obstacle(pts)
        result = per_obstacle.min(axis=1) if per_obstacle.shape[1] else np.full(len(pts), np.inf)
        if respect_region and self.region is not None:
            xmin, ymin, xmax, ymax = self.region
            wall = np.minimum.reduce(
                [pts[:, 0] - xmin, xmax - pts[:, 0], pts[:, 1] - ymin, ymax - pts[:, 1]]
            )
            result = np.minimum(result, wall)
        return result

    def nearest_obstacle_distance(self, points: np.ndarray, inflated: bool = True) -> np.ndarray:
        """Euclidean distance to the nearest (inflated or raw) obstacle, 0 inside; inf if none."""
        pts = _as_points(points)
        if not self.obstacles:
            return np.full(len(pts), np.inf)
        if inflated:
            return np.maximum(self._signed_per_obstacle(pts).min(axis=1), 0.0)
        geoms = shapely.points(pts)
        out = np.full(len(pts), np.inf)
        for k, ob in enumerate(self.obstacles):
            if ob.is_circle:
                d = np.linalg.norm(pts - np.asarray(ob.center), axis=1) - float(ob.radius)  # type: ignore[arg-type]
                out = np.minimum(out, np.maximum(d, 0.0))
            else:
                out = np.minimum(out, shapely.distance(self.raw_shapes[k], geoms))
        return out

    # ---------------------------------------------------------------- segment queries

    def segment_clear(self, a: Sequence[float], b: Sequence[float]) -> bool:
        """Exact test: the segment a-b does not enter the interior of any inflated obstacle."""
        p, q = _as_points(a), _as_points(b)
        return not bool(self._segments_blocked(p, q)[0])

    def direct(self, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Per pair: whether ``shortest_path(start, goal)`` is the straight segment, i.e.
        both ends are finite, inside the region and outside every inflated obstacle and the
        segment is clear (False wherever it is not, or would raise)."""
        p, q = _as_points(starts), _as_points(goals)
        ok = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
        if ok.any():
            ok[ok] &= ~self.collides(p[ok]) & ~self.collides(q[ok])
        if ok.any():
            ok[ok] &= ~self._segments_blocked(p[ok], q[ok])
        return ok

    def escape_sector(self, point: Sequence[float],
                      min_turn_radius: float) -> tuple[float, float] | None:
        """Arrival headings at ``point`` from which a UAV can still turn inside the region,
        as a sector (lo, hi). Near one wall (closer than 2 R_min): the headings along or away
        from it (half the circle). In a corner (two walls that close): the widest arc of
        headings whose turning circle fits inside the region, tried at ``_CORNER_SLACK``
        R_min and then R_min (``_turnable_headings``): the quarter pointing away from both
        walls cannot be arrived at, since the path into it would have come from the corner.
        None when no wall is that close, or when two facing walls are (no heading helps)."""
        if self.region is None:
            return None
        x, y = float(point[0]), float(point[1])
        xmin, ymin, xmax, ymax = self.region
        reach = 2.0 * min_turn_radius
        normals = [n for d, n in ((x - xmin, (1.0, 0.0)), (xmax - x, (-1.0, 0.0)),
                                  (y - ymin, (0.0, 1.0)), (ymax - y, (0.0, -1.0))) if d < reach]
        if not normals or len(normals) > 2:
            return None
        total = np.sum(normals, axis=0)
        if not total.any():
            return None
        if len(normals) == 2:
            for radius in (_CORNER_SLACK * min_turn_radius, min_turn_radius):
                arc = _widest_arc(self._turnable_headings((x, y), radius))
                if arc is not None:
                    return arc
            return None
        mid = math.atan2(total[1], total[0])
        return (mid - math.pi / 2.0, mid + math.pi / 2.0)

    def _turnable_headings(self, point: tuple[float, float], radius: float) -> np.ndarray:
        """Per heading of ``_HEADINGS``: whether a turning circle of ``radius`` tangent to it
        at ``point`` (left or right) lies inside the region. Such a heading can be both
        arrived at and left along that circle."""
        assert self.region is not None
        xmin, ymin, xmax, ymax = self.region
        normal = np.stack([-np.sin(_HEADINGS), np.cos(_HEADINGS)], axis=1)
        lo = np.array([xmin + radius, ymin + radius]) - 1e-9
        hi = np.array([xmax - radius, ymax - radius]) + 1e-9
        ok = np.zeros(len(_HEADINGS), dtype=bool)
        for side in (1.0, -1.0):
            centre = np.asarray(point) + side * radius * normal
            ok |= ((centre >= lo) & (centre <= hi)).all(axis=1)
        return ok

    def corner_excess(self, points: np.ndarray, min_turn_radius: float) -> np.ndarray:
        """Per point: how far (m) it lies outside every disc of radius ``min_turn_radius``
        inside the region, i.e. outside the region with its corners rounded to that radius.
        A UAV arriving at a point with excess > 0 cannot turn back inside the region (nor
        arrive within its escape sector): every path through the point leaves the region.
        Zeros without a region, or when the region is narrower than two radii (no disc fits
        and ``escape_sector`` gives up there too)."""
        pts = _as_points(points)
        if self.region is None:
            return np.zeros(len(pts))
        r = float(min_turn_radius)
        xmin, ymin, xmax, ymax = self.region
        if xmax - xmin < 2.0 * r or ymax - ymin < 2.0 * r:
            return np.zeros(len(pts))
        centre = np.clip(pts, [xmin + r, ymin + r], [xmax - r, ymax - r])
        return np.maximum(np.linalg.norm(pts - centre, axis=1) - r, 0.0)

    def visible(self, a: Sequence[float], b: Sequence[float]) -> bool:
        """Both ends free (inside the region, if any) and the segment between them clear."""
        ends = np.vstack([_as_points(a), _as_points(b)])
        return not self.collides(ends).any() and self.segment_clear(a, b)

    def polyline_clear(self, vertices: np.ndarray) -> bool:
        """Exact test of every segment of a polyline (and the region, if any)."""
        pts = _as_points(vertices)
        if self.collides(pts).any():
            return False
        return len(pts) < 2 or not self._segments_blocked(pts[:-1], pts[1:]).any()

    # ---------------------------------------------------------------- sampled path queries

    def path_clear(self, path: PathLike, spacing: float = 1.0, strict: bool = False) -> bool:
        """Sampled check at arc-length ``spacing`` (see the module notes on what it can miss).

        With ``strict`` every sample must have clearance ``>= spacing / 2``, which certifies the
        continuous path (clearance is 1-Lipschitz along it).
        """
        samples = sample_path(path, spacing)
        if self.collides(samples).any():
            return False
        return not strict or bool(np.all(self.clearance(samples) >= 0.5 * spacing))

    def path_clearance(self, path: PathLike, spacing: float = 1.0) -> float:
        """Least clearance over the samples; the true minimum is at least this minus spacing/2."""
        return float(np.min(self.clearance(sample_path(path, spacing))))

    def first_collision(self, path: PathLike, spacing: float = 1.0) -> Collision | None:
        """The first sample in collision (arc length measured along the samples), or None."""
        samples = sample_path(path, spacing)
        hit = np.flatnonzero(self.collides(samples))
        if not len(hit):
            return None
        i = int(hit[0])
        arc = float(np.sum(np.linalg.norm(np.diff(samples[: i + 1], axis=0), axis=1)))
        point = samples[i].copy()
        signed = self._signed_per_obstacle(point[None, :])[0]
        obstacle = int(self._order[np.argmin(signed)]) if len(signed) and signed.min() < 0 else None
        return Collision(arc_length=arc, point=point, obstacle=obstacle)

    # ---------------------------------------------------------------- shortest paths

    @cached_property
    def graph(self) -> nx.Graph:
        """The static visibility graph: nodes 0..n-1 with ``pos``, edges with ``weight``."""
        nodes, before, after = self._graph_corners
        g = nx.Graph()
        for i, p in enumerate(nodes):
            g.add_node(i, pos=(float(p[0]), float(p[1])))
        if len(nodes) > 1:
            pairs_i, pairs_j = np.triu_indices(len(nodes), k=1)
            kept_i, kept_j = [], []
            for start in range(0, len(pairs_i), _PAIR_CHUNK):  # bounded memory
                i = pairs_i[start:start + _PAIR_CHUNK]
                j = pairs_j[start:start + _PAIR_CHUNK]
                # Only edges tangent to the obstacle at both ends can lie on a shortest path
                # (it bends round every corner it visits): the others are not tested at all.
                keep = (_supporting(nodes[i], nodes[j], before[i], after[i])
                        & _supporting(nodes[j], nodes[i], before[j], after[j]))
                i, j = i[keep], j[keep]
                blocked = self._planning_blocked(nodes[i], nodes[j])
                kept_i.append(i[~blocked])
                kept_j.append(j[~blocked])
            i, j = np.concatenate(kept_i), np.concatenate(kept_j)
            lengths = np.linalg.norm(nodes[i] - nodes[j], axis=1)
            g.add_weighted_edges_from(zip(i.tolist(), j.tolist(), lengths.tolist(), strict=True))
        return g

    def shortest_path(self, a: Sequence[float], b: Sequence[float]) -> tuple[float, np.ndarray]:
        """Shortest obstacle-free polyline from a to b: ``(length, waypoints (k, 2))``.

        The waypoints include a and b. Raises ``NoPathError`` when an end is inside an obstacle
        or outside the region, or when the two ends are not connected in free space.
        """
        p, q = self._check_endpoint(a, "start"), self._check_endpoint(b, "goal")
        if not self._segments_blocked(p[None, :], q[None, :])[0]:
            return float(np.linalg.norm(q - p)), np.vstack([p, q])
        dist, pred = self._from_point(*self._links(p))
        ib, db = self._links(q)
        total = dist[ib] + db
        if not total.size or not np.isfinite(total.min()):
            raise NoPathError(_disconnected_message(p, q))
        kb = int(np.argmin(total))
        chain = _reconstruct(pred, len(dist) - 1, int(ib[kb]))[1:]
        waypoints = np.vstack([p, self._graph_nodes[chain], q])
        return float(total[kb]), waypoints

    def pairwise_lengths(
        self, starts: np.ndarray, goals: np.ndarray, unreachable: str = "raise"
    ) -> np.ndarray:
        """Shortest-path lengths from each start to each goal, shape (m, k).

        ``unreachable="raise"`` raises ``NoPathError`` for a disconnected pair; ``"inf"`` puts
        ``inf`` there. An end inside an obstacle always raises.
        """
        if unreachable not in ("raise", "inf"):
            raise ValueError(f"unreachable must be 'raise' or 'inf', got {unreachable!r}")
        sp, gp = _as_points(starts), _as_points(goals)
        for p in sp:
            self._check_endpoint(p, "start")
        for q in gp:
            self._check_endpoint(q, "goal")
        m, k = len(sp), len(gp)
        si, sj = np.repeat(np.arange(m), k), np.tile(np.arange(k), m)
        direct = ~self._segments_blocked(sp[si], gp[sj])
        out = np.where(direct, np.linalg.norm(sp[si] - gp[sj], axis=1), np.inf).reshape(m, k)
        if direct.all():
            return out
        from_starts: dict[int, np.ndarray] = {}
        goal_links = [self._links(q) for q in gp]
        for r, c in zip(si[~direct].tolist(), sj[~direct].tolist(), strict=True):
            if r not in from_starts:
                from_starts[r] = self._from_point(*self._links(sp[r]))[0]
            ib, db = goal_links[c]
            total = from_starts[r][ib] + db
            out[r, c] = total.min() if total.size else np.inf
        if unreachable == "raise" and not np.isfinite(out).all():
            r, c = np.argwhere(~np.isfinite(out))[0]
            raise NoPathError(_disconnected_message(sp[r], gp[c]))
        return out

    # ---------------------------------------------------------------- regions and constraints

    def free_space(self) -> shapely.Geometry:
        """The region minus the inflated obstacles (circles as fine inscribed polygons)."""
        if self.region is None:
            raise ValueError("free_space needs a region; build the World with region=...")
        box = shapely.box(*self.region)
        if not self.inflated_shapes:
            return box
        return shapely.difference(box, shapely.union_all(self.inflated_shapes))

    def convex_parts(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Convex pieces ``(A, b)``, ``A x <= b`` inside, covering every inflated polygon.

        Circles are not included (see ``keep_out_constraints``). Each polygon is triangulated
        (constrained Delaunay) and neighbouring pieces are merged while the union stays convex.
        """
        return [(part.A, part.b) for part in self._convex_keep_outs]

    def keep_out_constraints(self) -> list[CircleKeepOut | ConvexKeepOut]:
        """Smooth(-ish) constraint descriptions for NLP planners, one or more per obstacle."""
        circles: list[CircleKeepOut | ConvexKeepOut] = [
            CircleKeepOut(int(k), self._centers[i].copy(), float(self._radii[i]))
            for i, k in enumerate(self._circle_index)
        ]
        return sorted(circles + list(self._convex_keep_outs), key=lambda c: c.obstacle)

    # ---------------------------------------------------------------- internals

    @cached_property
    def _order(self) -> np.ndarray:
        """Obstacle index of each column of ``_signed_per_obstacle``."""
        return np.concatenate([self._circle_index, self._polygon_index])

    def _circle_signed(self, pts: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(pts[:, None, :] - self._centers[None, :, :], axis=2)
        # A tiny tolerance so points on the boundary (tangent points) count as free.
        return d - self._radii[None, :] * (1.0 - _CIRCLE_TOL)

    def _signed_per_obstacle(self, pts: np.ndarray) -> np.ndarray:
        cols = [np.linalg.norm(pts[:, None, :] - self._centers[None], axis=2) - self._radii]
        if self._polygons:
            geoms = shapely.points(pts)
            for poly, ring in zip(self._polygons, self._polygon_boundaries, strict=True):
                d = shapely.distance(ring, geoms)
                inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
                cols.append(np.where(inside, -d, d)[:, None])
        return np.hstack(cols)

    def _in_region(self, pts: np.ndarray) -> np.ndarray:
        assert self.region is not None
        xmin, ymin, xmax, ymax = self.region
        x, y = pts[:, 0], pts[:, 1]
        return (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)

    def _segments_blocked(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Exact: segment p_i-q_i enters an inflated obstacle's interior (region not checked)."""
        blocked = np.zeros(len(p), dtype=bool)
        if len(self._radii):
            blocked |= np.any(
                _segment_circle_distance(p, q, self._centers) < self._radii * (1.0 - _CIRCLE_TOL),
                axis=1,
            )
        if self._polygon_union is not None:
            blocked |= _lines_enter(p, q, self._polygon_tree)
        return blocked

    @cached_property
    def _planning_geometry(self) -> shapely.Geometry | None:
        """Union of the inflated polygons and the polygons circumscribing the inflated circles."""
        shapes = list(self._polygons) + [
            self.obstacles[k].planning_shape(self.margin, self.circle_sides)
            for k in self._circle_index
        ]
        if not shapes:
            return None
        geom = shapely.union_all(shapes)
        shapely.prepare(geom)
        return geom

    @cached_property
    def _polygon_tree(self) -> shapely.STRtree:
        """The parts of the inflated-polygon union, indexed for segment tests."""
        return shapely.STRtree(shapely.get_parts(self._polygon_union))

    @cached_property
    def _planning_tree(self) -> shapely.STRtree | None:
        geom = self._planning_geometry
        return None if geom is None else shapely.STRtree(shapely.get_parts(geom))

    def _planning_blocked(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        tree = self._planning_tree
        return np.zeros(len(p), dtype=bool) if tree is None else _lines_enter(p, q, tree)

    @cached_property
    def _graph_nodes(self) -> np.ndarray:
        """Convex corners of the planning polygons inside the region."""
        return self._graph_corners[0]

    @cached_property
    def _graph_corners(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The graph nodes and, for each, the ring vertices before and after it."""
        geom = self._planning_geometry
        if geom is None:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
        corners, befores, afters = [], [], []
        for poly in shapely.get_parts(geom):
            poly = orient(poly, 1.0)
            for ring in [poly.exterior, *poly.interiors]:
                coords = np.asarray(ring.coords)[:-1]
                convex = _convex_corners(coords)
                corners.append(coords[convex])
                befores.append(np.roll(coords, 1, axis=0)[convex])
                afters.append(np.roll(coords, -1, axis=0)[convex])
        nodes, before, after = (np.vstack(parts) if parts else np.zeros((0, 2))
                                for parts in (corners, befores, afters))
        if self.region is not None and len(nodes):
            inside = self._in_region(nodes)
            nodes, before, after = nodes[inside], before[inside], after[inside]
        return nodes, before, after

    @cached_property
    def _graph_matrix(self) -> Any:
        """The visibility graph's edge lengths as a sparse matrix with one spare row and
        column (for the point ``_from_point`` starts from)."""
        g = self.graph
        n = g.number_of_nodes()
        edges = np.array([(u, v, w) for u, v, w in g.edges(data="weight")]).reshape(-1, 3)
        return coo_matrix(
            (edges[:, 2], (edges[:, 0].astype(int), edges[:, 1].astype(int))),
            shape=(n + 1, n + 1)).tocsr()

    def _from_point(self, links: np.ndarray, lengths: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Distances and predecessors from a free point, seeing graph nodes ``links`` at
        ``lengths``, to every node; the point is the extra last node (one Dijkstra: all pairs
        cost seconds on the thousands of nodes of 60 circles)."""
        n = self.graph.number_of_nodes()
        # Explicit zeros are not edges to csgraph: a point on a node reaches it at 1e-300.
        spokes = coo_matrix((np.maximum(lengths, 1e-300), (np.full(len(links), n), links)),
                            shape=(n + 1, n + 1))
        dist, pred = dijkstra((self._graph_matrix + spokes).tocsr(), directed=False,
                              indices=n, return_predecessors=True)
        return dist, pred

    def _links(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Graph nodes visible from a free point p (exact test) and their distances."""
        nodes = self._graph_nodes
        if not len(nodes):
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        starts = np.broadcast_to(p, nodes.shape)
        seen = ~self._segments_blocked(starts, nodes)
        idx = np.flatnonzero(seen)
        return idx, np.linalg.norm(nodes[idx] - p, axis=1)

    def _check_endpoint(self, point: Sequence[float] | np.ndarray, role: str) -> np.ndarray:
        p = _as_points(point)
        if p.shape != (1, 2) or not np.isfinite(p).all():
            raise ValueError(f"{role} must be a finite (x, y) point, got {point!r}")
        if self.region is not None and not self._in_region(p)[0]:
            raise NoPathError(f"{role} {_fmt(p[0])} lies outside the region {self.region}")
        signed = self._signed_per_obstacle(p)[0] if self.obstacles else np.zeros(0)
        if self.collides(p, respect_region=False)[0]:
            k = int(self._order[np.argmin(signed)])
            raise NoPathError(
                f"{role} {_fmt(p[0])} lies inside obstacle {k} inflated by margin {self.margin}"
            )
        return p[0]

    @cached_property
    def _convex_keep_outs(self) -> list[ConvexKeepOut]:
        out = []
        for k, poly in zip(self._polygon_index, self._polygons, strict=True):
            for piece in _convex_decomposition(poly):
                A, b = _half_planes(piece)
                out.append(ConvexKeepOut(int(k), A, b))
        return out


# -------------------------------------------------------------------- module helpers


def sample_path(path: PathLike, spacing: float) -> np.ndarray:
    """Points along a path at most ``spacing`` apart by arc length, ends and vertices included.

    ``path`` is an object with ``sample_by_arclength(ds)`` or an (n, 2) array of polyline
    vertices, which is densified here.
    """
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be a positive number, got {spacing}")
    if isinstance(path, SampledPath):
        return _as_points(path.sample_by_arclength(spacing))
    vertices = _as_points(path)
    if len(vertices) < 2:
        return vertices
    seg = np.linalg.norm(np.diff(vertices, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(1, math.ceil(s[-1] / spacing))
    s_new = np.union1d(np.linspace(0.0, s[-1], n + 1), s)
    # np.interp needs increasing abscissae: drop repeated vertices (zero-length segments).
    keep = np.concatenate([[True], seg > 0])
    return np.column_stack(
        [np.interp(s_new, s[keep], vertices[keep, 0]), np.interp(s_new, s[keep], vertices[keep, 1])]
    )


def _as_points(points: object) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"expected (n, 2) points, got an array of shape {np.shape(points)}")
    return arr


def _fmt(p: np.ndarray) -> str:
    return f"({p[0]:.6g}, {p[1]:.6g})"


def _disconnected_message(p: np.ndarray, q: np.ndarray) -> str:
    return (
        f"no obstacle-free path from {_fmt(p)} to {_fmt(q)}: "
        "one end is enclosed by obstacles or the region boundary"
    )


def _segment_circle_distance(p: np.ndarray, q: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Distance from each segment p_i-q_i to each centre, shape (m, c)."""
    d = q - p
    dd = np.einsum("ij,ij->i", d, d)
    rel = centers[None, :, :] - p[:, None, :]
    t = np.einsum("ijk,ik->ij", rel, d) / np.where(dd > 0, dd, 1.0)[:, None]
    t = np.clip(t, 0.0, 1.0)
    closest = p[:, None, :] + t[:, :, None] * d[:, None, :]
    return np.linalg.norm(closest - centers[None, :, :], axis=2)


def _lines_enter(p: np.ndarray, q: np.ndarray, tree: shapely.STRtree) -> np.ndarray:
    """Segment interior meets the interior of one of the (disjoint) polygons in ``tree``
    (crosses it, or lies inside it): the same as against their union, but each segment is
    tested only against the polygons whose boxes it meets."""
    degenerate = np.all(p == q, axis=1)
    out = np.zeros(len(p), dtype=bool)
    if degenerate.any():
        points = shapely.points(p[degenerate])
        hit = tree.query(points, predicate="within")[0]
        out[np.flatnonzero(degenerate)[np.unique(hit)]] = True
    good = np.flatnonzero(~degenerate)
    if len(good):
        lines = shapely.linestrings(np.stack([p[good], q[good]], axis=1))
        for predicate in ("crosses", "within"):
            out[good[np.unique(tree.query(lines, predicate=predicate)[0])]] = True
    return out


def _supporting(at: np.ndarray, towards: np.ndarray, before: np.ndarray,
                after: np.ndarray) -> np.ndarray:
    """The line from corner ``at`` towards ``towards`` leaves the corner's two ring neighbours
    on one side (or on the line): it touches the obstacle there without cutting into it."""
    d = towards - at
    e1, e2 = before - at, after - at
    s1 = d[:, 0] * e1[:, 1] - d[:, 1] * e1[:, 0]
    s2 = d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]
    return s1 * s2 >= 0.0


def _convex_corners(ring: np.ndarray) -> np.ndarray:
    """Mask of the vertices of a ring (interior on the left) where the obstacle's interior
    angle is < pi."""
    prev, nxt = np.roll(ring, 1, axis=0), np.roll(ring, -1, axis=0)
    e1, e2 = ring - prev, nxt - ring
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    return cross > 1e-12 * scale


def _is_convex(poly: shapely.Polygon) -> bool:
    return bool(poly.area >= poly.convex_hull.area * (1.0 - 1e-9))


def _convex_decomposition(poly: shapely.Polygon) -> list[shapely.Polygon]:
    """Convex pieces of a polygon (Hertel-Mehlhorn): triangulate (constrained Delaunay), then
    remove each diagonal whose two pieces stay convex at both its ends once merged. Linear in
    the triangles (the pairwise merging it replaces took minutes on 2,000 vertices)."""
    if _is_convex(poly) and not list(poly.interiors):
        return [poly]
    index: dict[tuple[float, float], int] = {}
    rings: dict[int, list[int]] = {}
    for k, triangle in enumerate(shapely.get_parts(shapely.constrained_delaunay_triangles(poly))):
        (x0, y0), (x1, y1), (x2, y2) = np.asarray(triangle.exterior.coords)[:3]
        corners = [index.setdefault((float(x), float(y)), len(index))
                   for x, y in ((x0, y0), (x1, y1), (x2, y2))]
        counter_clockwise = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0) > 0.0
        rings[k] = corners if counter_clockwise else corners[::-1]
    xy = np.array(list(index), dtype=float)
    owner = {(ring[n - 1], ring[n]): k for k, ring in rings.items() for n in range(len(ring))}
    for a, b in sorted(owner):  # each diagonal (both directions present) once, a < b
        if a > b or (b, a) not in owner:
            continue
        first, second = owner[(a, b)], owner[(b, a)]
        if first == second:
            continue
        merged = _merged_ring(rings[first], rings[second], a, b)
        if merged is None or not (_turns_left(xy, merged, a) and _turns_left(xy, merged, b)):
            continue
        rings[first] = merged
        del rings[second]
        for n in range(len(merged)):
            owner[(merged[n - 1], merged[n])] = first
        del owner[(a, b)], owner[(b, a)]
    return [shapely.simplify(shapely.Polygon(xy[ring]), 0.0) for ring in rings.values()]


def _merged_ring(first: list[int], second: list[int], a: int, b: int) -> list[int] | None:
    """The counter-clockwise ring of two pieces sharing the edge a -> b of ``first`` (b -> a
    of ``second``): ``first`` from b round to a, then ``second`` from a round to b."""
    i, j = first.index(b), second.index(a)
    head = first[i:] + first[:i]  # b ... a
    tail = second[j:] + second[:j]  # a ... b
    if head[-1] != a or tail[-1] != b:
        return None
    return head + tail[1:-1]


def _turns_left(xy: np.ndarray, ring: list[int], vertex: int) -> bool:
    """The ring (counter-clockwise) is convex at ``vertex``: it turns left there, or goes
    straight on."""
    n = ring.index(vertex)
    p, q, r = xy[ring[n - 1]], xy[vertex], xy[ring[(n + 1) % len(ring)]]
    e1, e2 = q - p, r - q
    cross = e1[0] * e2[1] - e1[1] * e2[0]
    return bool(cross >= -1e-12 * float(np.linalg.norm(e1) * np.linalg.norm(e2)))


def _half_planes(piece: shapely.Polygon) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals A and offsets b of a convex polygon, ``A x <= b`` inside."""
    ring = np.asarray(orient(piece, 1.0).exterior.coords)
    edges = np.diff(ring, axis=0)
    lengths = np.linalg.norm(edges, axis=1)
    keep = lengths > 1e-12 * max(1.0, float(np.max(lengths)))
    normals = np.column_stack([edges[keep, 1], -edges[keep, 0]]) / lengths[keep, None]
    return normals, np.einsum("ij,ij->i", normals, ring[:-1][keep])


def _reconstruct(pred: np.ndarray, i: int, j: int) -> list[int]:
    """Nodes from i to j, ``pred`` being the predecessors from i (Dijkstra)."""
    chain = [j]
    while chain[-1] != i:
        chain.append(int(pred[chain[-1]]))
    return chain[::-1]


def _widest_arc(ok: np.ndarray) -> tuple[float, float] | None:
    """The widest circular run of True in ``ok`` (over ``_HEADINGS``) as (lo, hi) with
    lo < hi; None if there is none."""
    if not ok.any():
        return None
    if ok.all():
        return (-math.pi, math.pi)
    # Rotate so that index 0 is a False: runs then do not wrap.
    shift = int(np.argmin(ok))
    rolled = np.roll(ok, -shift).astype(np.int8)
    edges = np.diff(np.concatenate([[0], rolled, [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    k = int(np.argmax(stops - starts))
    step = 2.0 * math.pi / len(ok)
    lo = _HEADINGS[0] + (starts[k] + shift) * step
    return (float(lo), float(lo + (stops[k] - 1 - starts[k]) * step))
