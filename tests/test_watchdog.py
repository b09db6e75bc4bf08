"""The watchdog: a solver that ignores its time limit is stopped at its cap, in solve,
simulate and bench (``--jobs 1`` and ``--jobs 2``); signals stop bench --jobs 1 while HiGHS
runs, with no row for the interrupted run. Real processes, generous waits, no timings."""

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

from missionopt.bench import generate_suite
from missionopt.interrupts import check, handled

ROOT = Path(__file__).resolve().parents[1]
MODEL = str(ROOT / "models" / "paper_5_1.toml")
DYNAMIC = str(ROOT / "models" / "paper_5_1_dynamic.toml")
needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")


def _missionopt(*argv: str) -> subprocess.Popen:
    path = os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests"),
                            os.environ.get("PYTHONPATH", "")])
    return subprocess.Popen([sys.executable, "-m", "missionopt", *argv],
                            env={**os.environ, "PYTHONPATH": path}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=default_sigint)


def _finish(process: subprocess.Popen, timeout: float = 120.0) -> tuple[int, str]:
    return finish(process, timeout, "still running long past the watchdog's cap")


def _none_left(session: int) -> bool:
    """No process of ``session`` outlives it for long (the resource tracker exits once the
    last process holding it has)."""
    deadline = time.monotonic() + 20
    while alive_in_session(session):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def _rows(out: Path) -> list[dict]:
    path = out / "results.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


@pytest.mark.parametrize("solver", ["test-sleepy", "test-stuck"])
def test_solve_stops_an_allocator_past_its_cap_in_one_line(solver: str) -> None:
    process = _missionopt("solve", MODEL, "--plugin", "watchdog_plugins", "--allocator",
                          solver, "--estimator", "straight", "--planner", "none",
                          "--time-limit", "0.5")
    code, err = _finish(process)
    assert code == 1 and err.count("\n") == 1, err
    assert err.startswith(f"missionopt: solver fault: allocator '{solver}' (module "
                          "watchdog_plugins) ran past its time limit")
    assert "Traceback" not in err


def test_simulate_stops_an_allocator_past_its_cap_in_one_line() -> None:
    process = _missionopt("simulate", DYNAMIC, "--plugin", "watchdog_plugins", "--allocator",
                          "test-spinner", "--estimator", "straight", "--time-limit", "0.5")
    code, err = _finish(process)
    assert code == 1 and err.count("\n") == 1 and "'test-spinner'" in err, err


@needs_proc
# Each overrun is killed at its cap (about 11 s), so each kind runs once: the one stuck in
# native code, the hardest to stop, alone with --jobs 1; the sleeping and the spinning one at
# once with --jobs 2 (two workers killed while both run).
@pytest.mark.parametrize(("jobs", "overrunning"), [
    ("1", ("test-stuck",)), ("2", ("test-sleepy", "test-spinner"))])
def test_bench_records_an_overrunning_plugin_as_time_limit_and_moves_on(
        tmp_path: Path, jobs: str, overrunning: tuple[str, ...]) -> None:
    out = tmp_path / "out"
    process = _missionopt("bench", "--instances", MODEL, "--plugin", "watchdog_plugins",
                          "--solvers", ",".join((*overrunning, "negotiation")),
                          "--time-limit", "0.5", "--jobs", jobs, "--out", str(out),
                          "--no-progress")
    code, err = _finish(process, timeout=180)
    assert code == 0, err
    rows = {r["solver"]: r for r in _rows(out)}
    for solver in overrunning:
        row = rows[solver]
        assert (row["status"], row["termination"]) == ("time_limit", "time_limit"), row
        assert not row["feasible"] and row["coalitions"] is None
        assert "ran past its time limit" in row["message"]
    assert rows["negotiation"]["status"] == "feasible"
    assert _none_left(process.pid)


@needs_proc
@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_highs_with_jobs_1_stops_the_bench_without_an_error_row(
        tmp_path: Path, how: int) -> None:
    folder = tmp_path / "suite"
    generate_suite(folder, uavs=6, targets=25, count=2, seed=0)
    out = tmp_path / "out"
    process = _missionopt("bench", "--instances", str(folder), "--solvers", "negotiation,milp",
                          "--jobs", "1", "--time-limit", "120", "--out", str(out),
                          "--no-progress")
    deadline = time.monotonic() + 120
    while not _rows(out):  # the first negotiation row: the first MILP has begun
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.1)
    time.sleep(8)  # its model built, HiGHS is searching (120 s limit)
    os.kill(process.pid, how)
    code, err = _finish(process, timeout=20)
    assert code == 128 + how, err
    assert [r["solver"] for r in _rows(out)] == ["negotiation"]  # no error row for the MILP
    assert "Traceback" not in err and err.count("\n") == 1
    assert _none_left(process.pid)


def test_an_interrupt_swallowed_by_native_code_is_raised_again() -> None:
    with handled():
        try:  # as HiGHS's callbacks do: catch it and report an error instead
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
        except KeyboardInterrupt:
            pass
        with pytest.raises(KeyboardInterrupt):
            check()
    check()  # outside the command, nothing is raised again


def test_a_run_planning_paths_after_its_allocator_is_not_killed_at_the_allocators_cap() -> None:
    from watchdog_plugins import Run, slow_after_allocation

    from missionopt.bench.watched import run_watched

    overruns: list[str] = []
    rows = list(run_watched([Run("slow-after", 1.0)], 1, slow_after_allocation,
                            lambda spec, seconds: overruns.append(spec.key),
                            lambda spec, attempts: None, 0))
    assert not overruns, "killed within the run's cap"
    assert rows == [{"key": "slow-after", "status": "feasible"}]
