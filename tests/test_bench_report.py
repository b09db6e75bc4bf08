"""The main job's honesty: --jobs auto, the plan's first line, a progress bar of runs, reports
rebuilt from the log (and written on interrupt), defaults in --help, the estimator, planner
and bound's method named, figures comparing solvers on the same instances."""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

import pytest

from missionopt.bench import BenchOptions, add_gaps, generate_suite, run_bench
from missionopt.bench import runner as bench_runner
from missionopt.bench.report import finalize, targets_figure
from missionopt.cli import build_parser, main
from missionopt.results import SolutionStatus, Termination

REPORT_FILES = ("report.html", "gaps.csv", "summary.txt", "results.csv", "results.json")


def _instances(folder: Path, count: int = 2, solvers: str = '"negotiation"') -> Path:
    generate_suite(folder, uavs=3, targets=2, count=count, seed=4, obstacles=1, coalitions=True)
    (folder / "suite.toml").write_text(f'[suite]\nname = "t"\n[bench]\nsolvers = [{solvers}]\n')
    return folder


def _options(instances: Path, out: Path, **changes) -> BenchOptions:
    base = {"instances": instances, "solvers": ("negotiation", "welfare"),
            "estimator": "straight", "planner": "none", "jobs": 1, "time_limit": 30.0,
            "out": out, "progress": False}
    return BenchOptions(**{**base, **changes})


def test_jobs_default_to_the_usable_cores_and_accept_auto(tmp_path, monkeypatch, capsys):
    parser = build_parser()
    assert parser.parse_args(["bench", "--instances", "x"]).jobs == "auto"
    assert parser.parse_args(["bench", "--instances", "x", "--jobs", "auto"]).jobs == "auto"
    assert parser.parse_args(["bench", "--instances", "x", "--jobs", "3"]).jobs == 3
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["bench", "--instances", "x", "--jobs", "0"])
    assert exit_info.value.code == 2 and "or auto" in capsys.readouterr().err
    seen = []

    def fake_run_bench(options, on_row=None, on_plan=None):
        seen.append(options.jobs)
        raise ValueError("stop here")

    monkeypatch.setattr("missionopt.bench.run_bench", fake_run_bench)
    assert main(["bench", "--instances", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert seen == [len(os.sched_getaffinity(0))]


def test_first_line_counts_the_runs_and_the_skipped_rows_apart(tmp_path, capsys):
    folder = _instances(tmp_path / "s")
    assert main(["bench", "--instances", str(folder), "--solvers", "negotiation,welfare",
                 "--out", str(tmp_path / "o"), "--jobs", "1", "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    # 2 instances x (negotiation run, welfare skipped: the manifest lists negotiation only)
    assert lines[0] == "bench: 2 runs to make, one at a time; 2 rows skipped without running"
    footer = next(line for line in lines if line.startswith("4 rows: "))
    assert footer.startswith("4 rows: 2 runs (2 run now in ") and " and 2 skipped;" in footer


def test_progress_counts_runs_only_and_weighs_the_eta_by_budget(tmp_path, monkeypatch):
    folder = _instances(tmp_path / "s")
    bars = []
    real = bench_runner._progress

    def recording(runs, enabled):
        bars.append(real(runs, enabled))
        return bars[-1]

    monkeypatch.setattr(bench_runner, "_progress", recording)
    run_bench(_options(folder, tmp_path / "o"))
    (bar,) = bars
    # The two skipped welfare rows are neither in the total nor counted as done.
    assert bar.total == 2 and bar.done == 2 and bar.pending_budget == 0.0
    assert bar.done_budget == 60.0
    # Half the budget done in 10 s: 10 s left, however many runs that budget holds.
    assert bench_runner.eta_seconds(10.0, 30.0, 30.0) == 10.0
    assert bench_runner.eta_seconds(10.0, 60.0, 30.0) == 5.0
    assert bench_runner.eta_seconds(10.0, 0.0, 30.0) is None


def _report_files(out: Path) -> dict[str, bytes]:
    files = {name: (out / name).read_bytes() for name in REPORT_FILES}
    files.update({f"figures/{p.name}": p.read_bytes() for p in (out / "figures").iterdir()})
    return files


def test_report_only_rebuilds_every_report_file_from_the_log(tmp_path, capsys):
    folder = _instances(tmp_path / "s", solvers='"negotiation", "milp"')
    out = tmp_path / "o"
    run_bench(_options(folder, out, solvers=("negotiation", "milp")))
    before = _report_files(out)
    for name in REPORT_FILES:
        (out / name).unlink()
    for figure in (out / "figures").iterdir():
        figure.unlink()
    assert main(["bench", "--report-only", "--out", str(out)]) == 0
    after = _report_files(out)
    assert set(after) == set(before) and "figures/gap-distribution.png" in after
    assert after["gaps.csv"] == before["gaps.csv"] and after["results.csv"] == before["results.csv"]
    assert "rebuilt from" in after["report.html"].decode()
    printed = capsys.readouterr().out
    assert printed == (out / "summary.txt").read_text() and "nothing run now" in printed


def _logged_row(**changes) -> dict:
    """A results.jsonl row as an earlier bench wrote it: statuses as strings."""
    row = {"suite": "t", "instance": "a", "solver": "milp", "seed": 0, "estimator": "straight",
           "planner": "none", "n_uavs": 2, "n_targets": 2, "run_seed": 1, "time_limit": 5.0,
           "status": "time_limit", "termination": "time_limit", "solution_status": "feasible",
           "solver_status": "time_limit", "feasible": True, "utility": 1.5,
           "planned_utility": None, "mission_time": 20.0, "runtime": 5.0, "estimate_time": 0.1,
           "solver_bound": 2.0, "message": "", "coalitions": {"T1": ["U1"]},
           "sequences": {"U1": ["T1"], "U2": []}}
    return {**row, **changes}


def test_an_earlier_log_is_read_back_with_typed_statuses(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    rows = [_logged_row(),
            _logged_row(instance="b", status="skipped", termination=None,
                        solution_status="none", solver_status="skipped", feasible=False,
                        utility=None, mission_time=None, runtime=None, coalitions=None,
                        sequences=None, message="suite does not list milp")]
    older = _logged_row(instance="c", status="optimal", solver_status="optimal")
    del older["termination"], older["solution_status"]  # from before these fields
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in [*rows, older])
    (out / "results.jsonl").write_text(text)
    report = bench_runner.report_only(out)
    by = {r["instance"]: r for r in report.rows}
    assert by["a"]["termination"] is Termination.TIME_LIMIT
    assert by["a"]["solution_status"] is SolutionStatus.FEASIBLE
    assert by["b"]["termination"] is None and by["b"]["solution_status"] is SolutionStatus.NONE
    assert "termination" not in by["c"] and by["c"]["status"] == "optimal"
    with open(out / "results.csv", newline="") as handle:
        written = {r["instance"]: r for r in csv.DictReader(handle)}
    assert (written["a"]["termination"], written["a"]["solution_status"]) == ("time_limit",
                                                                              "feasible")
    # Resuming rewrites the log from the typed rows: the same bytes.
    bench_runner.ResultLog(out / "results.jsonl", resume=True).close()
    assert (out / "results.jsonl").read_text() == text


@pytest.mark.parametrize("damage", ["missing", "not json", "bad field", "bad termination"])
def test_report_only_refuses_a_missing_or_malformed_log_in_one_line(tmp_path, capsys, damage):
    out = tmp_path / "o"
    out.mkdir()
    if damage == "not json":
        (out / "results.jsonl").write_text("{not json\n{}\n")
    elif damage == "bad field":
        (out / "results.jsonl").write_text('{"suite": 3}\n')
    elif damage == "bad termination":
        (out / "results.jsonl").write_text(json.dumps(_logged_row(termination="splendid")) + "\n")
    assert main(["bench", "--report-only", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(out / "results.jsonl") in err and "Traceback" not in err
    assert damage == "missing" or "line 1" in err
    assert damage != "bad termination" or "termination: must be one of optimal," in err
    assert not (out / "report.html").exists()


def test_an_interrupted_sweep_writes_the_report_of_the_rows_that_finished(tmp_path, capsys,
                                                                          monkeypatch):
    folder = _instances(tmp_path / "s", count=3)
    out = tmp_path / "o"
    real = bench_runner._serial

    def interrupted(specs):
        for n, row in enumerate(real(specs)):
            if n == 2:
                raise KeyboardInterrupt
            yield row

    monkeypatch.setattr(bench_runner, "_serial", interrupted)
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "gap-distribution.png").write_bytes(b"an earlier sweep's figure")
    assert main(["bench", "--instances", str(folder), "--solvers", "negotiation,welfare",
                 "--out", str(out), "--jobs", "1", "--no-progress"]) == 130
    err = capsys.readouterr().err
    # 3 skipped welfare rows are written first; they are not runs.
    assert "2 of 3 runs finished now" in err and "dropped" not in err
    assert err.count("\n") == 1 and str(out / "report.html") in err
    with open(out / "gaps.csv", newline="") as handle:
        gaps = list(csv.DictReader(handle))
    assert sorted(g["status"] for g in gaps) == ["feasible"] * 2 + ["skipped"] * 3
    assert "5 rows: 2 runs" in (out / "summary.txt").read_text()
    # No figures (drawing takes seconds), and none of an earlier sweep left beside the report.
    assert "--report-only adds the figures" in err and not list((out / "figures").iterdir())
    assert "Not drawn: the sweep was interrupted" in (out / "report.html").read_text()


def test_help_shows_every_default():
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, command in commands.choices.items():
        text = " ".join(command.format_help().split())
        for action in command._actions:
            default = action.default
            if not action.option_strings or default is None or default is False \
                    or default == [] or default == argparse.SUPPRESS:
                continue
            if f"(default: {default})" not in text and "(default: all of them)" not in text:
                missing.append(f"{name} {action.option_strings[0]}")
    assert missing == []
    bench = " ".join(commands.choices["bench"].format_help().split())
    assert "(default: auto)" in bench and "(default: straight)" in bench
    solve = " ".join(commands.choices["solve"].format_help().split())
    assert "(default: ph-pso)" in solve and "(default: cpso)" in solve


def _row(solver, instance, utility, n_targets=2, **extra):
    row = {"suite": "s", "instance": instance, "estimator": "straight", "planner": "none",
           "seed": 0, "n_uavs": 3, "n_targets": n_targets, "solver": solver,
           "status": "feasible", "termination": None, "solution_status": "feasible",
           "feasible": utility is not None, "utility": utility, "planned_utility": None,
           "solver_bound": None, "solver_status": "feasible",
           "mission_time": None if utility is None else 10.0, "runtime": 0.1,
           "estimate_time": 0.0, "run_seed": 1, "time_limit": 60.0, "message": "",
           "coalitions": {}, "sequences": {}}
    return {**row, **extra}


def test_summary_and_report_name_the_estimator_planner_and_the_bound_method(tmp_path):
    rows = [_row("negotiation", "i1", 8.0),
            _row("milp", "i1", 9.0, status="time_limit", solver_bound=12.0),
            _row("milp-cg", "i1", 9.5, status="time_limit", solver_bound=10.0)]
    options = BenchOptions(instances=tmp_path, solvers=("negotiation", "milp", "milp-cg"),
                           out=tmp_path)
    report = finalize(rows, None, options, tmp_path, ran=0, elapsed=0.0)
    assert {r["bound_solver"] for r in report.rows} == {"milp-cg"}
    text = report.summary_text()
    assert text.splitlines()[0].startswith("estimator straight, planner none:")
    assert "(by milp-cg)" in text
    page = (tmp_path / "report.html").read_text()
    assert "the MILP&#x27;s" not in page and "the MILP's" not in page
    assert "given by milp-cg" in page and "<td>10 (milp-cg)</td>" in page
    with open(tmp_path / "gaps.csv", newline="") as handle:
        assert {g["bound_solver"] for g in csv.DictReader(handle)} == {"milp-cg"}


def test_mean_figures_compare_solvers_on_the_instances_all_of_them_solved():
    # pso solved only i1, the instance with the highest utility: its mean over i1 alone
    # must not stand beside milp's mean over i1-i3 (it would sit above the optimum).
    rows = add_gaps([_row("milp", f"i{k}", u, m, status="optimal", solver_bound=u)
                     for m in (2, 3) for k, u in ((1, 10.0), (2, 4.0), (3, 4.0))]
                    + [_row("pso", f"i{k}", 10.0 if k == 1 else None, m)
                       for m in (2, 3) for k in (1, 2, 3)])
    figure = targets_figure(rows, "s")
    utility_axis = figure.axes[1]
    means = {line.get_label(): list(line.get_ydata()) for line in utility_axis.get_lines()}
    assert means == {"milp": [10.0, 10.0], "pso": [10.0, 10.0]}
    assert [t.get_text() for t in utility_axis.get_xticklabels()] == ["2\n1/3", "3\n1/3"]
    assert "every solver shown solved feasibly" in figure.get_suptitle()


def test_a_run_refused_while_running_counts_as_skipped_not_as_a_run(tmp_path):
    folder = tmp_path / "s"
    generate_suite(folder, uavs=3, targets=2, count=1, seed=4, obstacles=1, coalitions=True)
    (folder / "suite.toml").write_text("[bench.options.brute]\nmax_plans = 1\n")
    report = run_bench(_options(folder, tmp_path / "o", solvers=("negotiation", "brute")))
    assert [r["status"] for r in report.rows if r["solver"] == "brute"] == ["skipped"]
    assert report.ran == report.runs == 1
    assert report.footer().splitlines()[0].startswith(
        "2 rows: 1 runs (1 run now in ") and "0 from the log) and 1 skipped;" in report.footer()
