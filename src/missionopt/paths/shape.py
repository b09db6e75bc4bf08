"""One flyable leg as a vector of decision variables, evaluated for a whole swarm at once.

A leg goes from a pose (``start``, ``start_heading``) to ``goal`` through *nodes*:

    start, [excursion E], waypoint_1 .. waypoint_K, goal

The waypoints are the interior vertices of the visibility-graph shortest path around the
inflated obstacles (none when the corridor is clear), after merging runs of vertices that hug a
circle into the apex of their tangent lines. Consecutive nodes are joined by one PH quintic
(Hermite interpolation), so the path has exact length and tangent continuity by construction.
The optional excursion node E sits off the first chord and is what lengthens a path (a detour,
or a loop when it is far out): coalition planners add it to members that must arrive later.

Decision vector ``x`` (length ``LegGroup.dim``), with S = K + E + 1 segments and I = K + E
interior nodes, in this order:

==========================  =====  ==========================================================
block                       size   meaning and bounds
==========================  =====  ==========================================================
``ratios``                  2 S    h0, h1 of each segment divided by its chord, in RATIO_BOUNDS
``headings``                I      heading at each interior node minus the bisector of the two
                                   chords meeting there, in [-HEADING_SPAN, HEADING_SPAN]
``offsets``                 K      shift of each waypoint along its outward bisector, in
                                   [0, WAYPOINT_OFFSET * R_min] (waypoints lie on obstacle
                                   corners; the shift gives the curve room)
``arrival``                 1      free arrival: heading minus the last chord's direction, in
                                   [-ARRIVAL_SPAN, ARRIVAL_SPAN]; with an entry sector [lo, hi]:
                                   a fraction u in [0, 1], heading lo + u (hi - lo)
``excursion``               2 E    (u, d): E = start + u (n1 - start) + d n, where n1 is the
                                   first node after E and n the left normal of that chord;
                                   u in [0, 1], d in [-reach, reach] metres
==========================  =====  ==========================================================

Cost (Eq. 25, dimensionless and the same for every estimator and planner)::

    J = w (L_before + L) / (L_before + L_ref) + (1 - w) R_min E_bend

where L_ref is the visibility-graph length of the leg (a lower bound, so the first term is
~1), E_bend the bending energy (integral of kappa^2 ds) and R_min E_bend the total turning in
radians of a path that turns at the minimum radius (more for tighter, less for wider turns).
L_before is the length flown before the leg (Eq. 29; 0 for an estimate).

Constraints, as dimensionless violations (0 when met):

* curvature: max |kappa| / kappa_max - 1 over the samples (``evaluate``) or exactly (roots of
  the curvature derivative, ``evaluate(..., exact=True)``);
* clearance: every segment is sampled at SAMPLES_PER_SEGMENT + 1 parameter values; for two
  neighbouring samples with clearances c_j, c_{j+1} (signed distance to the inflated obstacles,
  from ``World.keep_out_constraints()``: exact for circles, a lower bound for polygons) and arc
  length delta_j between them (exact, closed form), clearance is 1-Lipschitz in arc length, so
  c_j + c_{j+1} >= delta_j guarantees clearance >= 0 on the whole arc between them. The
  violation is the summed deficit over L_ref; the region walls by the same rule;
* curvature continuity at the joins (the paper's paths are G2): the PSO cannot hit equality
  constraints, so the squared jumps |kappa_end - kappa_start| / kappa_max are a penalty term of
  weight JOIN_WEIGHT added to J, and the largest jump is reported.

Fitness (Eq. 26, penalty factor 100): ``J + join`` when feasible, else
``PENALTY * (J + join + violation)`` - the violation is added so that infeasible particles are
ranked by how far they are from feasibility.

Among the four Hermite solutions of a segment the one of least bending energy is used (a 16-node
Gauss-Legendre estimate, so that a 50-particle swarm of many legs is cheap); ``decode`` makes the
same choice, so a decoded path is exactly the evaluated one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..geometry import PHPath, PHQuintic, World
from ..geometry.ph import KeepOuts, compiled_kernels, least_energy_hermite, sample_segments
from .base import LegQuery

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

RATIO_BOUNDS = (0.2, 3.0)
HEADING_SPAN = 1.2
ARRIVAL_SPAN = math.pi / 2
WAYPOINT_OFFSET = 2.0
PENALTY = 100.0
JOIN_WEIGHT = 1.0
SAMPLES_PER_SEGMENT = 32
# Smallest chord used to scale moduli (an excursion node may sit on the start point).
_MIN_CHORD = 1e-3



@dataclass(frozen=True)
class LegSpec:
    """The fixed data of one leg: end poses, the visibility-graph waypoints and the scales."""

    start: tuple[float, float]
    start_heading: float
    goal: tuple[float, float]
    min_turn_radius: float
    waypoints: FloatArray
    ref_length: float
    goal_sector: tuple[float, float] | None = None
    smooth_weight: float = 0.8
    excursion_reach: float = 0.0
    length_before: float = 0.0

    @property
    def layout(self) -> tuple[int, bool, bool]:
        """(number of waypoints, has an excursion node, has an entry sector)."""
        return len(self.waypoints), self.excursion_reach > 0.0, self.goal_sector is not None


def leg_spec(query: LegQuery, world: World, excursion_reach: float = 0.0,
             length_before: float = 0.0) -> LegSpec:
    """Waypoints for a query from the visibility graph (raises NoPathError if unreachable)."""
    if not query.min_turn_radius > 0:
        raise ValueError(f"min_turn_radius must be > 0, got {query.min_turn_radius}")
    length, polyline = world.shortest_path(query.start, query.goal)
    polyline = merge_waypoints(polyline, world)
    return LegSpec(
        start=(float(query.start[0]), float(query.start[1])),
        start_heading=float(query.start_heading),
        goal=(float(query.goal[0]), float(query.goal[1])),
        min_turn_radius=float(query.min_turn_radius),
        waypoints=polyline[1:-1].copy(),
        ref_length=max(float(length), float(query.min_turn_radius)),
        goal_sector=query.goal_sector,
        smooth_weight=float(query.smooth_weight),
        excursion_reach=float(excursion_reach),
        length_before=float(length_before),
    )


def merge_waypoints(polyline: FloatArray, world: World) -> FloatArray:
    """Replace neighbouring waypoints q_i, q_{i+1} by the apex of lines (q_{i-1}, q_i) and
    (q_{i+2}, q_{i+1}) while the two new segments stay clear: a path around a circle visits
    many corners of its circumscribed polygon, and one node per obstacle is enough."""
    pts = [np.asarray(p, dtype=float) for p in polyline]
    merged = True
    while merged and len(pts) > 3:
        merged = False
        for i in range(1, len(pts) - 2):
            a, q1, q2, b = pts[i - 1], pts[i], pts[i + 1], pts[i + 2]
            d1, d2 = q1 - a, q2 - b
            det = d1[0] * (-d2[1]) - d1[1] * (-d2[0])
            if abs(det) < 1e-12 * (np.dot(d1, d1) + np.dot(d2, d2)):
                continue
            rhs = b - a
            s = (rhs[0] * (-d2[1]) - rhs[1] * (-d2[0])) / det
            r = (d1[0] * rhs[1] - d1[1] * rhs[0]) / det
            if s < 1.0 or r < 1.0:  # the apex must lie beyond both waypoints
                continue
            apex = a + s * d1
            if world.segment_clear(a, apex) and world.segment_clear(apex, b):
                pts[i : i + 2] = [apex]
                merged = True
                break
    return np.array(pts)


@dataclass
class Evaluation:
    """Per-particle results, each of shape (P, S_particles)."""

    length: FloatArray
    energy: FloatArray
    cost: FloatArray
    curvature: FloatArray  # max |kappa| (sampled, or exact)
    curvature_violation: FloatArray
    clearance_violation: FloatArray
    region_violation: FloatArray
    join_jump: FloatArray  # largest |kappa jump| / kappa_max at a join
    join_penalty: FloatArray
    violation: FloatArray
    feasible: NDArray[np.bool_]
    fitness: FloatArray
    arrival_heading: FloatArray
    extra: dict[str, Any] = field(default_factory=dict)


class LegGroup:
    """P legs sharing one layout, evaluated as arrays (P, S_particles, dim)."""

    def __init__(self, specs: Sequence[LegSpec], world: World,
                 samples_per_segment: int = SAMPLES_PER_SEGMENT) -> None:
        if not specs:
            raise ValueError("LegGroup needs at least one LegSpec")
        layouts = {s.layout for s in specs}
        if len(layouts) != 1:
            raise ValueError(f"LegGroup specs must share one layout, got {sorted(layouts)}")
        self.specs = tuple(specs)
        self.world = world
        self.n_waypoints, has_excursion, self.has_sector = layouts.pop()
        self.n_excursion = int(has_excursion)
        self.n_segments = self.n_waypoints + self.n_excursion + 1
        self.n_interior = self.n_waypoints + self.n_excursion
        self.samples = int(samples_per_segment)
        s, i, k, e = self.n_segments, self.n_interior, self.n_waypoints, self.n_excursion
        self.ratio_slice = slice(0, 2 * s)
        self.heading_slice = slice(2 * s, 2 * s + i)
        self.offset_slice = slice(2 * s + i, 2 * s + i + k)
        self.arrival_index = 2 * s + i + k
        self.excursion_slice = slice(self.arrival_index + 1, self.arrival_index + 1 + 2 * e)
        self.dim = self.arrival_index + 1 + 2 * e

        self.start = np.array([complex(*sp.start) for sp in specs])
        self.theta0 = np.array([sp.start_heading for sp in specs])
        self.goal = np.array([complex(*sp.goal) for sp in specs])
        self.r_min = np.array([sp.min_turn_radius for sp in specs])
        self.kmax = 1.0 / self.r_min
        self.ref_length = np.array([sp.ref_length for sp in specs])
        self.length_before = np.array([sp.length_before for sp in specs])
        self.weight = np.array([sp.smooth_weight for sp in specs])
        self.reach = np.array([sp.excursion_reach for sp in specs])
        self.sector = np.array([sp.goal_sector if sp.goal_sector else (0.0, 0.0) for sp in specs])
        wp = np.array([sp.waypoints for sp in specs], dtype=float).reshape(len(specs), k, 2)
        self.waypoints = wp[..., 0] + 1j * wp[..., 1]
        self.outward = self._outward_bisectors()
        self._keep_outs = KeepOuts.from_world(world)
        self._layout = np.array([k, e, int(self.has_sector)], dtype=np.int64)
        self._samples_t = np.linspace(0.0, 1.0, self.samples + 1)
        self._region = np.array(world.region if world.region is not None else (), dtype=float)

    def __len__(self) -> int:
        return len(self.specs)

    # ------------------------------------------------------------------ layout

    def _outward_bisectors(self) -> ComplexArray:
        """Unit vectors pointing away from the inside of the turn at each waypoint (P, K)."""
        base = np.concatenate([self.start[:, None], self.waypoints, self.goal[:, None]], axis=1)
        u_in = _unit(base[:, 1:-1] - base[:, :-2])
        u_out = _unit(base[:, 2:] - base[:, 1:-1])
        turn = u_out - u_in
        return np.where(np.abs(turn) > 1e-9, -_unit(turn), 1j * u_in)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds, each (P, dim)."""
        p = len(self)
        lo, hi = np.zeros((p, self.dim)), np.zeros((p, self.dim))
        lo[:, self.ratio_slice], hi[:, self.ratio_slice] = RATIO_BOUNDS
        lo[:, self.heading_slice], hi[:, self.heading_slice] = -HEADING_SPAN, HEADING_SPAN
        hi[:, self.offset_slice] = WAYPOINT_OFFSET * self.r_min[:, None]
        if self.has_sector:
            lo[:, self.arrival_index], hi[:, self.arrival_index] = 0.0, 1.0
        else:
            lo[:, self.arrival_index], hi[:, self.arrival_index] = -ARRIVAL_SPAN, ARRIVAL_SPAN
        if self.n_excursion:
            start = self.excursion_slice.start
            lo[:, start], hi[:, start] = 0.0, 1.0
            lo[:, start + 1], hi[:, start + 1] = -self.reach, self.reach
        return lo, hi

    def seeds(self) -> FloatArray:
        """A few sensible decision vectors per leg (P, n_seeds, dim): moduli equal to the
        chord (the straight-line value) and scaled, zero heading offsets, arrival along the
        last chord (or mid-sector), waypoints shifted by R_min / 2, excursions left and right."""
        rows = []
        for ratio in (1.0, 0.7, 1.5):
            for side in ((0.5, -0.5) if self.n_excursion else (0.0,)):
                x = np.zeros((len(self), self.dim))
                x[:, self.ratio_slice] = ratio
                x[:, self.offset_slice] = 0.5 * self.r_min[:, None]
                x[:, self.arrival_index] = 0.5 if self.has_sector else 0.0
                if self.n_excursion:
                    x[:, self.excursion_slice.start] = 0.5
                    x[:, self.excursion_slice.start + 1] = side * self.reach
                rows.append(x)
        return np.stack(rows, axis=1)

    # ------------------------------------------------------------------ decoding

    def nodes(self, x: FloatArray, index: NDArray[np.intp]) -> ComplexArray:
        """Node positions (P', S_, n_nodes) as complex numbers."""
        start = self.start[index][:, None]
        goal = self.goal[index][:, None]
        wp = (self.waypoints[index][:, None, :]
              + x[..., self.offset_slice] * self.outward[index][:, None, :])
        parts = [np.broadcast_to(start, x.shape[:2])[..., None]]
        if self.n_excursion:
            first = wp[..., 0] if self.n_waypoints else np.broadcast_to(goal, x.shape[:2])
            u = x[..., self.excursion_slice.start]
            d = x[..., self.excursion_slice.start + 1]
            chord = first - start
            normal = 1j * _unit(chord)
            parts.append((start + u * chord + d * normal)[..., None])
        parts.append(wp)
        parts.append(np.broadcast_to(goal, x.shape[:2])[..., None])
        return np.concatenate(parts, axis=-1)

    def hermite_data(self, x: FloatArray, index: NDArray[np.intp] | None = None
                     ) -> dict[str, FloatArray | ComplexArray]:
        """Hermite data of every segment, each (P', S_, n_segments): complex ``p0``, ``p1``,
        and real ``theta0``, ``h0``, ``theta1``, ``h1`` (the mapping an NLP can mirror)."""
        index = np.arange(len(self)) if index is None else index
        nodes = self.nodes(x, index)
        chords = np.diff(nodes, axis=-1)
        chord_len = np.maximum(np.abs(chords), _MIN_CHORD * self.r_min[index][:, None, None])
        direction = _unit(chords)
        headings = np.empty(nodes.shape)
        headings[..., 0] = self.theta0[index][:, None]
        if self.n_interior:
            u_in, u_out = direction[..., :-1], direction[..., 1:]
            s = u_in + u_out
            bisector = np.angle(np.where(np.abs(s) > 1e-9, s, 1j * u_in))
            headings[..., 1:-1] = bisector + x[..., self.heading_slice]
        a = x[..., self.arrival_index]
        if self.has_sector:
            lo, hi = self.sector[index, 0][:, None], self.sector[index, 1][:, None]
            headings[..., -1] = lo + a * (hi - lo)
        else:
            headings[..., -1] = np.angle(direction[..., -1]) + a
        ratios = x[..., self.ratio_slice]
        return {"p0": nodes[..., :-1], "p1": nodes[..., 1:],
                "theta0": headings[..., :-1], "theta1": headings[..., 1:],
                "h0": ratios[..., 0::2] * chord_len, "h1": ratios[..., 1::2] * chord_len}

    def _curves(self, x: FloatArray, index: NDArray[np.intp]) -> tuple[ComplexArray,
                                                                       ComplexArray, FloatArray]:
        """Least-energy Hermite w (P', S_, n_seg, 3), start points and cheap energies."""
        kernels = compiled_kernels()
        if kernels is not None:
            rows = np.ascontiguousarray(x, dtype=float).reshape(-1, self.dim)
            w, z0, energy = kernels.leg_curves(rows, np.repeat(index, x.shape[1]),
                                               *self._leg_arrays())
            shape = (*x.shape[:2], self.n_segments)
            return w.reshape(*shape, 3), z0.reshape(shape), energy.reshape(shape)
        data = self.hermite_data(x, index)
        shape = data["p0"].shape
        flat = {k: np.asarray(v).reshape(-1) for k, v in data.items()}
        w, energy = least_energy_hermite(flat["p0"], flat["p1"], flat["theta0"], flat["h0"],
                                         flat["theta1"], flat["h1"])
        return w.reshape(*shape, 3), flat["p0"].reshape(shape), energy.reshape(shape)

    def _leg_arrays(self) -> tuple[Any, ...]:
        """The fixed per-leg arrays of the compiled kernels, in their argument order."""
        return (self._layout, self.start, self.theta0, self.goal,
                np.ascontiguousarray(self.waypoints), np.ascontiguousarray(self.outward),
                self.r_min, np.ascontiguousarray(self.sector))

    def decode(self, x: FloatArray, p: int = 0) -> PHPath:
        """The PHPath of one decision vector ``x`` (dim,) for leg ``p``."""
        w, z0, _ = self._curves(np.asarray(x, dtype=float)[None, None, :], np.array([p]))
        return PHPath(tuple(PHQuintic(*(complex(c) for c in w[0, 0, s]), complex(z0[0, 0, s]))
                            for s in range(self.n_segments)))

    # ------------------------------------------------------------------ evaluation

    def evaluate(self, x: FloatArray, index: NDArray[np.intp] | None = None,
                 exact: bool = False) -> Evaluation:
        """Evaluate particles ``x`` (P', S_, dim) of legs ``index`` (default: all legs)."""
        x = np.asarray(x, dtype=float)
        index = np.arange(len(self)) if index is None else np.asarray(index)
        kernels = compiled_kernels()
        if kernels is not None:
            return self._evaluate_compiled(kernels, x, index, exact)
        w, z0, energy_seg = self._curves(x, index)
        shape = w.shape[:2]
        seg = sample_segments(w.reshape(-1, 3), z0.reshape(-1), self.samples, self._keep_outs,
                              self.world.region, exact)
        n_seg = self.n_segments

        def per_leg(v: FloatArray, reduce: Any) -> FloatArray:
            return reduce(v.reshape(*shape, n_seg), axis=2)

        length = per_leg(seg.length, np.sum)
        energy = energy_seg.sum(axis=2)
        kmax_curve = per_leg(seg.max_curvature, np.max)
        kref = self.kmax[index][:, None]
        rref = self.r_min[index][:, None]
        ref = self.ref_length[index][:, None]
        before = self.length_before[index][:, None]
        weight = self.weight[index][:, None]
        # Eq. 29's L_before is a constant per member: it shifts J_length but must not dilute
        # the leg's own length against its smoothness, so the scale is the leg's reference.
        cost = weight * (before + length) / ref + (1.0 - weight) * rref * energy
        curvature_violation = np.maximum(kmax_curve / kref - 1.0, 0.0)
        clearance_violation = per_leg(seg.clearance_deficit, np.sum) / ref
        region_violation = per_leg(seg.region_deficit, np.sum) / ref
        if n_seg > 1:
            ends = seg.end_curvatures.reshape(*shape, n_seg, 2)
            jumps = np.abs(ends[..., 1:, 0] - ends[..., :-1, 1]) / kref[..., None]
            jumps = np.where(np.isfinite(jumps), jumps, 1e6)
            join_jump = jumps.max(axis=2)
            join_penalty = JOIN_WEIGHT * np.sum(jumps**2, axis=2)
        else:
            join_jump = np.zeros(shape)
            join_penalty = np.zeros(shape)
        violation = curvature_violation + clearance_violation + region_violation
        violation = np.where(np.isfinite(violation), violation, 1e12)
        feasible = violation <= 0.0
        base = np.where(np.isfinite(cost), cost, 1e12) + join_penalty
        fitness = np.where(feasible, base, PENALTY * (base + violation))
        arrival = np.angle(w[:, :, -1, 2] ** 2)
        return Evaluation(length, energy, cost, kmax_curve, curvature_violation,
                          clearance_violation, region_violation, join_jump, join_penalty,
                          violation, feasible, fitness, arrival)

    def _evaluate_compiled(self, kernels: Any, x: FloatArray, index: NDArray[np.intp],
                           exact: bool) -> Evaluation:
        """``evaluate`` in one fused compiled call (geometry._kernels.leg_fitness)."""
        keep = self._keep_outs
        rows = np.ascontiguousarray(x).reshape(-1, self.dim)
        out = kernels.leg_fitness(
            rows, np.repeat(index, x.shape[1]), *self._leg_arrays(), self.ref_length,
            self.length_before, self.weight, PENALTY, JOIN_WEIGHT, self._samples_t, exact,
            keep.boxes, keep.kinds, keep.circles, keep.planes, keep.plane_start, self._region,
        ).reshape(*x.shape[:2], -1)
        columns = [out[..., k] for k in range(out.shape[-1])]
        columns[10] = columns[10] > 0.0
        return Evaluation(*columns)


def _unit(z: ComplexArray) -> ComplexArray:
    mag = np.abs(z)
    return np.where(mag > 0.0, z / np.where(mag > 0.0, mag, 1.0), 1.0 + 0j)
