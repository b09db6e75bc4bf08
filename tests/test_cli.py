"""CLI contract: exit codes 0/1/2/3, one-line errors, infeasible missions reported with reasons."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from missionopt import __version__
from missionopt.cli import EXIT_INFEASIBLE, EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, main

MODELS = Path(__file__).resolve().parents[1] / "models"
FLAGS = ["--estimator", "straight", "--planner", "none"]
ALLOCATORS = ["negotiation", "milp", "brute", "pso", "welfare"]

# U1 + U2 carry [3, 3]. T1 and T2 can each be served, BIG needs 4 of type 1 (more than all).
SCENARIO = """name = "short"
[params]
serve_all = {serve_all}
[region]
bounds = [0.0, 0.0, 1000.0, 1000.0]
[[uavs]]
id = "U1"
position = [100.0, 100.0]
heading = 0.0
resources = [2, 1]
[[uavs]]
id = "U2"
position = [900.0, 100.0]
heading = 1.0
resources = [1, 2]
[[targets]]
id = "T1"
position = [500.0, 600.0]
requirement = [2, 2]
value = 100.0
[[targets]]
id = "T2"
position = [200.0, 800.0]
requirement = [1, 1]
value = 50.0
[[targets]]
id = "{third_id}"
position = [700.0, 800.0]
requirement = {third_need}
value = 80.0
"""


def _write(tmp_path: Path, serve_all: bool, third_id: str, third_need: str) -> Path:
    path = tmp_path / f"{third_id}-{serve_all}.toml"
    path.write_text(SCENARIO.format(serve_all=str(serve_all).lower(), third_id=third_id,
                                    third_need=third_need))
    return path


def _solve(path: Path, out: Path, allocator: str) -> tuple[int, dict]:
    code = main(["solve", str(path), *FLAGS, "--allocator", allocator, "--json", str(out)])
    return code, json.loads(out.read_text())


@pytest.mark.parametrize("allocator", ALLOCATORS)
def test_one_target_beyond_the_fleet_is_infeasible_with_reason(
        tmp_path: Path, allocator: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, True, "BIG", "[0, 4]")
    code, doc = _solve(path, tmp_path / "r.json", allocator)
    assert code == EXIT_INFEASIBLE
    assert doc["feasible"] is False and doc["status"] == "infeasible"
    assert doc["utility"] is None
    assert "targets needing more than all UAVs hold: BIG" in doc["reason"]
    assert "type 1 by 4" in doc["reason"]
    assert "BIG" in doc["unserved"]
    assert capsys.readouterr().err == ""  # a result, not an error


def test_total_resources_short_names_type_and_unserved_targets(tmp_path: Path) -> None:
    # [1, 2] more: every target is servable alone, but not all of them together.
    path = _write(tmp_path, True, "T3", "[1, 2]")
    code, doc = _solve(path, tmp_path / "r.json", "negotiation")
    assert code == EXIT_INFEASIBLE
    assert doc["status"] == "infeasible"
    assert "total resources short of the total requirement: type 0 by 1, type 1 by 2" \
        in doc["reason"]
    assert "more than all UAVs hold" not in doc["reason"]
    for target in doc["unserved"]:
        assert f"{target}: not served" in doc["reason"]
    assert any("infeasible" in w for w in doc["warnings"])


@pytest.mark.parametrize("allocator", ALLOCATORS)
def test_without_serve_all_the_rest_is_planned(tmp_path: Path, allocator: str) -> None:
    path = _write(tmp_path, False, "BIG", "[0, 4]")
    code, doc = _solve(path, tmp_path / "r.json", allocator)
    assert code == EXIT_OK
    assert doc["feasible"] is True and doc["status"] in {"feasible", "optimal"}
    assert doc["unserved"] == ["BIG"]
    assert set(doc["coalitions"]) == {"T1", "T2"}
    assert doc["utility"] > 0 and "reason" not in doc


def test_validate_ok_and_shortage_warning(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(MODELS / "paper_5_1.toml")]) == EXIT_OK
    assert "valid scenario" in capsys.readouterr().out
    path = _write(tmp_path, True, "BIG", "[0, 4]")
    assert main(["validate", str(path)]) == EXIT_OK  # valid file, infeasible mission
    out = capsys.readouterr().out
    assert "SHORT" in out and "the mission is infeasible (serve_all = true)" in out
    # Without serve_all the shortage only leaves targets unserved (it said "infeasible").
    path = _write(tmp_path, False, "BIG", "[0, 4]")
    assert main(["validate", str(path)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "SHORT" in out and "some targets will stay unserved" in out
    assert "infeasible" not in out


def test_version_and_versions(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert __version__ in capsys.readouterr().out
    assert main(["versions"]) == EXIT_OK
    out = capsys.readouterr().out
    for package in ("numpy", "pyomo", "highspy", "casadi", "cvxpy", "shapely"):
        assert package in out


@pytest.mark.parametrize("argv", [
    ["solve", "x.toml", "--time-limit", "-1"],
    ["solve", "x.toml", "--seed", "abc"],
    ["generate", "--uavs", "0", "--targets", "2", "--out", "x"],
    ["nosuchcommand"],
    ["show", "x.toml", "--out", "fig.bmp"],
    ["solve", "x.toml", "--json", "/dev/null/r.json"],
    ["plot", "r.json", "--out", "."],
    ["generate", "--uavs", "2", "--targets", "2", "--out", "/dev/null/suite"],
])
def test_bad_flags_exit_2_without_traceback(argv: list[str],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == EXIT_INPUT
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error:" in err and len(err.splitlines()) == 1, err


def test_bad_result_file_for_plot_is_an_input_error(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    bogus = tmp_path / "r.json"
    bogus.write_text('{"utility": 1}')
    for path in (bogus, tmp_path / "missing.json"):
        assert main(["plot", str(path), "--out", str(tmp_path / "f.png")]) == EXIT_INPUT
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and str(path) in err
    assert not (tmp_path / "f.png").exists()


@pytest.mark.parametrize(("change", "field"), [
    ({"coalitions": 5}, "coalitions"),
    ({"sequences": {"U1": [1]}}, "sequences"),
    ({"paths": "x"}, "paths"),
    ({"paths": {"U1": {"legs": [{"target": "T1", "segments": [[1, 2]]}]}}},
     "paths.U1.legs[0].segments"),
    ({"tracks": {"U1": 5}}, "tracks.U1"),
    ({"scenario": {"name": "no region"}}, "scenario: region"),
    # These were internal errors (exit 1) deep in the drawing code.
    ({"arrival_times": {"T1": "soon"}}, "arrival_times.T1"),
    ({"planned": {"arrival_times": {"T1": [1]}}}, "planned.arrival_times.T1"),
    ({"paths": {"U1": {"length": 1.0}}}, "paths.U1"),
    ({"tracks": {"U1": [["t", "x", "y", "phi", "omega"]]}}, "tracks.U1"),
])
def test_malformed_result_names_file_and_field(tmp_path: Path, change: dict, field: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.json"
    assert main(["solve", str(MODELS / "paper_5_1.toml"), *FLAGS, "--json", str(good)]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**json.loads(good.read_text()), **change}))
    capsys.readouterr()
    for argv in (["plot", str(bad), "--out", str(tmp_path / "f.png")], ["follow", str(bad)]):
        assert main(argv) == EXIT_INPUT
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and f"{bad}: {field}" in err, err
    assert not (tmp_path / "f.png").exists()


def test_result_against_another_scenario_is_an_input_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = tmp_path / "r.json"
    assert main(["solve", str(MODELS / "paper_5_1.toml"), *FLAGS, "--json", str(result)]) == 0
    capsys.readouterr()
    other = str(MODELS / "forest_fire.toml")
    for argv in (["plot", str(result), "--scenario", other, "--out", str(tmp_path / "f.png")],
                 ["follow", str(result), "--scenario", other]):
        assert main(argv) == EXIT_INPUT
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and "UAVs not in the scenario 'forest-fire'" in err


@pytest.mark.parametrize(("old", "new", "field"), [
    ("position = [0.0, 0.0]", "position = [10.0, 0.0]", "paths.U1.legs[0].segments"),
    ("position = [1500.0, 1600.0]", "position = [1500.0, 1610.0]", "paths.U2.legs[0].segments"),
])
def test_paths_that_do_not_start_or_end_where_the_scenario_says_are_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str,
        field: str) -> None:
    # Same ids, moved UAV or target: follow flew the plan from 10 m off its path (exit 0).
    result = tmp_path / "r.json"
    argv = ["solve", str(MODELS / "paper_5_1.toml"), "--estimator", "straight", "--json",
            str(result)]
    assert main(argv) == 0
    text = (MODELS / "paper_5_1.toml").read_text()
    assert text.count(old) == 1
    moved = tmp_path / "moved.toml"
    moved.write_text(text.replace(old, new))
    capsys.readouterr()
    for argv in (["plot", str(result), "--scenario", str(moved), "--out",
                  str(tmp_path / "f.png")], ["follow", str(result), "--scenario", str(moved)]):
        assert main(argv) == EXIT_INPUT
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and f"{result}: {field}" in err, err


def test_internal_error_is_one_line_exit_1(monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import missionopt.pipeline

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("solver exploded\nsecond line")

    monkeypatch.setattr(missionopt.pipeline, "plan", broken)
    monkeypatch.delenv("MISSIONOPT_DEBUG", raising=False)
    assert main(["solve", str(MODELS / "paper_5_1.toml"), *FLAGS]) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: RuntimeError: solver exploded" in err
    assert "Traceback" not in err


def test_size_limit_refusal_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # 9 UAVs: beyond brute force's documented limit of 8, refused before any enumeration.
    uavs = "".join(f'[[uavs]]\nid = "U{i}"\nposition = [{10 + i}.0, 10.0]\nheading = 0.0\n'
                   "resources = [1]\n" for i in range(9))
    path = tmp_path / "nine.toml"
    path.write_text('[region]\nbounds = [0.0, 0.0, 100.0, 100.0]\n' + uavs
                    + '[[targets]]\nid = "T"\nposition = [50.0, 50.0]\nrequirement = [1]\n'
                    "value = 1.0\n")
    assert main(["solve", str(path), *FLAGS, "--allocator", "brute"]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1
    assert "too large for allocator 'brute'" in err and "9 UAVs" in err


def test_joint_plan_limit_found_while_allocating_is_exit_2(
        capsys: pytest.CaptureFixture[str]) -> None:
    # Within brute's UAV/target limits, but over its joint-plan limit, which only the
    # allocator itself can count: still a size refusal (exit 2), not an internal error.
    argv = ["solve", str(MODELS / "paper_5_1.toml"), *FLAGS, "--allocator", "brute",
            "--option", "max_plans=1"]
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "internal error" not in err
    assert "15,625 joint plans" in err


@pytest.mark.parametrize(("flags", "expected"), [
    (["--allocator", "negotiation", "--option", "max_coalition_size=0"], "max_coalition_size"),
    (["--allocator", "milp", "--option", "initial_segments=0"], "initial_segments"),
    (["--allocator", "pso", "--option", "population=0"], "population"),
    (["--allocator", "negotiation-dist", "--option", "loss=2"], "loss"),
])
def test_option_value_the_solver_refuses_is_exit_2(
        flags: list[str], expected: str, capsys: pytest.CaptureFixture[str]) -> None:
    # The schema types an option; its range is the solver's to check, and a value outside
    # it is still a bad flag value (exit 2, one line), not an internal error.
    assert main(["solve", str(MODELS / "paper_5_1.toml"), *FLAGS, *flags]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "internal error" not in err and expected in err


def test_planner_option_value_the_pso_refuses_is_exit_2(
        capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["solve", str(MODELS / "paper_5_1.toml"), "--estimator", "straight",
            "--option", "cpso.population=1"]
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "internal error" not in err and "population" in err


# One UAV and one target beside a 10 m-inflated block; ``{target}`` and ``{walls}`` vary.
GEOMETRY = """name = "geometry"
[region]
bounds = [0.0, 0.0, 1000.0, 1000.0]
[[uavs]]
id = "U1"
position = [100.0, 100.0]
heading = 0.0
resources = [1]
[[uavs]]
id = "U2"
position = [600.0, 600.0]
heading = 0.0
resources = [1]
[[targets]]
id = "T1"
position = {target}
requirement = [1]
value = 10.0
[[obstacles]]
polygon = [[503.0, 400.0], [700.0, 400.0], [700.0, 500.0], [503.0, 500.0]]
{walls}"""

# Walls U1 into the region's corner; U2 still reaches the target, so the file is valid.
CORNER = """[[obstacles]]
polygon = [[0.0, 200.0], [300.0, 200.0], [300.0, 250.0], [0.0, 250.0]]
[[obstacles]]
polygon = [[250.0, 0.0], [300.0, 0.0], [300.0, 200.0], [250.0, 200.0]]
"""


@pytest.mark.parametrize(("target", "walls", "flags", "expected"), [
    ("[500.0, 450.0]", "", ["--estimator", "visgraph", "--planner", "none"],
     "targets[0].position: (500.0, 450.0) lies within the safety margin"),
    ("[500.0, 450.0]", "", ["--estimator", "straight", "--planner", "cpso"],
     "targets[0].position: (500.0, 450.0) lies within the safety margin"),
    ("[800.0, 800.0]", CORNER, ["--estimator", "visgraph", "--planner", "none"],
     "no path from UAV U1 to target T1"),
])
def test_geometry_the_paths_layer_cannot_fly_is_an_input_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], target: str, walls: str,
        flags: list[str], expected: str) -> None:
    # Was an internal error (exit 1, NoPathError) or exit 3 without the JSON.
    path = tmp_path / "geometry.toml"
    path.write_text(GEOMETRY.format(target=target, walls=walls))
    assert main(["validate", str(path)]) == EXIT_OK
    capsys.readouterr()
    out = tmp_path / "r.json"
    assert main(["solve", str(path), *flags, "--json", str(out)]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: " in err and expected in err
    assert "Traceback" not in err and not out.exists()
    # Straight-line estimates without planning need no clearance and still solve.
    assert main(["solve", str(path), *FLAGS]) == EXIT_OK


def test_plot_refuses_a_leg_to_a_target_the_scenario_lacks(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "one.toml"
    scenario.write_text(GEOMETRY.format(target="[800.0, 800.0]", walls=""))
    result = tmp_path / "r.json"
    assert main(["solve", str(scenario), "--estimator", "straight", "--planner", "cpso",
                 "--json", str(result)]) == EXIT_OK
    doc = json.loads(result.read_text())
    uav = doc["coalitions"]["T1"][0]
    doc["paths"][uav]["legs"][0]["target"] = "T9"
    result.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["plot", str(result), "--out", str(tmp_path / "f.png")]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "targets not in the scenario 'geometry': T9" in err


def test_an_output_that_cannot_be_written_is_an_input_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    # Was an internal error (exit 1) once the solve had finished.
    import errno

    import missionopt.pipeline.mission as core
    import missionopt.scenario.io as scenario_io

    def full_disk(path: object, text: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(core, "write_atomic", full_disk)
    monkeypatch.setattr(scenario_io, "write_atomic", full_disk)
    out = tmp_path / "r.json"
    assert main(["solve", str(MODELS / "paper_5_1.toml"), *FLAGS, "--json", str(out)]) \
        == EXIT_INPUT
    err = capsys.readouterr().err
    assert err == f"missionopt: error: {out}: cannot write (No space left on device)\n"
    folder = tmp_path / "gen"
    assert main(["generate", "--uavs", "2", "--targets", "2", "--out", str(folder)]) \
        == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "cannot write (No space left on device)" in err


@pytest.mark.parametrize("command", ["solve", "simulate"])
def test_allocator_help_names_every_builtin_allocator(command: str) -> None:
    from missionopt.cli import build_parser
    from missionopt.registry import REGISTRIES

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
    text = next(a for a in sub._actions if a.dest == "allocator").help
    named = {w.strip(" ,()") for w in text.split()}
    # The built-ins: names() also holds what other tests of the session registered.
    assert set(REGISTRIES["allocator"].builtin) <= named


def test_follow_without_a_path_planner_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    # There are no paths to fly: --follow was silently ignored and no tracks were written.
    argv = ["solve", str(MODELS / "paper_5_1.toml"), *FLAGS, "--follow"]
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--planner" in err and "follow" in err


def test_the_solver_flags_default_to_solve_options(monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import dataclass

    import missionopt.pipeline.options as options
    from missionopt.cli import build_parser

    @dataclass(frozen=True)
    class Elsewhere(options.SolveOptions):
        estimator: str = "straight"
        allocator: str = "welfare"
        planner: str = "ipopt"

    monkeypatch.setattr(options, "SolveOptions", Elsewhere)
    for command in ("solve", "simulate"):
        args = build_parser().parse_args([command, "scenario.toml"])
        assert (args.estimator, args.allocator, args.planner) == (
            "straight", "welfare", "ipopt"), command


def test_simulate_without_a_planner_names_the_registered_ones() -> None:
    from missionopt.dynamic import simulate_mission
    from missionopt.pipeline import SolveInputError, SolveOptions
    from missionopt.registry import PLANNERS
    from missionopt.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "models" / "paper_5_2.toml")
    with pytest.raises(SolveInputError) as caught:
        simulate_mission(scenario, SolveOptions(estimator="straight", planner="none"))
    assert all(name in str(caught.value) for name in PLANNERS.builtin)
