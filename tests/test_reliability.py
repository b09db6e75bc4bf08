"""Solver failures reported with status and fallback, size limits, determinism, atomic files."""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from instances import DirectPlanner, random_problem

from missionopt import limits
from missionopt.allocation import AllocationProblem, allocate, evaluate
from missionopt.cli import EXIT_INTERNAL, main
from missionopt.pipeline import SolveOptions, plan
from missionopt.registry import REGISTRIES
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import (
    UAV,
    Params,
    Scenario,
    Target,
    load_scenario,
    save_scenario,
    write_atomic,
)

MODELS = Path(__file__).resolve().parents[1] / "models"
FLAGS = ["--estimator", "straight", "--planner", "none"]


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario(MODELS / "paper_5_1.toml")


def _random_scenario(seed: int, n_uavs: int, n_targets: int) -> Scenario:
    """A coalition-forcing scenario in a 3 km square without obstacles."""
    rng = np.random.default_rng(seed)
    uavs = tuple(UAV(f"U{i}", tuple(rng.uniform(0, 3000, 2).tolist()), float(rng.uniform(-3, 3)),
                     tuple(int(a) for a in rng.integers(1, 3, 2))) for i in range(n_uavs))
    targets = tuple(Target(f"T{j}", tuple(rng.uniform(0, 3000, 2).tolist()),
                           (int(rng.integers(2, 4)), int(rng.integers(0, 2))),
                           float(rng.uniform(50, 100))) for j in range(n_targets))
    return Scenario("random", Params(), (0.0, 0.0, 3000.0, 3000.0), uavs, targets)


# -- time limits -------------------------------------------------------------------------------

def test_milp_time_limit_never_claims_optimality() -> None:
    pytest.importorskip("missionopt.allocation.milp")
    problem = random_problem(11, 6, 9, force_coalitions=True)
    result = allocate(problem, "milp", time_limit=0.05)
    verdict = evaluate(problem, result.allocation)
    assert result.termination is not Termination.INFEASIBLE
    if result.solution_status is SolutionStatus.OPTIMAL:  # only if it closed the gap in time
        assert verdict.utility is not None and result.bound is not None
        assert (result.bound - verdict.utility) <= 1e-6 * max(abs(result.bound), 1.0)
    if verdict.utility is not None:  # an incumbent always comes with a bound above it
        assert result.bound is not None and math.isfinite(result.bound)
        assert result.bound >= verdict.utility - 1e-9
    else:
        assert result.solution_status is not SolutionStatus.OPTIMAL


def test_solve_with_milp_time_limit_reports_status_and_bound(tmp_path: Path) -> None:
    pytest.importorskip("missionopt.allocation.milp")
    path = tmp_path / "s.json"
    save_scenario(_random_scenario(3, 6, 9), path)
    out = tmp_path / "r.json"
    code = main(["solve", str(path), *FLAGS, "--allocator", "milp", "--time-limit", "0.2",
                 "--json", str(out)])
    doc = json.loads(out.read_text())
    assert code in {0, 3}
    assert doc["status"] != "optimal" or doc["gap"] <= 1e-6
    if doc["utility"] is not None:
        assert doc["bound"] >= doc["utility"] - 1e-9
    if doc["status"] == "time_limit":
        assert any("time limit" in w for w in doc["warnings"])


@pytest.mark.parametrize("allocator", ["negotiation", "pso", "welfare"])
def test_heuristics_stop_at_a_tiny_time_limit(allocator: str) -> None:
    problem = random_problem(5, 5, 8, force_coalitions=True)
    options: dict[str, Any] = {"iterations": 10**9} if allocator == "pso" else {}
    result = allocate(problem, allocator, seed=1, time_limit=1e-6, **options)
    # A heuristic stopped by its budget says so, or finished within it; it never hangs.
    assert result.solution_status is not SolutionStatus.OPTIMAL
    assert result.termination is not Termination.ERROR
    if allocator == "pso":
        assert result.info["stopped"] == "time_limit"


# -- solver failures ---------------------------------------------------------------------------

def test_pso_without_a_feasible_particle_is_reported(paper: Scenario) -> None:
    # One particle that attacks nothing (density 0) and never moves: no feasible plan seen.
    mission = plan(paper, SolveOptions(estimator="straight", allocator="pso", planner="none",
                                       allocator_options={"population": 1, "iterations": 0,
                                                          "init_density": 0.0}))
    assert mission.result.solution_status is SolutionStatus.NONE
    assert mission.result.message == "no feasible particle found"
    doc = mission.to_json()
    assert doc["feasible"] is False and doc["status"] == "infeasible"
    assert "not served" in doc["reason"]


def test_ipopt_non_convergence_falls_back_to_pso_in_the_leg_table(paper: Scenario) -> None:
    pytest.importorskip("missionopt.paths.nlp")
    from missionopt.paths import get_estimator
    from missionopt.paths.tables import leg_table

    small = replace(paper, uavs=paper.uavs[:1], targets=paper.targets[:2])
    estimator = get_estimator("ph-ipopt", max_iter=1, pso_options={"iterations": 10})
    result = leg_table(small, estimator, seed=1)
    assert result.estimates
    # A clear leg whose start heading points at the goal is the straight segment (the exact
    # optimum, no NLP solved); every other leg must report the IPOPT failure and fall back.
    solved = [e for e in result.estimates.values() if e.info["tries"][0]["seed"] != "straight"]
    assert solved
    for estimate in solved:
        assert estimate.status == "fallback-pso"
        assert estimate.info["ipopt_status"] == "Maximum_Iterations_Exceeded"
        assert math.isfinite(estimate.length) and estimate.length > 0
    problem = AllocationProblem.from_scenario(small, result.table)
    assert np.isfinite(problem.start_leg).all()


def test_unsynchronised_coalition_is_a_warning(paper: Scenario, registrations: None) -> None:
    from missionopt.paths import register_planner

    register_planner("direct-unsynchronised")(DirectPlanner)
    mission = plan(paper, SolveOptions(estimator="straight", planner="direct-unsynchronised"))
    doc = mission.to_json()
    assert doc["planned"]["synchronised"] is False
    spreads = doc["planned"]["spread"]
    unsynchronised = [t for t, s in spreads.items() if s > 1e-3]
    assert unsynchronised
    for target in unsynchronised:
        assert any(w.startswith(f"{target}: coalition paths not synchronised")
                   for w in doc["warnings"])
    assert doc["planned"]["utility"] is not None  # still scored, the warning says why


# -- size limits -------------------------------------------------------------------------------

# (stage, name, largest size inside a limit, a size just beyond it)
BOUNDARIES = [
    ("estimator", "visgraph", (4, 445), (4, 446)),
    ("estimator", "ph-pso", (5, 498), (5, 499)),
    ("estimator", "ph-ipopt", (2, 44), (2, 45)),
    ("allocator", "brute", (8, 6), (9, 6)),
    ("allocator", "brute", (8, 6), (8, 7)),
    ("allocator", "milp", (5, 63), (5, 64)),
    ("allocator", "pso", (8, 158), (8, 159)),
    ("allocator", "welfare", (10, 1000), (10, 1001)),
    ("allocator", "welfare", (100, 10), (101, 10)),
    ("allocator", "negotiation-dist", (50, 40), (50, 41)),
    ("allocator", "cbba", (4, 158), (4, 159)),
    ("planner", "cpso", (2, 500), (2, 501)),
    ("planner", "cpso", (100, 10), (101, 10)),
    ("planner", "ipopt", (2, 100), (2, 101)),
    ("planner", "ipopt", (50, 10), (51, 10)),
]


def test_boundaries_cover_every_declared_limit() -> None:
    declared = {}
    for kind, registry in REGISTRIES.items():
        for name in registry.builtin:
            if registry.get(name).limits:
                declared[(kind, name)] = len(registry.get(name).limits)
    covered = {(stage, name) for stage, name, _, _ in BOUNDARIES}
    assert covered == set(declared)
    assert sum(declared.values()) == len(BOUNDARIES)


@pytest.mark.parametrize(("stage", "name", "inside", "beyond"), BOUNDARIES)
def test_documented_limit_is_enforced_at_its_boundary(stage: str, name: str,
                                                      inside: tuple[int, int],
                                                      beyond: tuple[int, int]) -> None:
    kwargs = {"allocator": "negotiation", "estimator": "straight", "planner": "none",
              stage: name}
    limits.check_size(_Size(*inside), **kwargs)
    with pytest.raises(ValueError, match=f"too large for {stage} '{name}'"):
        limits.check_size(_Size(*beyond), **kwargs)


def test_leg_table_limit_holds_for_every_solver() -> None:
    limits.check_size(_Size(5, 2000), "negotiation")  # exactly 2e7 cells
    for allocator in ("negotiation", "my-own-allocator"):
        with pytest.raises(ValueError, match=r"too large for any solver.*leg-table cells"):
            limits.check_size(_Size(5, 2001), allocator)


class _Size:
    def __init__(self, n_uavs: int, n_targets: int) -> None:
        self.n_uavs, self.n_targets = n_uavs, n_targets


def test_check_size_reads_scenarios_and_problems(paper: Scenario) -> None:
    assert limits.instance_size(paper) == limits.Size(len(paper.uavs), len(paper.targets))
    problem = AllocationProblem.from_scenario(paper)
    assert limits.instance_size(problem) == limits.Size(problem.n_uavs, problem.n_targets)
    limits.check_size(paper, "brute")  # 6 x 2 is within every limit
    message = ""
    try:
        limits.check_size(_Size(20, 40), "milp")
    except ValueError as exc:
        message = str(exc)
    assert "\n" not in message and "32,000" in message and "20,000" in message


# -- determinism -------------------------------------------------------------------------------

def _without_timings(doc: dict[str, Any]) -> dict[str, Any]:
    doc = dict(doc)
    doc.pop("timings")
    for key in ("estimated", "planned"):
        if isinstance(doc.get(key), dict):
            doc[key] = {k: v for k, v in doc[key].items() if k != "timings"}
    return doc


def _solve_json(tmp_path: Path, name: str, argv: list[str]) -> dict[str, Any]:
    out = tmp_path / name
    assert main([*argv, "--json", str(out)]) in {0, 3}
    return _without_timings(json.loads(out.read_text()))


@pytest.mark.parametrize("allocator", ["negotiation", "pso", "welfare"])
def test_same_seed_same_json(tmp_path: Path, allocator: str) -> None:
    argv = ["solve", str(MODELS / "paper_5_2.toml"), *FLAGS, "--allocator", allocator,
            "--seed", "17"]
    first = _solve_json(tmp_path, "a.json", argv)
    assert first == _solve_json(tmp_path, "b.json", argv)


def test_same_seed_same_json_with_ph_pso_legs(tmp_path: Path) -> None:
    pytest.importorskip("missionopt.paths.estimators")
    argv = ["solve", str(MODELS / "paper_5_1.toml"), "--estimator", "ph-pso", "--planner",
            "none", "--seed", "5"]
    first = _solve_json(tmp_path, "a.json", argv)
    assert first == _solve_json(tmp_path, "b.json", argv)


def test_same_seed_same_json_default_pipeline(tmp_path: Path) -> None:
    argv = ["solve", str(MODELS / "paper_5_1.toml"), "--seed", "5"]
    first = _solve_json(tmp_path, "a.json", argv)
    assert first == _solve_json(tmp_path, "b.json", argv)


# -- atomic files ------------------------------------------------------------------------------

def _leftovers(folder: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def test_written_files_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        write_atomic(tmp_path / "result.json", "{}\n")
    finally:
        os.umask(old)
    assert (tmp_path / "result.json").stat().st_mode & 0o777 == 0o644


def test_failed_rename_keeps_the_previous_file(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "result.json"
    write_atomic(target, "old\n")

    def refuse(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(OSError):
        write_atomic(target, "new\n")
    assert target.read_text() == "old\n"
    assert _leftovers(tmp_path, {"result.json"}) == []


def test_failed_serialisation_keeps_the_previous_result(
        tmp_path: Path, paper: Scenario, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.json"
    argv = ["solve", str(MODELS / "paper_5_1.toml"), *FLAGS, "--json", str(out)]
    assert main(argv) == 0
    before = out.read_bytes()

    import missionopt.pipeline.mission as core

    def half_written(value: Any, *args: Any, **kwargs: Any) -> str:
        raise TypeError("Object of type Unserialisable is not JSON serializable")

    monkeypatch.setattr(core.json, "dumps", half_written)
    monkeypatch.delenv("MISSIONOPT_DEBUG", raising=False)
    assert main([*argv, "--seed", "3"]) == EXIT_INTERNAL
    assert "internal error" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert _leftovers(tmp_path, {"r.json"}) == []


def test_interrupted_write_keeps_the_previous_scenario(tmp_path: Path, paper: Scenario,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "s.toml"
    save_scenario(paper, path)
    before = path.read_bytes()
    real_fdopen = os.fdopen

    class Interrupting:
        def __init__(self, handle: Any) -> None:
            self.handle = handle

        def __enter__(self) -> Interrupting:
            return self

        def __exit__(self, *exc: object) -> None:
            self.handle.close()

        def write(self, data: bytes) -> None:
            self.handle.write(data[: len(data) // 2])
            raise KeyboardInterrupt

    monkeypatch.setattr(os, "fdopen", lambda fd, mode: Interrupting(real_fdopen(fd, mode)))
    with pytest.raises(KeyboardInterrupt):
        save_scenario(replace(paper, name="changed"), path)
    assert path.read_bytes() == before
    assert _leftovers(tmp_path, {"s.toml"}) == []


def test_failed_figure_keeps_the_previous_figure(tmp_path: Path, paper: Scenario) -> None:
    from matplotlib.figure import Figure

    from missionopt.plot import save_figure, scenario_figure

    path = tmp_path / "scenario.png"
    save_figure(scenario_figure(paper), path)
    before = path.read_bytes()
    fig = scenario_figure(paper)

    def broken_savefig(target: Any, *args: Any, **kwargs: Any) -> None:
        if hasattr(target, "write"):
            target.write(b"\x89PNG partial")
        else:
            Path(target).write_bytes(b"\x89PNG partial")
        raise RuntimeError("renderer failed")

    fig.savefig = broken_savefig  # type: ignore[method-assign]
    assert isinstance(fig, Figure)
    with pytest.raises(RuntimeError):
        save_figure(fig, path)
    assert path.read_bytes() == before
    assert _leftovers(tmp_path, {"scenario.png"}) == []
