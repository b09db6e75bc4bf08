"""CasADi/IPOPT path estimator ``ph-ipopt`` and simultaneous-arrival planner ``ipopt``.

Both solve smooth NLPs built by :mod:`missionopt.paths.casadi_ph` (see its docstring for the
formulation) and verify every answer independently of the NLP: exact maximum curvature of each
quintic, curvature jumps at the joins, and ``world.path_clear(strict=True)`` at 1 m spacing. A
verified answer has status ``optimal``; an answer that IPOPT could not produce or that fails the
checks after a few tightening rounds falls back to the ``ph-pso`` estimate (status
``fallback-pso``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..geometry.ph import PHPath
from ..geometry.world import CircleKeepOut, ConvexKeepOut, NoPathError, World
from .base import (
    CoalitionPlan,
    Estimator,
    LegEstimate,
    LegQuery,
    MemberState,
    register_estimator,
    register_planner,
)
from .casadi_ph import Frame, PathBlock, PathSeed, Structure
from .shape import LegGroup, LegSpec, leg_spec

FloatArray = np.ndarray
KeepOut = CircleKeepOut | ConvexKeepOut

# IPOPT return statuses whose point we accept (then verified by the checks below).
_ACCEPTED = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
# Curvature bound met to this relative tolerance; curvature jumps below JUMP_TOL / R_min.
CURVATURE_RTOL = 1e-6
JUMP_TOL = 1e-3
# Verification spacing (m) of the strict clearance check.
CHECK_SPACING = 1.0
# Inflation (m) of the sampled obstacle constraints before any tightening: the strict check's
# spacing / 2 plus a buffer for what the NLP samples miss between them.
BASE_INFLATION = 1.5


@dataclass
class Check:
    """Outcome of the independent verification of one path."""

    max_curvature: float
    max_jump: float
    clear: bool
    clearance: float
    flyable: bool

    @property
    def ok(self) -> bool:
        return self.flyable and self.clear


def check_path(path: PHPath, world: World, min_turn_radius: float) -> Check:
    """Exact curvature, join jumps and strict 1 m clearance of ``path``."""
    kmax = path.max_curvature()
    jumps = path.curvature_jumps()
    jump = float(np.max(jumps)) if jumps.size else 0.0
    flyable = (kmax <= (1.0 + CURVATURE_RTOL) / min_turn_radius
               and jump <= JUMP_TOL / min_turn_radius)
    clear = world.path_clear(path, spacing=CHECK_SPACING, strict=True)
    clearance = world.path_clearance(path, spacing=CHECK_SPACING) if world.obstacles else math.inf
    return Check(kmax, jump, clear, clearance, flyable)


def leg_cost(path: PHPath, query: LegQuery, ref_length: float,
             length_before: float = 0.0) -> float:
    """Eq. 25 normalised as in :mod:`missionopt.paths.shape` (the same for every estimator):
    w (L_before + L) / (L_before + L_ref) + (1 - w) R_min E_bend."""
    w = query.smooth_weight
    return (w * (length_before + path.length()) / (length_before + ref_length)
            + (1.0 - w) * query.min_turn_radius * path.bending_energy())


def cost_multipliers(query: LegQuery, ref_length: float, scale: float,
                     length_before: float = 0.0) -> tuple[float, float]:
    """Multipliers of the NLP's scaled length L / scale and scaled energy E * scale that give
    :func:`leg_cost` up to its constant L_before term."""
    w = query.smooth_weight
    return (w * scale / (length_before + ref_length),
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


def _relevant_keep_outs(world: World, samples: FloatArray, reach: float) -> list[KeepOut]:
    """Keep-out pieces within ``reach`` of the seed's samples (the others cannot be met by a
    local solve; the final check covers every obstacle anyway)."""
    return [k for k in world.keep_out_constraints() if np.min(k.separation(samples)) < reach]


def _samples_for(seed: PathSeed, spacing: float = 30.0) -> int:
    longest = float(np.max(seed.path().segment_lengths()))
    return int(16 * min(4, max(1, math.ceil(longest / spacing / 16))))


# ----------------------------------------------------------------------------------------------
# Problems (built once per structure)
# ----------------------------------------------------------------------------------------------


def _ipopt_options(max_iter: int, max_wall_time: float, tol: float) -> tuple[dict, dict]:
    return ({"expand": True, "print_time": False, "error_on_fail": False},
            {"print_level": 0, "sb": "yes", "max_iter": max_iter, "max_wall_time": max_wall_time,
             "tol": tol, "constr_viol_tol": 1e-10, "acceptable_tol": 1e-6,
             "acceptable_constr_viol_tol": 1e-9, "mu_strategy": "adaptive"})


@dataclass
class _Problem:
    opti: ca.Opti
    block: PathBlock
    length_target: Any = None  # parameter (scaled length) when the length is fixed


def _solve(opti: ca.Opti) -> tuple[str, int]:
    """Solve without raising; the IPOPT return status and iteration count."""
    try:
        opti.solve_limited()
    except RuntimeError:
        pass
    stats = opti.stats()
    return str(stats.get("return_status", "unknown")), int(stats.get("iter_count", -1))


@dataclass
class _LegResult:
    path: PHPath | None
    status: str
    iterations: int
    rounds: int
    check: Check | None = None
    info: dict[str, Any] = field(default_factory=dict)


class _LegSolver:
    """Solves single-path NLPs, caching one Opti per (structure, fixed length or not)."""

    def __init__(self, max_iter: int, max_wall_time: float, tol: float, max_rounds: int) -> None:
        self.max_iter = max_iter
        self.max_wall_time = max_wall_time
        self.tol = tol
        self.max_rounds = max_rounds
        self._cache: dict[tuple[Structure, bool], _Problem] = {}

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
            opti.solver("ipopt", *_ipopt_options(self.max_iter, self.max_wall_time, self.tol))
            self._cache[key] = prob
        return self._cache[key]

    def solve(self, query: LegQuery, world: World, seed: PathSeed, ref_length: float,
              target_length: float | None = None, length_before: float = 0.0) -> _LegResult:
        """Solve from ``seed``; with ``target_length`` the path length is fixed to it."""
        frame = Frame(np.asarray(query.start, float), ref_length)
        cost = cost_multipliers(query, ref_length, ref_length, length_before)
        samples = _samples_for(seed)
        reach = max(0.3 * seed.path().length(), 4.0 * query.min_turn_radius)
        inflation, kfac = BASE_INFLATION, 1.0
        status, iters, last = "not-solved", 0, None
        for rounds in range(1, self.max_rounds + 1):
            seed_pts = np.vstack([s.point(np.linspace(0, 1, samples)) for s in
                                  seed.path().segments])
            keep = _relevant_keep_outs(world, seed_pts, reach)
            circles = sum(isinstance(k, CircleKeepOut) for k in keep)
            structure = Structure(seed.segments, samples, circles, len(keep) - circles)
            prob = self.problem(structure, target_length is not None)
            prob.block.set_values(
                seed, frame, min_turn_radius=query.min_turn_radius, keep_outs=keep,
                region=world.region, inflation=inflation,
                region_margin=inflation - BASE_INFLATION, cost=cost,
                goal_sector=query.goal_sector, kmax_factor=kfac)
            if prob.length_target is not None:
                prob.opti.set_value(prob.length_target, target_length / ref_length)
            status, it = _solve(prob.opti)
            iters += it
            if status not in _ACCEPTED:
                return _LegResult(last, status, iters, rounds)
            try:
                path = prob.block.extract(frame, prob.opti)
            except ValueError as exc:  # a degenerate join: treat as a failed solve
                return _LegResult(last, f"invalid-path: {exc}", iters, rounds)
            check = check_path(path, world, query.min_turn_radius)
            last = path
            if check.ok:
                return _LegResult(path, "optimal", iters, rounds, check,
                                  {"inflation": inflation, "kmax_factor": kfac})
            # Tighten what failed and warm-start from the current answer.
            bound = 1.0 / query.min_turn_radius
            if check.max_curvature > bound * (1.0 + CURVATURE_RTOL):
                kfac *= (bound / check.max_curvature) * (1.0 - 1e-5)
            if not check.clear:
                inflation += max(1.0, CHECK_SPACING - check.clearance)
            seed = PathSeed.from_path(path)
        return _LegResult(None, "unverified", iters, self.max_rounds, check)


# ----------------------------------------------------------------------------------------------
# Estimator
# ----------------------------------------------------------------------------------------------


class PHIpoptEstimator:
    """Eq. 24-25 as an IPOPT NLP, warm-started from the geometric seed, then (if that fails)
    from the ph-pso answer, whose path is the fallback."""

    name = "ph-ipopt"

    def __init__(self, *, max_iter: int = 300, max_wall_time: float = 5.0, tol: float = 1e-8,
                 max_rounds: int = 4, pso_options: dict[str, Any] | None = None) -> None:
        self._solver = _LegSolver(max_iter, max_wall_time, tol, max_rounds)
        self._pso_options = dict(pso_options or {})
        self._pso: Estimator | None = None

    def _fallback(self) -> Estimator:
        if self._pso is None:
            from . import get_estimator

            self._pso = get_estimator("ph-pso", **self._pso_options)
        return self._pso

    def estimate(self, query: LegQuery, world: World, seed: int | None = None) -> LegEstimate:
        start = time.perf_counter()
        spec = leg_spec(query, world)
        ref = spec.ref_length
        tries: list[dict[str, Any]] = []
        result = self._solver.solve(query, world, geometric_seed(spec, world), ref)
        tries.append({"seed": "geometric", "status": result.status, "iter": result.iterations})
        pso_est: LegEstimate | None = None
        if result.status != "optimal":
            pso_est = self._fallback().estimate_many([query], world, seed=seed)[0]
            if pso_est.path is not None:
                result = self._solver.solve(query, world, PathSeed.from_path(pso_est.path), ref)
                tries.append({"seed": "ph-pso", "status": result.status,
                              "iter": result.iterations})
        info: dict[str, Any] = {"tries": tries, "ref_length": ref,
                                "runtime": time.perf_counter() - start}
        if result.status == "optimal" and result.path is not None and result.check is not None:
            path = result.path
            info.update(max_curvature=result.check.max_curvature,
                        max_jump=result.check.max_jump, clearance=result.check.clearance)
            return LegEstimate(length=path.length(), path=path,
                               arrival_heading=path.end_pose()[2],
                               cost=leg_cost(path, query, ref), feasible=True,
                               status="optimal", info=info)
        assert pso_est is not None
        info["ipopt_status"] = result.status
        return LegEstimate(length=pso_est.length, path=pso_est.path,
                           arrival_heading=pso_est.arrival_heading, cost=pso_est.cost,
                           feasible=pso_est.feasible, status="fallback-pso",
                           info={**pso_est.info, **info})

    def estimate_many(self, queries: Sequence[LegQuery], world: World,
                      seed: int | None = None) -> list[LegEstimate]:
        from .base import spawn_seeds

        seeds = spawn_seeds(seed, len(queries))
        return [self.estimate(q, world, seed=s) for q, s in zip(queries, seeds, strict=True)]


@register_estimator("ph-ipopt")
def make_ph_ipopt(**options: Any) -> PHIpoptEstimator:
    """``ph-ipopt`` options: max_iter, max_wall_time (s per IPOPT call), tol, max_rounds,
    pso_options (for the ph-pso fallback)."""
    return PHIpoptEstimator(**options)
