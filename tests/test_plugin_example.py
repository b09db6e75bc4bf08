"""The worked plugin package of docs/extending.md (examples/greedy-eta-plugin), pip-installed
and run through `missionopt solve` and `missionopt bench --jobs 2`; `--plugin` modules and
user scripts without a `__main__` guard."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "models" / "paper_5_1.toml"
INSTANCES = ("cf-3x2-s32-000.toml", "cf-4x2-s42-001.toml")


def _run(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=900)


def _env(*paths: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([*map(str, paths), *sys.path])
    return env


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The example package installed into a folder of its own (added to PYTHONPATH)."""
    target = tmp_path_factory.mktemp("site")
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target",
         str(target), str(ROOT / "examples" / "greedy-eta-plugin")],
        capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    return target


@pytest.fixture
def suite(tmp_path: Path) -> Path:
    folder = tmp_path / "suite"
    folder.mkdir()
    for name in INSTANCES:
        shutil.copy(ROOT / "benchmarks" / "small" / name, folder / name)
    return folder


def test_entry_point_solvers_run_from_solve(site: Path, tmp_path: Path) -> None:
    out = tmp_path / "result.json"
    done = _run(["-m", "missionopt", "solve", str(PAPER), "--allocator", "greedy-eta",
                 "--estimator", "detour", "--option", "detour.factor=1.1", "--option",
                 "order=index", "--planner", "none", "--json", str(out)], _env(site), tmp_path)
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    assert doc["solver"]["allocator"] == "greedy-eta"
    assert doc["solver"]["estimator"] == "detour"
    assert doc["feasible"] and doc["utility"] is not None
    assert (doc["termination"], doc["solution_status"]) == ("optimal", "feasible")


def test_entry_point_option_is_validated(site: Path, tmp_path: Path) -> None:
    done = _run(["-m", "missionopt", "solve", str(PAPER), "--allocator", "greedy-eta",
                 "--estimator", "straight", "--planner", "none", "--option", "order=bogus"],
                _env(site), tmp_path)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "must be one of value, index" in done.stderr


def test_entry_point_allocator_runs_in_bench_workers(site: Path, suite: Path,
                                                     tmp_path: Path) -> None:
    out = tmp_path / "bench"
    done = _run(["-m", "missionopt", "bench", "--instances", str(suite), "--solvers",
                 "greedy-eta,negotiation", "--jobs", "2", "--out", str(out), "--no-progress",
                 "--option", "greedy-eta.order=index"], _env(site), tmp_path)
    assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    mine = [r for r in rows if r["solver"] == "greedy-eta"]
    assert len(mine) == len(INSTANCES)
    assert all(r["status"] == "feasible" and r["utility"] is not None for r in mine), mine
    assert all(r["solution_status"] == "feasible" for r in mine)


USER_MODULE = '''
from missionopt import (AllocatorResult, Allocation, SolutionStatus, Termination,
                        register_allocator)


@register_allocator("serve-nothing", options=[])
def serve_nothing(problem, *, seed=None, budget=None, feedback=None):
    return AllocatorResult(Allocation.empty(problem), "serve-nothing",
                           termination=Termination.OPTIMAL,
                           solution_status=SolutionStatus.FEASIBLE, seed=seed)
'''

UNGUARDED_SCRIPT = '''
from pathlib import Path
from missionopt import BenchOptions, run_bench

report = run_bench(BenchOptions(instances=Path({suite!r}), solvers=("serve-nothing",),
                                jobs=2, out=Path("out"), progress=False,
                                plugins=("user_allocators",)))
print("rows", len(report.rows), "errors", report.errors)
'''


def test_plugin_module_in_an_unguarded_script_with_jobs(suite: Path, tmp_path: Path) -> None:
    (tmp_path / "user_allocators.py").write_text(USER_MODULE)
    (tmp_path / "script.py").write_text(UNGUARDED_SCRIPT.format(suite=str(suite)))
    done = _run(["script.py"], _env(tmp_path), tmp_path)
    assert done.returncode == 0, done.stderr
    assert f"rows {len(INSTANCES)} errors 0" in done.stdout
    # The same module named on the command line.
    done = _run(["-m", "missionopt", "bench", "--instances", str(suite), "--solvers",
                 "serve-nothing", "--jobs", "2", "--out", str(tmp_path / "cli"),
                 "--no-progress", "--plugin", "user_allocators"], _env(tmp_path), tmp_path)
    assert done.returncode == 0, done.stderr


def test_allocator_defined_in_the_main_script_is_refused_with_jobs(suite: Path,
                                                                   tmp_path: Path) -> None:
    script = USER_MODULE + UNGUARDED_SCRIPT.format(suite=str(suite)).replace(
        'plugins=("user_allocators",)', "")
    (tmp_path / "script.py").write_text(script)
    done = _run(["script.py"], _env(tmp_path), tmp_path)
    assert done.returncode == 1
    assert "'serve-nothing' is defined in the main script" in done.stderr
