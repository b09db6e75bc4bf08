"""The ``ph-ipopt`` estimator: flyable PH-curve legs by CasADi/IPOPT NLPs (Eqs. 24-25).

Its leg NLP is shared with the ``ipopt`` coalition planner (:mod:`missionopt.paths.ipopt`).

Both solve smooth NLPs built by :mod:`missionopt.paths.casadi_ph` (see its docstring for the
formulation) and verify every answer independently of the NLP with
:func:`missionopt.paths.verify.verify_path` (exact maximum curvature of each quintic, G2 joins,
strict clearance). A verified answer has status ``optimal``; an answer that IPOPT could not
produce or that fails the checks after a few tightening rounds falls back to the ``ph-pso``
estimate (status ``fallback-pso``).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..geometry.angles import wrap_angle
from ..geometry.ph import PHPath, PHQuintic
from ..geometry.world import CircleKeepOut, ConvexKeepOut, NoPathError, World
from ..limits import SizeLimit, distinct_legs
from ..registry import options_from
from .base import (
    LegEstimate,
    LegQuery,
    register_estimator,
    spawn_seeds,
)
from .casadi_ph import Frame, PathBlock, PathSeed, Structure
from .shape import LegGroup, LegSpec, leg_spec
from .verify import G2_JUMP_TOL, SPACING, PathCheck, verify_path

FloatArray = np.ndarray
KeepOut = CircleKeepOut | ConvexKeepOut

# IPOPT return statuses whose point we accept (then verified by the checks below).
ACCEPTED = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
# Inflation (m) of the sampled obstacle constraints before any tightening: half the verifier's
# spacing plus a buffer for what the NLP samples miss between them.
BASE_INFLATION = 1.5
# NLP samples per segment (see _samples_for).
SAMPLES = 24
LONG_SAMPLES = 40
LONG_SEGMENT = 1500.0
# Curvature samples per segment.
CURVATURE_SAMPLES = 16
# Corner-constraint slots come in multiples of this (unused slots are inactive), again so that
# fewer distinct NLPs are built.
CORNER_SLOTS = 4
# Obstacles within max(REACH_FRACTION * seed length, REACH_RADII * R_min) of the seed, and
# region walls within WALL_REACH * R_min, get NLP constraints.
# (Tighter reaches, 0.05 / 1.5 / 1.0, cut the table's CPU time by ~15 % but lost a leg in
# tests/test_nlp.py: kept as first built.)
REACH_FRACTION = 0.15
REACH_RADII = 3.0
WALL_REACH = 2.0
# Random decision vectors screened (with shape's default seeds) for the warm start.
SCREEN_COUNT = 61


def leg_cost(path: PHPath, query: LegQuery, ref_length: float,
             length_before: float = 0.0) -> float:
    """Eq. 25 normalised as in :mod:`missionopt.paths.shape` (the same for every estimator):
    w (L_before + L) / L_ref + (1 - w) R_min E_bend."""
    w = query.smooth_weight
    return (w * (length_before + path.length()) / ref_length
            + (1.0 - w) * query.min_turn_radius * path.bending_energy())


def cost_multipliers(query: LegQuery, ref_length: float, scale: float) -> tuple[float, float]:
    """Multipliers of the NLP's scaled length L / scale and scaled energy E * scale that give
    :func:`leg_cost` up to its constant L_before term."""
    w = query.smooth_weight
    return (w * scale / ref_length,
            (1.0 - w) * query.min_turn_radius / scale)


# ----------------------------------------------------------------------------------------------
# Seeds
# ----------------------------------------------------------------------------------------------


def geometric_seed(spec: LegSpec, world: World) -> PathSeed:
    """The cheap seed of the shared layout (shape.LegGroup.seeds()[0]): moduli equal to the
    chords, bisector headings, waypoints shifted R_min / 2 off their corners, arrival along
    the last chord (mid-sector with an entry sector)."""
    group = LegGroup([spec], world)
    return PathSeed.from_path(group.decode(group.seeds()[0, 0]))


def screened_seed(spec: LegSpec, world: World, rng: np.random.Generator,
                  count: int = SCREEN_COUNT) -> PathSeed:
    """The best of shape's default seeds and ``count`` random decision vectors by the PSO
    fitness (one batched evaluation): a cheap global look that picks the turning side and
    Hermite branches IPOPT then refines locally."""
    group = LegGroup([spec], world)
    lower, upper = group.bounds()
    candidates = np.concatenate([group.seeds()[0],
                                 rng.uniform(lower[0], upper[0], size=(count, group.dim))])
    fitness = group.evaluate(candidates[None]).fitness[0]
    return PathSeed.from_path(group.decode(candidates[int(np.argmin(fitness))]))


def _relevant_keep_outs(world: World, samples: FloatArray, reach: float) -> list[KeepOut]:
    """Keep-out pieces within ``reach`` of the seed's samples (the others cannot be met by a
    local solve; the final check covers every obstacle anyway)."""
    return [k for k in world.keep_out_constraints() if np.min(k.separation(samples)) < reach]


def _reach(seed: PathSeed, min_turn_radius: float) -> float:
    """Distance from the seed within which obstacles get constraints (the others are checked
    afterwards and added in the next round if the answer comes close)."""
    return max(REACH_FRACTION * seed.path().length(), REACH_RADII * min_turn_radius)


def inflated_region_margin(world: World, query: LegQuery, inflation: float) -> float:
    """Margin from the region walls: grows with the obstacle inflation in tightening rounds,
    but never beyond the ends' own distance from the walls (a start may sit on a wall)."""
    if world.region is None:
        return 0.0
    xmin, ymin, xmax, ymax = world.region
    ends = np.array([query.start, query.goal], float)
    room = np.min(np.concatenate([ends[:, 0] - xmin, xmax - ends[:, 0], ends[:, 1] - ymin,
                                  ymax - ends[:, 1]]))
    return float(max(0.0, min(inflation - BASE_INFLATION, room)))


def _corner_count(keep: list[KeepOut]) -> int:
    corners = sum(len(k.b) for k in keep if isinstance(k, ConvexKeepOut))
    return CORNER_SLOTS * math.ceil(corners / CORNER_SLOTS)


def _relevant_walls(world: World, samples: FloatArray,
                    reach: float) -> list[tuple[float, float, float]]:
    """Region walls (a_x, a_y, b), feasible where a . x >= b, within ``reach`` of the seed."""
    if world.region is None:
        return []
    xmin, ymin, xmax, ymax = world.region
    walls = [(1.0, 0.0, xmin), (0.0, 1.0, ymin), (-1.0, 0.0, -xmax), (0.0, -1.0, -ymax)]
    return [w for w in walls if np.min(samples @ np.array(w[:2]) - w[2]) < reach]


def _samples_for(seed: PathSeed) -> int:
    """Samples per segment: SAMPLES, or LONG_SAMPLES when a segment is longer than
    LONG_SEGMENT. Few distinct values keep the number of distinct NLPs (each built and expanded
    once, ~0.1-0.2 s) small; corners and dips between samples are handled by the corner
    constraints and the verify-and-tighten rounds."""
    longest = float(np.max(seed.path().segment_lengths()))
    return LONG_SAMPLES if longest > LONG_SEGMENT else SAMPLES


Wall = tuple[float, float, float]


def leg_layout(seed: PathSeed, world: World,
            min_turn_radius: float) -> tuple[Structure, list[KeepOut], list[Wall]]:
    """The NLP structure for ``seed`` and the keep-outs and walls that get constraints."""
    samples = _samples_for(seed)
    points = np.vstack([s.point(np.linspace(0, 1, samples)) for s in seed.path().segments])
    keep = _relevant_keep_outs(world, points, _reach(seed, min_turn_radius))
    walls = _relevant_walls(world, points, WALL_REACH * min_turn_radius)
    circles = sum(isinstance(k, CircleKeepOut) for k in keep)
    return (Structure(seed.segments, samples, circles, len(keep) - circles, len(walls),
                      CURVATURE_SAMPLES, _corner_count(keep)), keep, walls)


# ----------------------------------------------------------------------------------------------
# Problems (built once per structure)
# ----------------------------------------------------------------------------------------------


def ipopt_options(max_iter: int, max_wall_time: float, tol: float) -> tuple[dict, dict]:
    return ({"expand": True, "print_time": False, "error_on_fail": False,
             "show_eval_warnings": False},
            {"print_level": 0, "sb": "yes", "max_iter": max_iter, "max_wall_time": max_wall_time,
             "tol": tol, "constr_viol_tol": 1e-10, "acceptable_tol": 1e-6,
             "acceptable_constr_viol_tol": 1e-9,
             # Warm starts are close to the answer: start with a small barrier and keep the
             # initial point (fewer iterations than the adaptive default in our trials).
             "mu_strategy": "monotone", "mu_init": 1e-4, "bound_push": 1e-6,
             "bound_frac": 1e-6,
             # MUMPS with the approximate minimum fill ordering and without its scaling
             # passes, and no extra residual checks per step: together ~40 % less time per
             # iteration on these small, dense-in-x KKT systems (same iterates in our trials).
             "mumps_pivot_order": 2, "mumps_scaling": 0, "mumps_permuting_scaling": 0,
             "fast_step_computation": "yes"})


@dataclass
class _Problem:
    opti: ca.Opti
    block: PathBlock
    length_target: Any = None  # parameter (scaled length) when the length is fixed


def solve_opti(opti: ca.Opti) -> tuple[str, int]:
    """Solve without raising; the IPOPT return status and iteration count."""
    with contextlib.suppress(RuntimeError):
        opti.solve_limited()
    stats = opti.stats()
    return str(stats.get("return_status", "unknown")), int(stats.get("iter_count", -1))


@dataclass
class LegResult:
    path: PHPath | None
    status: str
    iterations: int
    rounds: int
    check: PathCheck | None = None
    info: dict[str, Any] = field(default_factory=dict)


class LegSolver:
    """Solves single-path NLPs, caching one Opti per (structure, fixed length or not)."""

    def __init__(self, max_iter: int, max_wall_time: float, tol: float, max_rounds: int) -> None:
        self.max_iter = max_iter
        self.max_wall_time = max_wall_time
        self.tol = tol
        self.max_rounds = max_rounds
        self._cache: dict[tuple[Structure, bool], _Problem] = {}

    def __getstate__(self) -> dict[str, Any]:
        # The built NLPs cannot be pickled; a copy (e.g. in a worker process) rebuilds them.
        return {**self.__dict__, "_cache": {}}

    def problem(self, structure: Structure, fixed_length: bool) -> _Problem:
        key = (structure, fixed_length)
        if key not in self._cache:
            opti = ca.Opti()
            block = PathBlock(opti, structure)
            prob = _Problem(opti, block)
            if fixed_length:
                prob.length_target = opti.parameter()
                opti.subject_to(block.length == prob.length_target)
            opti.minimize(block.cost)
            opti.solver("ipopt", *ipopt_options(self.max_iter, self.max_wall_time, self.tol))
            self._cache[key] = prob
        return self._cache[key]

    def solve(self, query: LegQuery, world: World, seed: PathSeed, ref_length: float,
              target_length: float | None = None) -> LegResult:
        """Solve from ``seed``; with ``target_length`` the path length is fixed to it."""
        frame = Frame(np.asarray(query.start, float), ref_length)
        cost = cost_multipliers(query, ref_length, ref_length)
        inflation, kfac = BASE_INFLATION, 1.0
        status, iters, last = "not-solved", 0, None
        retries: list[str] = []
        for rounds in range(1, self.max_rounds + 1):
            structure, keep, walls = leg_layout(seed, world, query.min_turn_radius)
            prob = self.problem(structure, target_length is not None)
            prob.block.set_values(
                seed, frame, min_turn_radius=query.min_turn_radius, keep_outs=keep,
                walls=walls, inflation=inflation,
                region_margin=inflated_region_margin(world, query, inflation), cost=cost,
                goal_sector=query.goal_sector, kmax_factor=kfac)
            if prob.length_target is not None:
                prob.opti.set_value(prob.length_target, target_length / ref_length)
            status, it = solve_opti(prob.opti)
            iters += it
            if status not in ACCEPTED:
                return LegResult(last, status, iters, rounds, info={"retries": retries})
            try:
                path = prob.block.extract(frame, prob.opti)
            except ValueError as exc:  # a degenerate join: treat as a failed solve
                return LegResult(last, f"invalid-path: {exc}", iters, rounds)
            check = verify_path(path, world, query.min_turn_radius, strict=True,
                                max_jump=G2_JUMP_TOL)
            last = path
            if check.ok:
                return LegResult(path, "optimal", iters, rounds, check,
                                  {"inflation": inflation, "kmax_factor": kfac,
                                   "retries": retries})
            # Tighten what failed and warm-start from the current answer.
            bound = 1.0 / query.min_turn_radius
            if not check.curvature_ok:
                kfac *= (bound / check.max_curvature) * (1.0 - 1e-5)
                retries.append(f"curvature {check.max_curvature * query.min_turn_radius:.6f}")
            if not check.strict_clear:
                inflation += max(1.0, SPACING - check.min_clearance)
                retries.append(f"clearance {check.min_clearance:.3f}")
            seed = PathSeed.from_path(path)
        return LegResult(None, "unverified", iters, self.max_rounds, check)


# ----------------------------------------------------------------------------------------------
# Estimator
# ----------------------------------------------------------------------------------------------


class PHIpoptEstimator:
    """Eq. 24-25 as an IPOPT NLP, warm-started from the cheap geometric seed; legs where that
    fails are re-solved from their ph-pso answer (one batched PSO call), whose path is the
    fallback when IPOPT fails again."""

    name = "ph-ipopt"

    def __init__(self, *, max_iter: int = 300, max_wall_time: float = 5.0, tol: float = 1e-8,
                 max_rounds: int = 4, pso_options: dict[str, Any] | None = None) -> None:
        self._solver = LegSolver(max_iter, max_wall_time, tol, max_rounds)
        self._pso_options = dict(pso_options or {})
        self._pso: Any = None

    def _fallback(self) -> Any:
        if self._pso is None:
            from . import get_estimator

            self._pso = get_estimator("ph-pso", **self._pso_options)
        return self._pso

    def estimate_many(self, queries: Sequence[LegQuery], world: World,
                      seed: int | None = None) -> list[LegEstimate]:
        return self.estimate_seeded(queries, world, spawn_seeds(seed, len(queries)))

    def estimate_seeded(self, queries: Sequence[LegQuery], world: World,
                        seeds: Sequence[int]) -> list[LegEstimate]:
        """Like ``estimate_many`` with one explicit seed per query (the screening stream and
        the ph-pso fallback's stream)."""
        out: list[LegEstimate | None] = [None] * len(queries)
        pending: list[tuple[int, LegSpec, dict[str, Any]]] = []
        for k, query in enumerate(queries):
            start = time.perf_counter()
            try:
                spec = leg_spec(query, world)
            except NoPathError as error:
                out[k] = LegEstimate(length=math.inf, feasible=False, status="no-path",
                                     info={"message": str(error)})
                continue
            result = _straight_leg(query, spec, world)
            how = "straight"
            if result is None:
                rng = np.random.default_rng(seeds[k])
                result = self._solver.solve(query, world, screened_seed(spec, world, rng),
                                            spec.ref_length)
                how = "screened"
            info = {"ref_length": spec.ref_length, "runtime": time.perf_counter() - start,
                    "tries": [{"seed": how, "status": result.status,
                               "iter": result.iterations, "rounds": result.rounds}]}
            if result.status == "optimal":
                out[k] = _estimate(result, query, spec.ref_length, info)
            else:
                pending.append((k, spec, info))
        if pending:
            start = time.perf_counter()
            pso = self._fallback().estimate_seeded([queries[k] for k, _, _ in pending], world,
                                                   [seeds[k] for k, _, _ in pending])
            share = (time.perf_counter() - start) / len(pending)
            for (k, spec, info), pso_est in zip(pending, pso, strict=True):
                start = time.perf_counter()
                query = queries[k]
                result = LegResult(None, "no-pso-path", 0, 0)
                if pso_est.path is not None:
                    result = self._solver.solve(query, world, PathSeed.from_path(pso_est.path),
                                                spec.ref_length)
                info["tries"].append({"seed": "ph-pso", "status": result.status,
                                      "iter": result.iterations, "rounds": result.rounds})
                info["runtime"] += share + time.perf_counter() - start
                if result.status == "optimal":
                    out[k] = _estimate(result, query, spec.ref_length, info)
                else:
                    info["ipopt_status"] = result.status
                    out[k] = LegEstimate(length=pso_est.length, path=pso_est.path,
                                         arrival_heading=pso_est.arrival_heading,
                                         cost=pso_est.cost, feasible=pso_est.feasible,
                                         status="fallback-pso", info={**pso_est.info, **info})
        return [e for e in out if e is not None]


def _straight_leg(query: LegQuery, spec: LegSpec, world: World) -> LegResult | None:
    """The straight segment when the corridor is clear and the start heading points at the
    goal (free arrival or the chord inside the sector): L = L_vis and E = 0, the least cost
    Eq. 25 admits, so no NLP is needed. None otherwise."""
    chord = np.subtract(query.goal, query.start)
    # A goal at the start has no bearing: like ph-pso, the NLP then flies the shortest loop.
    if len(spec.waypoints) or not np.any(chord):
        return None
    bearing = math.atan2(chord[1], chord[0])
    if abs(float(wrap_angle(query.start_heading - bearing))) > 1e-12:
        return None
    if query.goal_sector is not None:
        lo, hi = query.goal_sector
        if not lo - 1e-12 <= lo + float(np.mod(bearing - lo, 2.0 * np.pi)) <= hi + 1e-12:
            return None
    length = float(np.hypot(*chord))
    w = math.sqrt(length) * np.exp(0.5j * bearing)
    path = PHPath((PHQuintic(w, w, w, complex(*query.start)),))
    check = verify_path(path, world, query.min_turn_radius, strict=True, max_jump=G2_JUMP_TOL)
    return LegResult(path, "optimal", 0, 0, check) if check.ok else None


def _estimate(result: LegResult, query: LegQuery, ref: float,
              info: dict[str, Any]) -> LegEstimate:
    assert result.path is not None and result.check is not None
    path = result.path
    info.update(max_curvature=result.check.max_curvature, max_jump=result.check.max_curvature_jump,
                clearance=result.check.min_clearance)
    return LegEstimate(length=path.length(), path=path, arrival_heading=path.end_pose()[2],
                       cost=leg_cost(path, query, ref), feasible=True, status="optimal",
                       info=info)


@register_estimator("ph-ipopt", doc="flyable PH-curve legs by IPOPT (Eqs. 24-25), ph-pso as its "
                    "fallback", options=options_from(PHIpoptEstimator, "estimator", {
    "max_iter": "IPOPT iterations per solve at most",
    "max_wall_time": "seconds per IPOPT call at most",
    "tol": "IPOPT's convergence tolerance",
    "max_rounds": "solves per leg at most (each retry with the obstacles grown further)",
    "pso_options": "options of the ph-pso fallback"}), limits=(
    SizeLimit("distinct PH legs (N*M + R*M*(M-1))", distinct_legs, 2_000,
              "use --estimator ph-pso or straight"),))
def make_ph_ipopt(**options: Any) -> PHIpoptEstimator:
    return PHIpoptEstimator(**options)
