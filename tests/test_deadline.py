"""``--time-limit`` is a hard budget: the solve's budget stops every stage (PSO iterations,
legs on demand, coalition planning), and a solve cut short says so (status ``time_limit``, a
warning line, exit 0 with a plan on estimated legs), never "infeasible"."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from missionopt.budget import UNLIMITED, Budget
from missionopt.paths import CoalitionPlan, get_planner, register_planner
from missionopt.paths.pso import PSOOptions, minimize
from missionopt.pipeline import SolveOptions, plan
from missionopt.scenario import load_scenario

SRC = Path(__file__).resolve().parents[1] / "src"
MODELS = Path(__file__).resolve().parents[1] / "models"
# Seconds a cut-short solve may run past its limit in these tests: generous, because the
# machine running them may be loaded; before the deadline these scenarios ran 30 s to 10 min.
OVERRUN = 6.0


def _heavy(path: Path, obstacles: str) -> Path:
    """4 UAVs and 6 targets in a 3.2 km square around ``obstacles`` (TOML tables)."""
    lines = ['name = "heavy"', "[params]", "safety_margin = 10.0", "[region]",
             "bounds = [0.0, 0.0, 3200.0, 3200.0]"]
    for k, (x, y, h) in enumerate([(100, 100, 0.5), (3100, 100, 2.0), (100, 3100, -0.5),
                                   (3100, 3100, -2.5)]):
        lines += ["[[uavs]]", f'id = "U{k + 1}"', f"position = [{x}.0, {y}.0]",
                  f"heading = {h}", "resources = [3, 3]", "speed = 50.0",
                  "min_turn_radius = 50.0", "max_range = 1e9"]
    for k, (x, y) in enumerate(TARGETS):
        lines += ["[[targets]]", f'id = "T{k + 1}"', f"position = [{x}.0, {y}.0]",
                  "requirement = [2, 2]", "value = 50.0"]
    path.write_text("\n".join(lines) + "\n" + obstacles)
    return path


TARGETS = [(800, 1600), (1600, 800), (2400, 1600), (1600, 2400), (1000, 1000), (2200, 2200)]


def _circles(count: int) -> str:
    rng = np.random.default_rng(5)
    keep_clear = np.array([*TARGETS, (100, 100), (3100, 100), (100, 3100), (3100, 3100)])
    out: list[str] = []
    while len(out) < count:
        x, y = rng.uniform(200, 3000, 2)
        if np.min(np.hypot(*(keep_clear - (x, y)).T)) >= 120:
            out.append(f'[[obstacles]]\nid = "O{len(out) + 1}"\n'
                       f"circle = {{ center = [{x:.1f}, {y:.1f}], radius = 30.0 }}\n")
    return "".join(out)


def _polygon(vertices: int) -> str:
    """One star-ish polygon of ``vertices`` corners (non-convex) round the middle."""
    a = 2 * np.pi * np.arange(vertices) / vertices
    r = 300 * (1 + 0.15 * np.sin(7 * a))
    corners = ", ".join(f"[{1600 + x:.3f}, {1600 + y:.3f}]"
                        for x, y in zip(r * np.cos(a), r * np.sin(a), strict=True))
    return f'[[obstacles]]\nid = "P"\npolygon = [{corners}]\n'


def _solve(scenario: Path, limit: float, out: Path, *flags: str
           ) -> tuple[subprocess.CompletedProcess, dict]:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    done = subprocess.run([sys.executable, "-m", "missionopt", "solve", str(scenario),
                           "--time-limit", str(limit), "--json", str(out), *flags],
                          capture_output=True, text=True, env=env, timeout=120)
    return done, json.loads(out.read_text())


@pytest.mark.parametrize("obstacles", [_circles(60), _polygon(2000)],
                         ids=["60-circles", "polygon-2000"])
def test_obstacle_heavy_solves_end_at_their_time_limit(tmp_path, obstacles):
    scenario = _heavy(tmp_path / "heavy.toml", obstacles)
    done, doc = _solve(scenario, 1.0, tmp_path / "out.json")
    assert done.returncode == 0, done.stderr
    assert doc["timings"]["total"] <= 1.0 + OVERRUN
    assert doc["status"] == "time_limit" and doc["feasible"] is True
    assert any(w.startswith("time limit:") for w in doc["warnings"])
    assert "status: time_limit" in done.stdout and done.stderr == ""


# Limits at which the old code overran most: the MILP's build (6 s with the imports) then
# ended inside the budget and its uninterruptible hand-over to HiGHS (8 s) ran past it.
@pytest.mark.parametrize(("allocator", "limit"), [("milp", 8.0), ("milp-cg", 6.0)])
def test_the_exact_allocators_end_at_their_time_limit(tmp_path, allocator, limit):
    """10 UAVs, 40 targets: before the MILP's build and its loading into HiGHS checked the
    deadline, milp ran to 14 s under --time-limit 8 and milp-cg to 13 s under 6."""
    from missionopt.bench.generate import generate_scenario
    from missionopt.scenario import save_scenario

    scenario = tmp_path / "exact.toml"
    save_scenario(generate_scenario(np.random.default_rng(0), uavs=10, targets=40,
                                    obstacles=0, coalitions=True), scenario)
    done, doc = _solve(scenario, limit, tmp_path / "out.json", "--allocator", allocator,
                       "--estimator", "straight", "--planner", "none")
    assert done.returncode == 0, done.stderr
    assert doc["timings"]["total"] <= limit + 3.0  # 0.1-0.7 s over, load 2-3 on 2 cores
    assert doc["status"] == "time_limit" and doc["feasible"] is True
    assert done.stderr == ""


class _LateFailure:
    """A planner that finds nothing, and only once its budget has expired."""

    name = "late-failure"

    def plan(self, target, goal, members, world, *, goal_sector=None, smooth_weight=0.8,
             seed=None, budget=UNLIMITED) -> CoalitionPlan:
        give_up = time.monotonic() + 10.0  # without a budget (before it existed) too
        while not budget.expired() and time.monotonic() < give_up:
            time.sleep(0.01)
        return CoalitionPlan(target, {}, {}, {}, {}, math.inf, False, False, "no-path",
                             "gave up")


def test_a_planner_cut_short_by_the_deadline_leaves_the_coalition_unplanned_not_failed():
    register_planner("late-failure", backup="cpso")(_LateFailure)
    scenario = load_scenario(MODELS / "paper_5_1.toml")
    # Imports done first, so that the 2 s pass while the planner runs, not before it starts.
    plan(scenario, SolveOptions(estimator="straight", planner="none"))
    get_planner("cpso")
    mission = plan(scenario,
                   SolveOptions(estimator="straight", planner="late-failure", time_limit=2.0))
    assert mission.feasible and not mission.failed
    assert mission.status == "time_limit" and mission.out_of_time == "plan"
    assert mission.unplanned
    assert not any("late-failure found no flyable path" in w for w in mission.warnings)


def test_pso_stops_at_an_expired_budget_with_its_first_evaluation():
    lower, upper = np.zeros((2, 3)), np.ones((2, 3))
    result = minimize(lambda x, idx: (x**2).sum(axis=-1), lower, upper,
                      np.random.default_rng(0),
                      PSOOptions(iterations=10_000, budget=Budget(time.monotonic())))
    assert result.status == ["time-limit", "time-limit"]
    assert result.iterations.tolist() == [0, 0] and np.isfinite(result.best_f).all()
