"""The bench harness: rows, gaps, determinism across jobs and Dask, resume, errors, files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import bench_plugins  # noqa: F401 - registers test-failing, which the suites' manifest lists
import pytest

from missionopt.bench import (
    CSV_COLUMNS,
    BenchOptions,
    add_gaps,
    discover,
    generate_suite,
    run_bench,
    run_seeds,
)
from missionopt.cli import main

TIMINGS = {"runtime", "estimate_time"}
SOLVERS = ("negotiation", "milp", "pso")
MANIFEST = """
[suite]
name = "{name}"
[bench]
solvers = ["negotiation", "milp", "pso", "test-failing"]
[bench.limits.milp]
max_targets = {milp_max}
[bench.options.pso]
population = 12
iterations = 15
"""


def _suite(root: Path, name: str = "tiny", milp_max: int = 4, count: int = 2) -> Path:
    folder = root / name
    generate_suite(folder, uavs=3, targets=2, count=count, seed=4, obstacles=1, coalitions=True)
    (folder / "suite.toml").write_text(MANIFEST.format(name=name, milp_max=milp_max))
    return folder


def _options(instances: Path, out: Path, **changes) -> BenchOptions:
    base = {"instances": instances, "solvers": SOLVERS, "estimator": "straight",
            "planner": "none", "seeds": 1, "jobs": 1, "scheduler": None, "time_limit": 30.0,
            "out": out, "resume": False, "root_seed": 3, "progress": False}
    return BenchOptions(**{**base, **changes})


def _timeless(rows):
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("suites")
    folder = _suite(root)
    report = run_bench(_options(folder, root / "out1"))
    return folder, root, report


def test_rows_gaps_and_files(tiny):
    _, root, report = tiny
    assert report.errors == 0
    rows = report.rows
    assert len(rows) == 2 * len(SOLVERS)
    assert {(r["instance"], r["solver"]) for r in rows} == {
        (f"cf-3x2-s4-00{k}.toml", s) for k in range(2) for s in SOLVERS}
    for row in rows:
        assert row["suite"] == "tiny" and row["seed"] == 0
        assert row["status"] in ("optimal", "time_limit", "feasible", "infeasible")
        if row["feasible"]:
            assert row["utility"] is not None and row["mission_time"] > 0
            assert row["bound"] >= row["utility"] - 1e-6 * max(1.0, abs(row["bound"]))
            assert row["gap"] >= -1e-6
        else:
            assert row["utility"] is None and row["gap"] is None
        if row["solver"] == "milp":
            assert row["status"] == "optimal" and row["gap_kind"] == "optimal"
            assert abs(row["gap"]) <= 1e-6 and row["best"]
    with open(root / "out1" / "results.csv", newline="") as handle:
        reader = csv.DictReader(handle)
        assert set(CSV_COLUMNS) <= set(reader.fieldnames or ())
        assert len(list(reader)) == len(rows)
    document = json.loads((root / "out1" / "results.json").read_text())
    assert len(document["rows"]) == len(rows) and document["summary"]
    lines = (root / "out1" / "results.jsonl").read_text().splitlines()
    assert len(lines) == len(rows)
    assert (root / "out1" / "figures" / "gap-distribution.png").stat().st_size > 1000
    text = report.summary_text()
    assert "tiny" in text and "3x2" in text and "milp" in text


def test_jobs_two_gives_the_same_rows(tiny, tmp_path):
    folder, _, report = tiny
    pooled = run_bench(_options(folder, tmp_path / "out2", jobs=2))
    assert _timeless(pooled.rows) == _timeless(report.rows)


def test_seeds_depend_on_run_identity_only():
    a = run_seeds(3, "tiny", "x.toml", "pso", 0)
    assert a == run_seeds(3, "tiny", "x.toml", "pso", 0)
    assert a[0] != run_seeds(3, "tiny", "x.toml", "negotiation", 0)[0]
    # The estimator's seed is shared by every solver of the same instance and seed index.
    assert a[1] == run_seeds(3, "tiny", "x.toml", "negotiation", 0)[1]
    assert a[1] != run_seeds(3, "tiny", "x.toml", "pso", 1)[1]
    assert a != run_seeds(4, "tiny", "x.toml", "pso", 0)


def test_resume_skips_done_runs_and_survives_a_torn_line(tiny, tmp_path):
    folder, _, report = tiny
    out = tmp_path / "out3"
    out.mkdir()
    lines = (tiny[1] / "out1" / "results.jsonl").read_text().splitlines(keepends=True)
    # A crash: three rows finished, the fourth was being written.
    (out / "results.jsonl").write_text("".join(lines[:3]) + lines[3][: len(lines[3]) // 2])
    ran = []
    resumed = run_bench(_options(folder, out, resume=True), on_row=ran.append)
    assert len(ran) == len(lines) - 3
    assert _timeless(resumed.rows) == _timeless(report.rows)
    assert len((out / "results.jsonl").read_text().splitlines()) == len(lines)
    again = []
    run_bench(_options(folder, out, resume=True), on_row=again.append)
    assert again == []
    fresh = []
    run_bench(_options(folder, out), on_row=fresh.append)  # without --resume: start over
    assert len(fresh) == len(lines)


def test_errored_solver_is_a_row_and_a_nonzero_exit(tiny, tmp_path, capsys):
    folder, _, _ = tiny
    report = run_bench(_options(folder, tmp_path / "out4", solvers=("negotiation",
                                                                    "test-failing"),
                                jobs=2, plugins=("bench_plugins",)))
    failed = [r for r in report.rows if r["solver"] == "test-failing"]
    assert report.errors == 2 and len(failed) == 2
    assert all(r["status"] == "error" and "deliberate failure" in r["message"] for r in failed)
    assert all(r["feasible"] for r in report.rows if r["solver"] == "negotiation")
    # Registered in this process only (no --plugin): workers of --jobs auto would not see it.
    code = main(["bench", "--instances", str(folder), "--solvers", "negotiation,test-failing",
                 "--out", str(tmp_path / "out5"), "--no-progress", "--jobs", "1"])
    assert code != 0
    assert "deliberate failure" in capsys.readouterr().out
    # Errored runs are not "done": resume runs them again.
    ran = []
    run_bench(_options(folder, tmp_path / "out5", solvers=("negotiation", "test-failing"),
                       resume=True), on_row=ran.append)
    assert sorted(r["solver"] for r in ran) == ["test-failing"] * 2


def test_limits_and_suite_solvers_give_skipped_rows(tmp_path):
    folder = _suite(tmp_path, name="limited", milp_max=1, count=1)
    report = run_bench(_options(folder, tmp_path / "out", solvers=("negotiation", "milp",
                                                                   "welfare")))
    status = {r["solver"]: r for r in report.rows}
    assert status["milp"]["status"] == "skipped" and "limit" in status["milp"]["message"]
    assert status["welfare"]["status"] == "skipped"  # not listed in the suite's solvers
    assert status["negotiation"]["feasible"] and status["negotiation"]["gap"] is None
    assert report.errors == 0 and report.skipped == 2


def test_discovery_of_files_folders_and_trees(tmp_path):
    _suite(tmp_path / "tree", name="a", count=1)
    _suite(tmp_path / "tree" / "deeper", name="b", count=1)
    assert sorted(s.name for s in discover(tmp_path / "tree")) == ["a", "b"]
    (one,) = discover(next((tmp_path / "tree" / "a").glob("cf-*.toml")))
    assert one.name == "a" and len(one.instances) == 1 and one.limits["milp"]["max_targets"] == 4
    loose = tmp_path / "loose"
    generate_suite(loose, uavs=2, targets=2, count=2, seed=1, coalitions=True)
    (suite,) = discover(loose)
    assert suite.name == "loose" and len(suite.instances) == 2 and suite.solvers is None
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no scenario files"):
        discover(tmp_path / "empty")


def test_a_suite_with_sweep_false_runs_only_when_named(tmp_path):
    def long_suite(root: Path, name: str) -> Path:
        folder = _suite(root, name=name, count=1)
        manifest = folder / "suite.toml"
        manifest.write_text(manifest.read_text().replace("[suite]\n", "[suite]\nsweep = false\n"))
        return folder

    _suite(tmp_path / "tree", name="a", count=1)
    long = long_suite(tmp_path / "tree", "long")
    assert [s.name for s in discover(tmp_path / "tree")] == ["a"]
    assert [s.name for s in discover(long)] == ["long"]
    assert [s.name for s in discover(next(long.glob("cf-*.toml")))] == ["long"]
    long_suite(tmp_path / "only", "long")
    with pytest.raises(ValueError, match="sweep = false"):
        discover(tmp_path / "only")
    (long / "suite.toml").write_text("[suite]\nsweep = 'no'\n")
    with pytest.raises(ValueError, match=r"suite\.sweep: must be true or false"):
        discover(long)


def test_bad_input_is_a_value_error(tmp_path):
    folder = _suite(tmp_path, count=1)
    with pytest.raises(ValueError, match="unknown allocator"):
        run_bench(_options(folder, tmp_path / "o", solvers=("no-such-solver",)))
    with pytest.raises(ValueError, match="planner"):
        run_bench(_options(folder, tmp_path / "o", planner="warp"))
    with pytest.raises(ValueError, match="unknown estimator"):
        run_bench(_options(folder, tmp_path / "o", estimator="warp"))
    (tmp_path / "a-file").write_text("")
    with pytest.raises(ValueError, match="cannot create the output folder"):
        run_bench(_options(folder, tmp_path / "a-file" / "o"))
    with pytest.raises(ValueError, match="no such file"):
        run_bench(_options(tmp_path / "missing", tmp_path / "o"))
    (folder / "suite.toml").write_text("[bench.limits.milp]\nmax_targets = -1\n")
    with pytest.raises(ValueError, match="max_targets"):
        discover(folder)
    (folder / "suite.toml").write_text("[suite]\nnmae = 'typo'\n")
    with pytest.raises(ValueError, match=r"suite\.nmae: unknown key"):
        discover(folder)
    (folder / "suite.toml").write_text("[suite]\ndescription = 3\n")
    with pytest.raises(ValueError, match=r"suite\.description: must be a string"):
        discover(folder)
    assert main(["bench", "--instances", str(folder), "--out", str(tmp_path / "o")]) == 2


def test_bound_gaps_are_labelled():
    base = {"suite": "s", "instance": "i", "estimator": "straight", "planner": "none",
            "seed": 0, "feasible": True, "n_uavs": 2, "n_targets": 3}
    rows = add_gaps([
        {**base, "solver": "milp", "status": "time_limit", "utility": 8.0, "solver_bound": 10.0},
        {**base, "solver": "negotiation", "status": "feasible", "utility": 9.0,
         "solver_bound": None},
        {**base, "solver": "pso", "status": "infeasible", "feasible": False, "utility": None,
         "solver_bound": None},
    ])
    by = {r["solver"]: r for r in rows}
    assert by["milp"]["gap"] == pytest.approx(0.2) and by["milp"]["gap_kind"] == "bound"
    assert by["negotiation"]["gap"] == pytest.approx(0.1) and by["negotiation"]["best"]
    assert not by["milp"]["best"]
    assert by["pso"]["gap"] is None and by["pso"]["best"] is None


def test_dask_local_cluster_gives_the_same_rows(tiny, tmp_path):
    distributed = pytest.importorskip("distributed")
    folder, _, report = tiny
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        result = run_bench(_options(folder, tmp_path / "dask",
                                    scheduler=cluster.scheduler_address))
    assert _timeless(result.rows) == _timeless(report.rows)
    assert len((tmp_path / "dask" / "results.jsonl").read_text().splitlines()) == len(
        report.rows)


def test_an_unreachable_scheduler_leaves_the_results_log_alone(tiny, tmp_path, monkeypatch):
    # The log was emptied before the scheduler was tried: a typo in --scheduler lost it.
    from missionopt.bench import runner

    folder, _, _ = tiny
    out = tmp_path / "kept"
    run_bench(_options(folder, out))
    before = (out / "results.jsonl").read_text()
    assert before

    def unreachable(address):
        raise ValueError(f"cannot reach the Dask scheduler at {address}")

    monkeypatch.setattr(runner, "dask_client", unreachable)
    with pytest.raises(ValueError, match="cannot reach"):
        run_bench(_options(folder, out, scheduler="tcp://127.0.0.1:9"))
    assert (out / "results.jsonl").read_text() == before


def test_rows_keep_the_plan(tiny):
    _, root, report = tiny
    for row in report.rows:
        coalitions, sequences = row["coalitions"], row["sequences"]
        assert set(sequences) == {"U1", "U2", "U3"}
        flown = {t for seq in sequences.values() for t in seq}
        assert flown == set(coalitions)
        assert all(t in sequences[u] for t, members in coalitions.items() for u in members)
        if row["feasible"]:
            assert set(coalitions) == {"T1", "T2"}  # serve_all: every target is served
    logged = [json.loads(line) for line in (root / "out1" / "results.jsonl").open()]
    assert {json.dumps(r["coalitions"], sort_keys=True) for r in logged} == {
        json.dumps(r["coalitions"], sort_keys=True) for r in report.rows}


def test_gaps_csv_report_html_and_summary_are_written(tiny, tmp_path, capsys):
    folder, _, _ = tiny
    out = tmp_path / "o"
    assert main(["bench", "--instances", str(folder), "--solvers", "negotiation,milp",
                 "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    first, rest = printed.split("\n", 1)
    assert first.startswith("bench: 4 runs to make, ")  # the plan's line, then the summary
    assert (out / "summary.txt").read_text() == rest
    with open(out / "gaps.csv", newline="") as handle:
        gaps = list(csv.DictReader(handle))
    assert {(g["instance"], g["solver"]) for g in gaps} == {
        (f"cf-3x2-s4-00{k}.toml", s) for k in range(2) for s in ("negotiation", "milp")}
    assert len(gaps) == 4 and {g["gap_kind"] for g in gaps} == {"optimal"}
    assert all(float(g["bound"]) >= float(g["utility"]) - 1e-6 for g in gaps)
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 1  # the gap figure, embedded
    assert "http" not in page and "<link" not in page and "<script" not in page
    assert "Summary per suite and size" in page and "Gap per instance" in page
    assert all(f"cf-3x2-s4-00{k}.toml" in page for k in range(2))


def test_a_bad_file_in_a_bench_folder_gives_error_rows_and_exit_2(tmp_path, capsys):
    folder = tmp_path / "loose"
    generate_suite(folder, uavs=2, targets=2, count=2, seed=1, coalitions=True)
    (folder / "broken.toml").write_text("[[uavs]]\nid = 3\n")
    report = run_bench(_options(folder, tmp_path / "o", solvers=("negotiation",)))
    bad = [r for r in report.rows if r["instance"] == "broken.toml"]
    assert len(bad) == 1 and bad[0]["status"] == "error" and "broken.toml" in bad[0]["message"]
    assert sum(r["feasible"] for r in report.rows) == 2
    assert report.bad_instances == [bad[0]["message"]]
    capsys.readouterr()
    code = main(["bench", "--instances", str(folder), "--solvers", "negotiation",
                 "--out", str(tmp_path / "o2"), "--no-progress"])
    assert code == 2 and "bad instance: " in capsys.readouterr().out


def _row(solver, n_uavs, n_targets, utility, **extra):
    base = {"suite": "s", "instance": f"i{n_uavs}{n_targets}", "estimator": "straight",
            "planner": "none", "seed": 0, "n_uavs": n_uavs, "n_targets": n_targets,
            "solver": solver, "status": "feasible", "feasible": utility is not None,
            "utility": utility, "planned_utility": None, "solver_bound": None,
            "mission_time": None if utility is None else 10.0, "runtime": 0.1,
            "message": ""}
    return {**base, **extra}


def test_figures_facet_by_fleet_keep_overlapping_solvers_and_count_infeasible():
    from missionopt.bench.report import plot_gap_distribution, targets_figure

    rows = add_gaps([
        _row(solver, n, m, 5.0 if solver != "pso" or m == 2 else None,
             **({"status": "optimal", "solver_bound": 5.0} if solver == "milp" else {}))
        for n in (3, 4) for m in (2, 3) for solver in ("milp", "negotiation", "pso")])
    figure = targets_figure(rows, "s")
    axes = figure.axes
    assert [ax.get_title() for ax in axes[:2]] == ["3 UAVs", "4 UAVs"]  # one column per fleet
    for ax in axes:
        assert list(ax.get_xticks()) == [2, 3]  # whole target counts only
        lines = ax.get_lines()
        # milp and negotiation coincide (utility 5 everywhere): both drawn, apart.
        assert len(lines) == 3 and len({tuple(line.get_xdata()) for line in lines}) == 3
        assert len({line.get_marker() for line in lines}) == 3
    (legend,) = figure.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "milp: 4/4 feasible", "negotiation: 4/4 feasible", "pso: 2/4 feasible"]
    rows[0].update(gap_kind="bound")
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    plot_gap_distribution(rows, ax)
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels[2] == "pso\n2 gaps\n2 infeasible"
    milp_points = [c for c in ax.collections if len(c.get_offsets()) and
                   abs(c.get_offsets()[0][0] - 1) < 0.5]
    # proven gaps filled, the bound gap hollow
    assert sorted(len(c.get_offsets()) for c in milp_points) == [1, 3]
    assert any(len(c.get_facecolors()) == 0 for c in milp_points)


BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_default_solvers_run_the_exact_method_at_every_paper_mc_size():
    """Issue 19: a bare ``bench --instances benchmarks/paper-mc`` certifies gaps at every size,
    and in the default sweep milp-cg runs only where a manifest names it."""
    from missionopt.bench.runner import plan_runs
    from missionopt.cli import build_parser

    args = build_parser().parse_args(["bench", "--instances", "x"])
    assert args.solvers is None  # the CLI's default is BenchOptions'
    specs = plan_runs(discover(BENCHMARKS / "paper-mc"),
                      BenchOptions(instances=BENCHMARKS / "paper-mc"))
    exact = [s for s in specs if s.solver == "milp-cg"]
    assert {s.n_targets for s in exact} == {10, 15, 20, 25, 30}
    assert len(exact) == 10 and all(s.skip is None for s in exact)
    sweep = plan_runs(discover(BENCHMARKS), BenchOptions(instances=BENCHMARKS))
    assert {s.suite for s in sweep if s.solver == "milp-cg" and s.skip is None} == {
        "paper-mc", "constrained"}


def test_a_malformed_scheduler_address_names_the_flag() -> None:
    # distributed's own message ("missing port number in address 'host'") named no flag.
    from missionopt.bench import runner

    with pytest.raises(ValueError, match=r"^--scheduler host: .*port"):
        runner.dask_client("host")


def _stopped_without_plan(termination):
    from missionopt.allocation import Allocation, AllocatorResult
    from missionopt.results import SolutionStatus

    def allocator(problem, *, seed=None, budget=None):
        return AllocatorResult(Allocation.empty(problem), "stopped", termination=termination,
                               solution_status=SolutionStatus.NONE, seed=seed,
                               message="stopped without a plan")

    return allocator


@pytest.mark.parametrize(("termination", "short", "status"), [
    ("error", False, "error"),          # as a MILP whose solver stops without a plan
    ("time_limit", True, "infeasible"),  # out of time, but provably short of resources
    ("time_limit", False, "time_limit")])
def test_solve_and_a_bench_row_agree_without_a_planner(
        tmp_path: Path, registrations: None, termination: str, short: bool, status: str) -> None:
    import tomllib

    from missionopt.allocation import register_allocator
    from missionopt.bench.runner import RunSpec, execute
    from missionopt.pipeline import SolveOptions, plan
    from missionopt.results import Termination
    from missionopt.scenario import load_scenario, save_scenario, scenario_from_dict

    doc = tomllib.loads((Path(__file__).resolve().parents[1] / "models" / "paper_5_2.toml"
                         ).read_text())
    if short:
        doc["targets"][0]["requirement"] = [40, 4]  # more than all UAVs carry
    path = tmp_path / "case.toml"
    save_scenario(scenario_from_dict(doc, "case.toml"), path)
    register_allocator("t-stopped", _stopped_without_plan(Termination(termination)))
    scenario = load_scenario(path)
    mission = plan(scenario, SolveOptions(estimator="straight", allocator="t-stopped",
                                          planner="none", time_limit=60.0)).to_json()
    row = execute(RunSpec(suite="s", instance="case", path=str(path),
                          n_uavs=len(scenario.uavs), n_targets=len(scenario.targets),
                          solver="t-stopped", seed=0, run_seed=0, estimator_seed=0,
                          estimator="straight", planner="none", time_limit=60.0))
    assert (mission["status"], mission["termination"]) == (status, termination)
    assert (row["status"], str(row["termination"])) == (status, termination)
    assert row["feasible"] is mission["feasible"] is False
