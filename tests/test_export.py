"""`missionopt export`: the MILP file another solver reads back has our MILP's optimum."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import highspy
import numpy as np
import pytest

from missionopt.allocation import AllocationProblem, allocate, straight_legs
from missionopt.allocation.milp import AllocationMILP, WriteTimeLimit
from missionopt.budget import Budget
from missionopt.cli import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, main
from missionopt.paths.tables import leg_table
from missionopt.pipeline import SolveOptions, export_milp
from missionopt.results import SolutionStatus
from missionopt.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "benchmarks" / "small" / "cf-3x3-s33-000.toml"
BAD = Path(__file__).parent / "data" / "bad"
STRAIGHT = SolveOptions(estimator="straight", seed=0, time_limit=60.0)


def _highs_optimum(path: Path) -> float:
    highs = highspy.Highs()
    highs.setOptionValue("output_flag", False)
    highs.setOptionValue("mip_rel_gap", 1e-9)
    assert highs.readModel(str(path)) == highspy.HighsStatus.kOk
    highs.run()
    assert highs.getModelStatus() == highspy.HighsModelStatus.kOptimal
    # The file says "maximise"; HiGHS reports the objective in that sense.
    assert highs.getLp().sense_ == highspy.ObjSense.kMaximize
    return highs.getInfo().objective_function_value


@pytest.fixture(scope="module")
def brute_optimum() -> float:
    scenario = load_scenario(TINY)
    oracle = allocate(AllocationProblem.from_scenario(scenario, straight_legs(scenario)),
                      "brute")
    assert oracle.solution_status is SolutionStatus.OPTIMAL
    return oracle.bound


@pytest.mark.parametrize("fmt", ["lp", "mps"])
def test_exported_model_read_back_by_highs_has_our_optimum(
        fmt: str, tmp_path: Path, brute_optimum: float) -> None:
    out = tmp_path / f"model.{fmt}"
    result = export_milp(load_scenario(TINY), out, fmt, STRAIGHT)
    assert result.solution_status is SolutionStatus.OPTIMAL
    text = out.read_text()
    assert "routing" in text and "flow_in" in text  # symbolic names, the blocks' constraints
    optimum = _highs_optimum(out)
    assert optimum == pytest.approx(result.bound, rel=1e-6, abs=1e-6)
    assert optimum == pytest.approx(result.info["utility"], rel=1e-6, abs=1e-6)
    assert optimum == pytest.approx(brute_optimum, rel=1e-6, abs=1e-6)
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary file was renamed into place


@pytest.mark.skipif(importlib.util.find_spec("pyscipopt") is None,
                    reason="pyscipopt (extra 'exact') not installed")
def test_scip_reads_the_export_and_finds_our_optimum(tmp_path: Path,
                                                     brute_optimum: float) -> None:
    import pyscipopt

    out = tmp_path / "model.mps"
    result = export_milp(load_scenario(TINY), out, "mps", STRAIGHT)
    scip = pyscipopt.Model()
    scip.hideOutput()
    scip.readProblem(str(out))
    scip.setParam("limits/gap", 1e-9)
    scip.optimize()
    assert scip.getStatus() == "optimal"
    assert scip.getObjVal() == pytest.approx(result.bound, rel=1e-6, abs=1e-6)
    assert scip.getObjVal() == pytest.approx(brute_optimum, rel=1e-6, abs=1e-6)


def test_cli_export_writes_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "new" / "model.lp"
    argv = ["export", str(TINY), "--format", "lp", "--out", str(out), "--estimator", "straight"]
    assert main(argv) == EXIT_OK
    assert out.read_text().startswith("\\* Source Pyomo model")
    assert "optimal" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["no_uavs.toml", "negative_resource.toml",
                                  "json_nan.json"])
def test_cli_export_bad_scenario_is_one_line_exit_2(
        name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = BAD / name
    out = tmp_path / "model.mps"
    argv = ["export", str(path), "--format", "mps", "--out", str(out), "--estimator", "straight"]
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith(f"missionopt: error: {path}: ")
    assert not out.exists()


def test_cli_export_bad_flags_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["export", str(TINY), "--estimator", "straight"]
    for flags, problem in ((["--format", "lp", "--out", str(tmp_path)], "is a folder"),
                           (["--format", "nl", "--out", str(tmp_path / "m.nl")], "invalid choice")):
        with pytest.raises(SystemExit) as stop:  # argparse's one-line error
            main([*base, *flags])
        assert stop.value.code == EXIT_INPUT
        assert problem in capsys.readouterr().err
    assert main(["export", str(TINY), "--format", "lp", "--out", str(tmp_path / "m.lp"),
                 "--estimator", "nosuch"]) == EXIT_INPUT
    assert "unknown estimator 'nosuch'" in capsys.readouterr().err
    assert not (tmp_path / "m.lp").exists()


def test_cli_export_refuses_to_overwrite_the_scenario(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "mission.toml"
    scenario.write_bytes(TINY.read_bytes())
    argv = ["export", str(scenario), "--format", "lp", "--out", str(scenario),
            "--estimator", "straight"]
    assert main(argv) == EXIT_INPUT
    assert "would overwrite the scenario file" in capsys.readouterr().err
    assert scenario.read_bytes() == TINY.read_bytes()


def test_cli_export_out_of_time_writes_nothing_and_exits_1(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The budget covers the build and the writing: a model that cannot be built by then is
    not written; a file already at --out is left as it was."""
    out = tmp_path / "model.lp"
    out.write_text("earlier export\n")
    argv = ["export", str(TINY), "--format", "lp", "--out", str(out), "--estimator",
            "straight", "--time-limit", "0.001"]
    assert main(argv) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1
    assert err.startswith("missionopt: export: time limit: the model was not built within "
                          "--time-limit 0.001 s")
    assert out.read_text() == "earlier export\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.lp"]


@pytest.mark.parametrize("fmt", ["lp", "mps"])
def test_write_stopped_by_its_budget_leaves_no_file(fmt: str, tmp_path: Path) -> None:
    scenario = load_scenario(TINY)
    milp = AllocationMILP(AllocationProblem.from_scenario(scenario, straight_legs(scenario)))
    out = tmp_path / f"model.{fmt}"
    with pytest.raises(WriteTimeLimit):
        milp.write(out, fmt, Budget(time.monotonic()))
    assert list(tmp_path.iterdir()) == []
    milp.write(out, fmt, Budget.seconds(3600.0))
    assert "routing" in out.read_text()
    assert [p.name for p in tmp_path.iterdir()] == [f"model.{fmt}"]


def test_legs_after_the_budget_get_their_chord_length() -> None:
    """The leg table under an expired budget estimates nothing: every leg is its chord."""
    scenario = load_scenario(TINY)
    result = leg_table(scenario, "ph-pso", seed=0, budget=Budget(time.monotonic()))
    chords = straight_legs(scenario)
    assert {e.status for e in result.estimates.values()} == {"time-limit"}
    np.testing.assert_allclose(result.table.start_leg, chords.start_leg, rtol=1e-12)
    np.testing.assert_allclose(result.table.leg, chords.leg, rtol=1e-12)
