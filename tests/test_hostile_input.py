"""What the CLI promises holds in the Python API too, outputs never overwrite inputs, and
extreme but valid magnitudes solve without a warning on the terminal."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from missionopt.allocation import AllocationProblem, allocate
from missionopt.cli import EXIT_INPUT, main
from missionopt.pipeline import SolveInputError, SolveOptions, plan
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import ScenarioError, load_scenario, save_scenario

MODEL = Path(__file__).parents[1] / "models" / "paper_5_1.toml"
FAST = {"estimator": "straight", "planner": "none"}


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(MODEL)


def _with_uav(scenario, **changes):
    uavs = (dataclasses.replace(scenario.uavs[0], **changes), *scenario.uavs[1:])
    return dataclasses.replace(scenario, uavs=uavs)


def test_plan_validates_a_scenario_built_in_python(scenario) -> None:
    with pytest.raises(ScenarioError, match=r"uavs\[0\]\.speed: must be positive"):
        plan(_with_uav(scenario, speed=-5.0), **FAST)
    with pytest.raises(ScenarioError, match=r"uavs\[0\]\.position: must be an array"):
        plan(_with_uav(scenario, position=3.0), **FAST)
    with pytest.raises(TypeError, match="expected a missionopt Scenario"):
        plan(str(MODEL), **FAST)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"Scenario\.uavs\[1\] must be a UAV"):
        plan(dataclasses.replace(scenario, uavs=(scenario.uavs[0], "U2")), **FAST)


@pytest.mark.parametrize("limit", [-1.0, 0.0, math.nan, math.inf])
def test_plan_refuses_bad_time_limits(scenario, limit: float) -> None:
    with pytest.raises(SolveInputError, match="time_limit must be a finite number"):
        plan(scenario, time_limit=limit, **FAST)
    if limit != 0:  # allocate() takes 0 as "stop at the first check"
        problem = AllocationProblem.from_scenario(scenario)
        with pytest.raises(ValueError, match="time_limit must be a finite number"):
            allocate(problem, "milp", time_limit=limit)


def test_plan_option_types_are_named(scenario) -> None:
    with pytest.raises(TypeError, match=r"SolveOptions\.seed must be an int"):
        plan(scenario, seed="1", **FAST)
    with pytest.raises(TypeError, match=r"SolveOptions\.allocator must be a name"):
        plan(scenario, allocator=None, **FAST)
    with pytest.raises(TypeError, match="options must be a SolveOptions"):
        plan(scenario, {"allocator": "milp"})  # type: ignore[arg-type]
    with pytest.raises(SolveInputError, match="seed must be >= 0"):
        plan(scenario, SolveOptions(seed=-1, **FAST))


def test_save_scenario_refuses_what_load_would(scenario, tmp_path: Path) -> None:
    out = tmp_path / "nan.toml"
    with pytest.raises(ScenarioError, match=r"targets\[0\]\.value: must be finite"):
        save_scenario(dataclasses.replace(scenario, targets=(
            dataclasses.replace(scenario.targets[0], value=math.nan), *scenario.targets[1:])),
            out)
    assert not out.exists()


@pytest.mark.parametrize("flag", ["--json", "--plot"])
def test_solve_never_overwrites_its_scenario(tmp_path: Path, flag: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / ("s.toml" if flag == "--json" else "s.png")
    if flag == "--json":
        path.write_bytes(MODEL.read_bytes())
        scenario_file = path
    else:  # a scenario named like a figure cannot be read, so alias it through a link
        scenario_file = tmp_path / "s.toml"
        scenario_file.write_bytes(MODEL.read_bytes())
        path.symlink_to(scenario_file)
    before = scenario_file.read_bytes()
    assert main(["solve", str(scenario_file), "--estimator", "straight", "--planner", "none",
                 flag, str(path)]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "would overwrite the scenario file" in err
    assert scenario_file.read_bytes() == before


def test_solve_refuses_one_path_for_two_outputs(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.png"
    assert main(["solve", str(MODEL), "--json", str(out), "--plot", str(out)]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--plot and --json name the same file" in err
    assert not out.exists()


def test_plot_and_follow_never_overwrite_their_result(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    result = tmp_path / "r.json"
    result.write_text("{}")
    for argv in (["plot", str(result), "--out", str(tmp_path / "r.json.png")],):
        assert main(argv) == EXIT_INPUT  # not a result: refused on reading, not overwritten
    capsys.readouterr()
    assert main(["follow", str(result), "--json", str(result)]) == EXIT_INPUT
    assert "would overwrite the result file" in capsys.readouterr().err
    assert result.read_text() == "{}"


def test_time_limit_must_be_finite(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["solve", str(MODEL), "--time-limit", "inf"])
    assert exit_info.value.code == EXIT_INPUT
    assert "must be a finite number: 'inf'" in capsys.readouterr().err


def test_extreme_valid_magnitudes_solve_without_warning_lines(tmp_path: Path) -> None:
    text = MODEL.read_text()
    for old, new in (("w1 = 0.8", "w1 = 1e6"), ("length_unit = 1000.0", "length_unit = 1e-6"),
                     ("beta = 0.05", "beta = 1000.0"), ("speed = 50.0", "speed = 1e-3"),
                     ("value = 100.0", "value = 1e12")):
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "extreme.toml"
    path.write_text(text)
    out = tmp_path / "extreme.json"
    run = subprocess.run([sys.executable, "-W", "default", "-m", "missionopt", "solve",
                          str(path), "--estimator", "straight", "--planner", "none",
                          "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""
    doc = json.loads(out.read_text())
    assert doc["feasible"] is True and math.isfinite(doc["utility"])


def test_numerical_warnings_are_recorded_in_the_plan(scenario,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import warnings

    from missionopt.pipeline import stages

    real = stages.evaluate

    def noisy(*args, **kwargs):
        warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
        return real(*args, **kwargs)

    monkeypatch.setattr(stages, "evaluate", noisy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning escaping plan() would fail here
        mission = plan(scenario, **FAST)
    assert "python warning: RuntimeWarning: overflow encountered in multiply" in mission.warnings


def test_no_python_warning_reaches_the_terminal(tmp_path: Path) -> None:
    """A warning raised inside a solve (here injected) goes to the JSON, not to stderr."""
    out = tmp_path / "r.json"
    probe = ("import sys, warnings; from missionopt.pipeline import stages\n"
             "real = stages.evaluate\n"
             "def noisy(*a, **k):\n"
             "    warnings.warn('invalid value encountered in divide', RuntimeWarning)\n"
             "    return real(*a, **k)\n"
             "stages.evaluate = noisy\n"
             "from missionopt.cli import main; sys.exit(main(sys.argv[1:]))")
    run = subprocess.run([sys.executable, "-W", "default", "-c", probe, "solve", str(MODEL),
                          "--estimator", "straight", "--planner", "none", "--json", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""
    warned = json.loads(out.read_text())["warnings"]
    assert any("invalid value encountered in divide" in w for w in warned), warned


def test_corner_excess_is_the_distance_outside_the_rounded_region() -> None:
    from missionopt.geometry import World

    world = World([], region=(0.0, 0.0, 3200.0, 3200.0))
    excess = world.corner_excess(np.array([[19.0, 3199.7], [50.0, 3150.0], [1600.0, 0.0],
                                           [50 - 50 / math.sqrt(2), 50 - 50 / math.sqrt(2)]]),
                                 50.0)
    assert excess[0] == pytest.approx(math.hypot(31.0, 49.7) - 50.0)
    assert excess[1:] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)


def test_solve_refuses_a_target_too_deep_in_a_corner(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    text = MODEL.read_text().replace("position = [1500.0, 1600.0]", "position = [19.0, 3199.7]")
    assert "[19.0, 3199.7]" in text
    path = tmp_path / "corner.toml"
    path.write_text(text)
    assert main(["solve", str(path)]) == EXIT_INPUT  # refused before any estimate
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "too deep in a corner of the region" in err
    assert "targets[0].position" in err
    assert main(["solve", str(path), "--estimator", "straight", "--planner", "none"]) == 0


def test_generated_targets_leave_room_to_turn(tmp_path: Path) -> None:
    """Seed 10, instance 1 (benchmarks/paper-mc) once drew a target 0.3 m from two walls."""
    from missionopt.bench import generate_suite
    from missionopt.geometry import World

    for path in generate_suite(tmp_path, uavs=6, targets=10, count=2, seed=10):
        scenario = load_scenario(path)
        world = World.from_scenario(scenario)
        xy = np.array([t.position for t in scenario.targets])
        assert not world.corner_excess(xy, 50.0).any(), path.name
    shipped = Path(__file__).parents[1] / "benchmarks" / "paper-mc" / "mc-6x10-s10-001.toml"
    assert shipped.read_text() == (tmp_path / "mc-6x10-s10-001.toml").read_text()


def test_allocator_out_of_time_without_a_plan_falls_back_to_negotiation(scenario) -> None:
    """A solver stopped by its time limit before any plan (the MILP on a large instance)
    must not turn a feasible mission into an infeasible one (exit 3)."""
    from missionopt.allocation import Allocation, AllocatorResult, register_allocator

    def stopped(problem, *, seed=None, budget=None, feedback=None, **options):
        return AllocatorResult(Allocation.empty(problem), "stopped",
                               termination=Termination.TIME_LIMIT,
                               solution_status=SolutionStatus.NONE, bound=99.0, seed=seed,
                               message="time limit reached before the gap closed")

    # The fallback is a capability of the registration, as the built-in exact solvers have it.
    register_allocator("stopped", stopped, fallback="negotiation", replace=True)
    mission = plan(scenario, allocator="stopped", time_limit=5.0, **FAST)
    assert mission.feasible and mission.status == "time_limit"
    assert "negotiation heuristic" in mission.result.message
    assert mission.utility == pytest.approx(plan(scenario, **FAST).utility)
    assert mission.result.bound == 99.0


def test_planner_none_gives_the_allocator_the_whole_budget(scenario, registrations: None) -> None:
    from missionopt.allocation import get_allocator, register_allocator

    seen = []
    real = get_allocator("negotiation")

    def spy(problem, *, seed=None, budget=None, **options):
        seen.append(budget.remaining())
        return real(problem, seed=seed, budget=budget, **options)

    register_allocator("spy", spy)
    plan(scenario, allocator="spy", time_limit=10.0, **FAST)
    assert seen and seen[0] > 9.0


def test_solve_refuses_obstacles_beyond_the_visibility_graph_limit(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from missionopt.limits import MAX_OBSTACLE_VERTICES

    n = MAX_OBSTACLE_VERTICES + 1
    angles = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ring = ", ".join(f"[{2400 + 150 * math.cos(a):.6f}, {2400 + 150 * math.sin(a):.6f}]"
                     for a in angles)
    text = MODEL.read_text().split("[[obstacles]]")[0] + f"[[obstacles]]\npolygon = [{ring}]\n"
    path = tmp_path / "many.toml"
    path.write_text(text)
    assert main(["solve", str(path), "--estimator", "visgraph", "--planner", "none"]) \
        == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and f"{n:,} vertices" in err
    assert main(["solve", str(path), "--estimator", "straight", "--planner", "none"]) == 0


def test_bench_options_refuse_a_string_of_solvers(tmp_path: Path) -> None:
    from missionopt.bench import BenchOptions, run_bench

    with pytest.raises(TypeError, match=r"tuple of allocator names, e\.g\. \('milp',\)"):
        run_bench(BenchOptions(instances=MODEL, solvers="milp", out=tmp_path / "out"))  # type: ignore[arg-type]


def test_an_overflowing_term_makes_the_plan_infeasible_not_null_and_feasible(scenario) -> None:
    from missionopt.allocation import evaluate

    problem = AllocationProblem.from_scenario(scenario)
    plan_ = allocate(problem, "negotiation").allocation
    huge = dataclasses.replace(problem, value=np.full(problem.n_targets, 1e308), w1=10.0)
    with np.errstate(over="ignore"):
        verdict = evaluate(huge, plan_)
    assert verdict.feasible is False and verdict.utility is None
    assert any("overflows" in v for v in verdict.violations)
