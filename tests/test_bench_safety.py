"""The bench's promises under misuse: a lock on --out, output inside the instance folder,
corrupt logs on --resume, size refusals, ``--solvers all``; signals with real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import alive_in_session, default_sigint, finish

from missionopt.allocation import allocator_names
from missionopt.bench import BenchOptions, generate_suite, run_bench
from missionopt.bench import runner as bench_runner
from missionopt.bench.runner import out_lock
from missionopt.cli import main

SRC = Path(__file__).resolve().parents[1] / "src"
PAPER_MC_10 = Path(__file__).resolve().parents[1] / "benchmarks/paper-mc/mc-6x10-s10-000.toml"
# PSO stopped only by its time limit: a run still in flight when the signal comes.
SLOW_PSO = "[bench.options.pso]\npopulation = 8\niterations = 1000000000\n"
IN_FLIGHT = "120"  # s: the in-flight runs' time limit, far beyond any wait below


def _instances(folder: Path, count: int = 1, manifest: str | None = None, **sizes) -> Path:
    sizes = {"uavs": 3, "targets": 2, **sizes}
    generate_suite(folder, count=count, seed=4, obstacles=1, coalitions=True, **sizes)
    if manifest is not None:
        (folder / "suite.toml").write_text(manifest)
    return folder


def _options(instances: Path, out: Path, **changes) -> BenchOptions:
    base = {"instances": instances, "solvers": ("negotiation", "welfare"), "time_limit": 30.0,
            "out": out, "progress": False}
    return BenchOptions(**{**base, **changes})


def _log_rows(out: Path) -> list[dict]:
    path = out / "results.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


# ---------------------------------------------------------------------------- the lock


def test_a_bench_on_a_busy_out_folder_is_refused_in_one_line(tmp_path, capsys):
    folder = _instances(tmp_path / "s")
    out = tmp_path / "out"
    run_bench(_options(folder, out))
    before = (out / "results.jsonl").read_text()
    with out_lock(out):
        with pytest.raises(ValueError, match="another missionopt bench is writing"):
            run_bench(_options(folder, out, resume=True))
        capsys.readouterr()
        assert main(["bench", "--instances", str(folder), "--out", str(out), "--resume",
                     "--solvers", "negotiation", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "another missionopt bench" in err
    assert (out / "results.jsonl").read_text() == before
    run_bench(_options(folder, out, resume=True))  # released: usable again


def test_out_folder_equal_to_the_instance_folder_keeps_working(tmp_path):
    folder = _instances(tmp_path / "s", count=2)
    first = run_bench(_options(folder, folder))
    assert (folder / "results.json").is_file()
    # results.json used to be read as a scenario: every later bench on the folder exited 2.
    again = run_bench(_options(folder, folder))
    assert len(again.rows) == len(first.rows) == 4
    assert {r["instance"] for r in again.rows} == {r["instance"] for r in first.rows}


# ---------------------------------------------------------------------------- resume


CORRUPTIONS = {
    "utility": lambda row: {**row, "utility": "12.5"},
    "runtime": lambda row: {k: v for k, v in row.items() if k != "runtime"},
    "instance": lambda row: {**row, "instance": [row["instance"]]},
    "feasible": lambda row: {**row, "feasible": "yes"},
    "seed": lambda row: {**row, "seed": -1},
    "status": lambda row: {**row, "status": "great"},
}


@pytest.mark.parametrize("field", sorted(CORRUPTIONS))
def test_a_corrupt_log_row_stops_resume_naming_file_line_and_field(tmp_path, capsys, field):
    folder = _instances(tmp_path / "s")
    out = tmp_path / "out"
    run_bench(_options(folder, out))
    path = out / "results.jsonl"
    lines = path.read_text().splitlines()
    lines[1] = json.dumps(CORRUPTIONS[field](json.loads(lines[1])))
    corrupt = "\n".join(lines) + "\n"
    path.write_text(corrupt)
    with pytest.raises(ValueError, match=rf"results\.jsonl: line 2: {field}: "):
        run_bench(_options(folder, out, resume=True))
    capsys.readouterr()
    code = main(["bench", "--instances", str(folder), "--out", str(out), "--resume",
                 "--solvers", "negotiation,welfare", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"line 2: {field}:" in err
    assert path.read_text() == corrupt  # refused before the log was rewritten


def test_only_a_torn_last_line_is_dropped_silently(tmp_path):
    folder = _instances(tmp_path / "s")
    out = tmp_path / "out"
    run_bench(_options(folder, out))
    path = out / "results.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(lines[0] + lines[1][:20])
    ran = []
    run_bench(_options(folder, out, resume=True), on_row=ran.append)
    assert len(ran) == 1
    path.write_text(lines[0][:20] + "\n" + lines[1])
    with pytest.raises(ValueError, match="line 1: not a JSON row"):
        run_bench(_options(folder, out, resume=True))


# ---------------------------------------------------------------------------- solvers, sizes


def test_too_large_for_a_solver_is_a_skipped_row_not_an_error(tmp_path):
    folder = _instances(tmp_path / "s", manifest="[bench.options.brute]\nmax_plans = 1\n")
    big = _instances(tmp_path / "big", uavs=3, targets=7)
    report = run_bench(_options(folder, tmp_path / "o1", solvers=("negotiation", "brute")))
    brute = next(r for r in report.rows if r["solver"] == "brute")
    # brute force's own joint-plan limit, found while running
    assert brute["status"] == "skipped" and "joint plans" in brute["message"]
    assert report.errors == 0
    report = run_bench(_options(big, tmp_path / "o2", solvers=("negotiation", "brute")))
    brute = next(r for r in report.rows if r["solver"] == "brute")
    # the documented limit, known before running
    assert brute["status"] == "skipped" and "too large for allocator 'brute'" in brute["message"]
    assert report.errors == 0 and brute["runtime"] is None


def test_solvers_all_runs_every_registered_allocator(tmp_path):
    folder = _instances(tmp_path / "s", manifest="[bench]\nsolvers = ['negotiation']\n")
    report = run_bench(_options(folder, tmp_path / "o", solvers=("all",)))
    assert sorted(r["solver"] for r in report.rows) == allocator_names()
    assert [r["solver"] for r in report.rows if r["status"] != "skipped"] == ["negotiation"]
    with pytest.raises(ValueError, match="stands alone"):
        run_bench(_options(folder, tmp_path / "o", solvers=("all", "milp")))


def test_skipped_runs_are_not_counted_as_runs_in_the_eta(tmp_path, monkeypatch):
    folder = _instances(tmp_path / "s", count=2, manifest="[bench]\nsolvers = ['negotiation']\n")
    calls = []
    real = bench_runner._progress

    def recording(runs, enabled):
        calls.append([s.solver for s in runs])
        return real(runs, enabled)

    monkeypatch.setattr(bench_runner, "_progress", recording)
    run_bench(_options(folder, tmp_path / "o"))
    # 2 instances x (negotiation run, welfare skipped): the bar counts the 2 runs only, so
    # the rate (and the ETA) is measured on real runs only.
    assert calls == [["negotiation", "negotiation"]]


# ---------------------------------------------------------------------------- real processes


def _missionopt(*argv: str) -> subprocess.Popen:
    """The CLI in a session of its own, as a terminal runs it (its pid is the group id)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get(
        "PYTHONPATH", "")])}
    if argv[0] == "solve":
        # Legs on demand are estimated in-process: the eager table is what --jobs spreads.
        env["MISSIONOPT_FAST_LEGS"] = "0"
    return subprocess.Popen([sys.executable, "-m", "missionopt", *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=default_sigint)


def _wait_until(condition, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.1)


def _bench_in_flight(tmp_path: Path, jobs: str, *extra: str) -> tuple[subprocess.Popen, Path]:
    """A bench whose negotiation rows are written while its PSO runs are still in flight."""
    folder = _instances(tmp_path / "s", count=2, manifest=SLOW_PSO)
    out = tmp_path / "out"
    process = _missionopt("bench", "--instances", str(folder), "--out", str(out), "--solvers",
                          "negotiation,pso", "--jobs", jobs, "--time-limit", IN_FLIGHT,
                          "--no-progress", *extra)
    try:
        # Runs go out in order (negotiation, pso per instance): once the negotiation rows
        # are in, every worker is busy with PSO (jobs 1: the first PSO run has begun).
        _wait_until(lambda: len(_log_rows(out)) >= (2 if jobs == "2" else 1))
    except BaseException:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        raise
    return process, out


def _finish(process: subprocess.Popen, timeout: float = 30.0) -> tuple[int, str]:
    return finish(process, timeout, "the process hung after the signal")


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")


@needs_proc
@pytest.mark.parametrize("how", ["ctrl-c", "ctrl-c twice", "sigterm"])
def test_signals_stop_a_two_job_bench_keeping_finished_rows_and_no_process(tmp_path, how):
    process, out = _bench_in_flight(tmp_path, "2")
    before = _log_rows(out)
    if how == "sigterm":
        os.kill(process.pid, signal.SIGTERM)  # kill PID: the parent only
    else:
        os.killpg(process.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole group
        if how == "ctrl-c twice":
            time.sleep(0.2)
            os.killpg(process.pid, signal.SIGINT)
    code, err = _finish(process)
    # Well before the in-flight runs' 120 s: they were stopped, not waited for.
    _wait_until(lambda: not alive_in_session(process.pid), timeout=10)
    rows = _log_rows(out)
    assert rows == before and [r["solver"] for r in rows] == ["negotiation"] * 2
    if how == "sigterm":
        assert code == 143 and "terminated" in err
    elif how == "ctrl-c":
        assert code == 130 and err.count("\n") == 1 and "2 of 4 runs finished now" in err
    else:
        assert code in (130, -signal.SIGINT)
    assert "Traceback" not in err


@needs_proc
def test_a_second_bench_on_the_same_out_folder_is_refused_while_the_first_runs(tmp_path):
    process, out = _bench_in_flight(tmp_path, "1")
    try:
        second = subprocess.run(
            [sys.executable, "-m", "missionopt", "bench", "--instances", str(tmp_path / "s"),
             "--out", str(out), "--solvers", "negotiation", "--resume", "--no-progress"],
            env={**os.environ, "PYTHONPATH": str(SRC)}, capture_output=True, text=True,
            timeout=120)
        assert second.returncode == 2 and second.stderr.count("\n") == 1
        assert "another missionopt bench is writing" in second.stderr
        assert len(_log_rows(out)) == 1  # the first bench's row survives, still appendable
    finally:
        os.kill(process.pid, signal.SIGTERM)
        _finish(process)


@needs_proc
@pytest.mark.parametrize("command", ["bench", "solve"])
def test_workers_do_not_outlive_a_killed_parent(tmp_path, command):
    if command == "bench":
        process, _ = _bench_in_flight(tmp_path, "2")
    else:
        process = _missionopt("solve", str(PAPER_MC_10), "--estimator", "ph-pso",
                              "--jobs", "2", "--planner", "none")
        _wait_until(lambda: len(alive_in_session(process.pid)) >= 3)
    os.kill(process.pid, signal.SIGKILL)
    _finish(process, timeout=60)
    _wait_until(lambda: not alive_in_session(process.pid), timeout=60)


@needs_proc
def test_ctrl_c_of_a_two_job_solve_is_one_line_and_leaves_no_process(tmp_path):
    process = _missionopt("solve", str(PAPER_MC_10), "--jobs", "2", "--planner", "none")
    _wait_until(lambda: len(alive_in_session(process.pid)) >= 3)  # workers are starting
    os.killpg(process.pid, signal.SIGINT)
    code, err = _finish(process)
    _wait_until(lambda: not alive_in_session(process.pid), timeout=10)
    # Workers used to print a KeyboardInterrupt traceback each.
    assert code == 130 and err == "missionopt: interrupted\n"


def _long_flight(path: Path, length: float = 40_000.0) -> Path:
    """A result document of two UAVs flying one straight ``length`` m leg each (800 s of
    flight: far longer to simulate than the tests below wait)."""
    from missionopt.geometry import PHPath, hermite

    paths = {}
    for uav, y in (("A", 0.0), ("B", 300.0)):
        leg = PHPath((hermite([0.0, y], 0.0, length, [length, 150.0], 0.0, length),))
        paths[uav] = {"legs": [{"target": "T1", "segments": leg.to_list(),
                                "length": leg.length(), "arrival_time": leg.length() / 50.0}],
                      "length": leg.length()}
    scenario = {"name": "long-flight",
                "region": {"bounds": [-1000.0, -1000.0, length + 1000.0, 1000.0]},
                "uavs": [{"id": uav, "position": [0.0, y], "heading": 0.0, "resources": [1],
                          "speed": 50.0, "min_turn_radius": 50.0}
                         for uav, y in (("A", 0.0), ("B", 300.0))],
                "targets": [{"id": "T1", "position": [length, 150.0], "requirement": [2],
                             "value": 1.0}]}
    path.write_text(json.dumps({"coalitions": {"T1": ["A", "B"]},
                                "sequences": {"A": ["T1"], "B": ["T1"]}, "paths": paths,
                                "scenario": scenario}))
    return path


@needs_proc
@pytest.mark.parametrize("how", ["sigterm", "sigkill"])
def test_follow_jobs_workers_stop_with_their_parent(tmp_path, how):
    process = _missionopt("follow", str(_long_flight(tmp_path / "long.json")), "--jobs", "2")
    _wait_until(lambda: len(alive_in_session(process.pid)) >= 3)  # both workers started
    time.sleep(1.0)  # flying
    os.kill(process.pid, signal.SIGTERM if how == "sigterm" else signal.SIGKILL)
    # The flights take minutes: a parent that waited for them would not end within this.
    code, err = _finish(process, timeout=20)
    _wait_until(lambda: not alive_in_session(process.pid), timeout=10)
    if how == "sigterm":
        assert code == 143 and err == "missionopt: terminated\n"
