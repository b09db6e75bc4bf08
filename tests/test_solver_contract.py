"""The solver contract at missionopt's edge: what a solver returns is checked, a fault is the
solver's (one line, exit 1), plugins cannot silently take over built-in names or exit the
process, every refused option value is bad input, and comms tables, manifests and the
Python API refuse what they cannot use up front."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from missionopt.allocation import AllocationProblem, allocate
from missionopt.allocation.negotiation_dist import negotiation_dist
from missionopt.cli import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, main
from missionopt.dynamic import simulate_mission
from missionopt.faults import SolverFault
from missionopt.limits import SizeLimitError
from missionopt.paths import get_estimator, get_planner
from missionopt.pipeline import SolveOptions, plan
from missionopt.registry import ALLOCATORS, REGISTRIES, OptionValueError, load_plugin
from missionopt.results import Termination
from missionopt.scenario import Comms, load_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "models" / "paper_5_1.toml"
FAST = ["--estimator", "straight", "--planner", "none"]

FAULTY = '''
import math
from missionopt.allocation import Allocation, AllocatorResult, allocate, register_allocator
from missionopt.paths import LegEstimate, register_estimator, register_planner
from missionopt.results import SolutionStatus, Termination

FOUND = {"termination": Termination.OPTIMAL, "solution_status": SolutionStatus.FEASIBLE}


def empty_sequences(problem):
    return tuple(() for _ in range(problem.n_uavs))


@register_allocator("fault-index")
def wrong_index(problem, **_):
    sequences = ((7,), *empty_sequences(problem)[1:])
    return AllocatorResult(Allocation({7: (0,)}, sequences, {}), "fault-index", **FOUND)


@register_allocator("fault-none")
def returns_none(problem, **_):
    return None


@register_allocator("fault-status")
def plain_strings(problem, **_):
    plan = allocate(problem, "negotiation").allocation
    return AllocatorResult(plan, "fault-status", termination="optimal",
                           solution_status="feasible")


@register_allocator("fault-claim")
def plain_claim(problem, **_):
    plan = allocate(problem, "negotiation").allocation
    return AllocatorResult(plan, "fault-claim", termination=Termination.OPTIMAL,
                           solution_status="feasible")


@register_allocator("fault-bound")
def nan_bound(problem, **_):
    result = allocate(problem, "negotiation")
    result.bound = math.nan
    return result


@register_allocator("fault-twice")
def two_places(problem, **_):
    result = allocate(problem, "negotiation")
    plan = result.allocation
    j = next(iter(plan.coalitions))
    return AllocatorResult(Allocation(plan.coalitions, ((j, j), *plan.sequences[1:]),
                                      plan.consumption), "fault-twice", **FOUND)


@register_allocator("fault-exit")
def exits(problem, **_):
    raise SystemExit(0)


@register_allocator("fault-raises")
def raises(problem, **_):
    return ()[3]


class NanLegs:
    name = "fault-nan-legs"

    def estimate_many(self, queries, world, seed=None):
        return [LegEstimate(length=math.nan) for _ in queries]


register_estimator("fault-nan-legs", lambda: NanLegs())


class NoPlan:
    name = "fault-no-plan"

    def plan(self, target, goal, members, world, **_):
        return None


register_planner("fault-no-plan", lambda: NoPlan(), backup=None)
'''


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("plugins")
    (folder / "faulty_solvers.py").write_text(FAULTY)
    (folder / "exits_on_import.py").write_text("import sys\nsys.exit(0)\n")
    (folder / "takes_negotiation.py").write_text(textwrap.dedent('''
        from missionopt.allocation import register_allocator

        @register_allocator("negotiation")
        def mine(problem, **_):
            raise AssertionError("never run")
        '''))
    (folder / "impossible_hook.py").write_text(textwrap.dedent('''
        from missionopt import RoundHook, register_allocator

        @register_allocator("impossible-hook",
                            hook=RoundHook(every_round=False, legs_on_demand=True))
        def mine(problem, *, feedback=None, legs=None, **_):
            raise AssertionError("never run")
        '''))
    return folder


@pytest.fixture
def plugins(plugin_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.syspath_prepend(str(plugin_dir))
    load_plugin("faulty_solvers")
    return plugin_dir


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


# ------------------------------------------------------------------------ solver faults


@pytest.mark.parametrize(("allocator", "problem"), [
    ("fault-index", "target index 7"), ("fault-none", "returned NoneType"),
    ("fault-status", "returned termination 'optimal': must be a missionopt.results.Termination"),
    ("fault-claim", "returned solution status 'feasible': must be a "
                    "missionopt.results.SolutionStatus"),
    ("fault-bound", "bound nan"),
    ("fault-twice", "visiting a target twice"), ("fault-exit", "sys.exit(0)"),
    ("fault-raises", "raised IndexError")])
def test_a_faulty_allocator_is_named_in_one_line(plugins: Path, capsys: pytest.CaptureFixture,
                                                 tmp_path: Path, allocator: str,
                                                 problem: str) -> None:
    out = tmp_path / "result.json"
    code = main(["solve", str(PAPER), "--allocator", allocator, "--json", str(out),
                 "--plugin", "faulty_solvers", *FAST])
    assert code == EXIT_INTERNAL
    line = _one_line(capsys.readouterr().err)
    assert f"allocator {allocator!r} (module faulty_solvers)" in line and problem in line
    assert not out.exists()  # nothing of the fault is written as if it were a result


@pytest.mark.parametrize(("stage", "name", "problem"), [
    ("--estimator", "fault-nan-legs", "leg length nan"),
    ("--planner", "fault-no-plan", "returned NoneType, not a CoalitionPlan")])
def test_a_faulty_estimator_or_planner_is_named(plugins: Path, capsys: pytest.CaptureFixture,
                                                stage: str, name: str, problem: str) -> None:
    stages = {"--estimator": "straight", "--planner": "none", stage: name}
    code = main(["solve", str(PAPER), "--plugin", "faulty_solvers",
                 *(x for kv in stages.items() for x in kv)])
    assert code == EXIT_INTERNAL
    line = _one_line(capsys.readouterr().err)
    assert f"{stage[2:]} {name!r} (module faulty_solvers)" in line and problem in line


def test_the_api_raises_the_fault(plugins: Path) -> None:
    problem = AllocationProblem.from_scenario(load_scenario(PAPER))
    with pytest.raises(SolverFault, match="fault-bound"):
        allocate(problem, "fault-bound")


def test_a_fault_is_an_error_row_and_the_log_resumes(plugins: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    folder = tmp_path / "suite"
    folder.mkdir()
    (folder / "paper.toml").write_text(PAPER.read_text())
    args = ["bench", "--instances", str(folder), "--solvers", "negotiation,fault-status",
            "--out", str(tmp_path / "out"), "--no-progress", "--plugin", "faulty_solvers"]
    assert main(args) == EXIT_INTERNAL
    rows = [json.loads(line) for line in
            (tmp_path / "out" / "results.jsonl").read_text().splitlines()]
    faulty = [r for r in rows if r["solver"] == "fault-status"]
    assert [r["status"] for r in faulty] == ["error"]
    assert "termination 'optimal'" in faulty[0]["message"]
    assert faulty[0]["solver_status"] == "error"
    capsys.readouterr()
    assert main([*args, "--resume"]) == EXIT_INTERNAL  # the log is its own to read back
    assert "error" not in capsys.readouterr().err


# ------------------------------------------------------------------------ registrations


def test_a_plugin_cannot_take_a_built_in_name_unasked(plugin_dir: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture) -> None:
    monkeypatch.syspath_prepend(str(plugin_dir))
    code = main(["solve", str(PAPER), "--plugin", "takes_negotiation", *FAST])
    assert code == EXIT_INPUT
    line = _one_line(capsys.readouterr().err)
    assert "'negotiation' is built in" in line and "replace=True" in line
    assert ALLOCATORS.get("negotiation").factory.__module__ == (
        "missionopt.allocation.negotiation")


def test_a_plugin_with_an_impossible_round_hook_exits_2(plugin_dir: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture) -> None:
    monkeypatch.syspath_prepend(str(plugin_dir))
    code = main(["solve", str(PAPER), "--plugin", "impossible_hook", *FAST])
    assert code == EXIT_INPUT
    line = _one_line(capsys.readouterr().err)
    assert "--plugin impossible_hook" in line and "allocator 'impossible-hook'" in line
    assert "legs_on_demand=True) needs every_round=True" in line


@pytest.mark.parametrize(("kind", "name"), [
    (kind, name) for kind, registry in REGISTRIES.items() for name in sorted(registry.builtin)])
def test_the_options_the_cli_prints_are_the_schema(capsys: pytest.CaptureFixture, kind: str,
                                                   name: str) -> None:
    entry = REGISTRIES[kind].get(name)
    assert main(["solvers", name]) == EXIT_OK
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{kind} {name}: {entry.doc}"
    shown = [line.strip() for line in lines if line.startswith("    ")]
    assert len(shown) == len(entry.options or ())
    for line, option in zip(shown, entry.options or (), strict=True):
        default = option.default
        text = ("none" if default is None else str(default).lower() if isinstance(default, bool)
                else ",".join(map(str, default)) if isinstance(default, tuple) else str(default))
        assert line.startswith(f"{option.name} ({option.type_name}, default {text}")
        assert line.endswith(f"): {option.doc}") and option.doc


def test_the_solver_listing_names_every_built_in_with_its_doc(
        capsys: pytest.CaptureFixture) -> None:
    assert main(["solvers"]) == EXIT_OK
    out = capsys.readouterr().out.splitlines()
    for registry in REGISTRIES.values():
        for name in registry.builtin:
            assert f"  {name:<17} {registry.get(name).doc}" in out
    assert main(["solvers", "no-such-solver"]) == EXIT_INPUT
    assert "unknown solver 'no-such-solver'" in _one_line(capsys.readouterr().err)


def test_replace_true_replaces_a_built_in(registrations: None) -> None:
    from missionopt.allocation import register_allocator

    original = ALLOCATORS.get("welfare")
    register_allocator("welfare", lambda problem, **_: None, replace=True)
    assert ALLOCATORS.get("welfare").factory is not original.factory


@pytest.mark.parametrize("name", [42, "", None])
def test_a_name_must_be_a_string(name: Any) -> None:
    from missionopt.allocation import register_allocator
    from missionopt.paths import register_estimator, register_planner

    for register in (register_allocator, register_estimator, register_planner):
        with pytest.raises(TypeError, match="must be a non-empty str"):
            register(name, lambda problem, **_: None)
        with pytest.raises(TypeError, match="must be a non-empty str"):
            register(name)  # the decorator form is refused at once too
    with pytest.raises(TypeError, match="must be callable"):
        register_allocator("t-not-callable", 42)


def test_a_plugin_exiting_on_import_is_reported(plugin_dir: Path,
                                                monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture) -> None:
    monkeypatch.syspath_prepend(str(plugin_dir))
    code = main(["solve", str(PAPER), "--plugin", "exits_on_import", *FAST])
    assert code == EXIT_INPUT
    assert "exits_on_import" in _one_line(capsys.readouterr().err)


def _site(tmp_path: Path) -> Path:
    """An installed distribution with three allocator entry points: one that cannot be
    imported, one naming a number, one fine."""
    site = tmp_path / "site"
    info = site / "brokenplugins-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: brokenplugins\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[missionopt.allocators]\naaa-broken = broken_import:solve\n"
        "bbb-number = plain_values:NUMBER\nccc-fine = plain_values:fine\n")
    (site / "broken_import.py").write_text("raise ImportError('deliberately broken')\n")
    (site / "plain_values.py").write_text(textwrap.dedent('''
        from missionopt.allocation import allocate

        NUMBER = 42

        def fine(problem, **options):
            return allocate(problem, "negotiation")
        '''))
    return site


def _python(site: Path, code: str) -> subprocess.CompletedProcess[str]:
    import os

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), *sys.path])}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300)


def test_entry_points_are_reported_under_their_own_names(tmp_path: Path) -> None:
    site = _site(tmp_path)
    done = _python(site, textwrap.dedent(f'''
        import sys
        from missionopt.cli import main
        codes = [main(["solve", {str(PAPER)!r}, "--allocator", name, "--estimator",
                       "straight", "--planner", "none"]) for name in ("bbb-number", "ccc-fine")]
        print(codes)
        from missionopt.bench.runner import BenchOptions, _resolve_solvers
        print(_resolve_solvers(BenchOptions(instances={str(PAPER)!r},
                                            solvers=("all",))).solvers)
        '''))
    assert done.returncode == 0, done.stderr
    codes, solvers = done.stdout.strip().splitlines()[-2:]
    assert codes == "[2, 0]"
    errors = [line for line in done.stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and "'bbb-number'" in errors[0] and "int" in errors[0]
    assert "aaa-broken" not in errors[0]
    # --solvers all: the broken ones are left out, each named in a warning; the rest run.
    assert "ccc-fine" in solvers and "negotiation" in solvers
    assert "aaa-broken" not in solvers and "bbb-number" not in solvers
    warnings = [line for line in done.stderr.splitlines() if "leaves out" in line]
    assert len(warnings) == 2 and "aaa-broken" in warnings[0] and "bbb-number" in warnings[1]


def test_unknown_solver_suggests_plugin(capsys: pytest.CaptureFixture) -> None:
    assert main(["solve", str(PAPER), "--allocator", "nosuch", *FAST]) == EXIT_INPUT
    line = _one_line(capsys.readouterr().err)
    assert "unknown allocator 'nosuch'" in line and "--plugin" in line and "milp" in line


# ------------------------------------------------------------------------ option values

# Values of each type that solvers commonly refuse; a solver may accept any of them, but one
# it refuses must be refused as an OptionValueError (bad input, exit 2), up front or not.
HOSTILE: dict[Any, tuple[Any, ...]] = {int: (-1, 0, 5), float: (-0.5, 0.0, 1.5, 5.0),
                                       str: ("nonsense",)}
# Options of solvers without a declared schema (the decentralised allocators' [comms] keys).
UNDECLARED = {"loss": (1.5, -0.1), "delay": (-1.0, [2.0, 1.0]), "timeout": (0.0,),
              "radius": (-5.0,), "graph": ("nonsense", "range"), "edges": ([], [["U1"]]),
              "max_coalition_size": (0,)}


def _option_cases() -> list[tuple[str, str, str, Any]]:
    cases = []
    for kind, registry in REGISTRIES.items():
        # The built-in solvers (the example plugin has its own test below): other test
        # modules register solvers that fail on purpose, and collection order would add them.
        for name in sorted(registry.builtin):
            entry = registry.get(name)
            if entry.options is None:
                values = {k: v for k, v in UNDECLARED.items()
                          if kind == "allocator"}
            else:
                values = {o.name: HOSTILE.get(o.type, ()) for o in entry.options
                          if o.choices is None}
            cases += [(kind, name, key, value) for key, vs in values.items() for value in vs]
    return cases


@pytest.fixture(scope="module")
def small_problem() -> AllocationProblem:
    return AllocationProblem.from_scenario(load_scenario(PAPER))


@pytest.mark.parametrize(("kind", "name", "key", "value"), _option_cases())
def test_every_refused_option_value_is_an_option_value_error(
        small_problem: AllocationProblem, kind: str, name: str, key: str, value: Any) -> None:
    entry = REGISTRIES[kind].get(name)
    if key == "max_coalition_size" and name == "cbba":
        pytest.skip("cbba has no coalition size")
    try:
        entry.check_options({key: value})
        if kind == "allocator":
            allocate(small_problem, name, time_limit=0.0, **{key: value})
        elif kind == "estimator":
            get_estimator(name, **{key: value})
        else:
            get_planner(name, **{key: value})
    except (OptionValueError, SizeLimitError):
        pass  # refused as bad input (exit 2): what the contract asks


@pytest.mark.parametrize("argv", [
    ["--allocator", "lns", "--option", "destroy_min=0"],
    ["--allocator", "milp-cg", "--option", "lns_share=5"],
    ["--allocator", "negotiation-dist", "--option", "loss=1.5"],
    ["--allocator", "welfare", "--option", "extra_members=-1"]])
def test_a_refused_option_value_exits_2(capsys: pytest.CaptureFixture,
                                        argv: list[str]) -> None:
    assert main(["solve", str(PAPER), *argv, *FAST]) == EXIT_INPUT
    assert "internal error" not in _one_line(capsys.readouterr().err)


def test_the_example_plugin_refuses_with_an_option_value_error(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "examples" / "greedy-eta-plugin" / "src"))
    load_plugin("greedy_eta_plugin")
    with pytest.raises(OptionValueError, match="factor must be >= 1"):
        get_estimator("detour", factor=0.5)


# ------------------------------------------------------------------------ messages


def test_cbba_explains_its_single_uav_scope(capsys: pytest.CaptureFixture) -> None:
    assert main(["solve", str(PAPER), "--allocator", "cbba", *FAST]) == 3
    warning = [line for line in capsys.readouterr().out.splitlines()
               if line.startswith("warning: infeasible")]
    assert len(warning) == 1
    assert "cbba assigns single UAVs, and T1, T2 need a coalition" in warning[0]


# ------------------------------------------------------------------------ comms, manifests, API


@pytest.mark.parametrize(("table", "field"), [
    ('edges = [[["U1"], "U2"]]', "comms.edges[0]"),
    ('graph = "edges"\nedges = []', "comms.edges"),
    ('edges = []', "comms.edges")])
def test_comms_tables_the_solve_cannot_use_fail_validate(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture,
                                                         table: str, field: str) -> None:
    path = tmp_path / "comms.toml"
    path.write_text(PAPER.read_text() + f"\n[comms]\n{table}\n")
    assert main(["validate", str(path)]) == EXIT_INPUT
    line = _one_line(capsys.readouterr().err)
    assert f"{path}: {field}:" in line and "internal error" not in line


@pytest.mark.parametrize(("manifest", "field"), [
    ('[bench]\nsolvers = ["negotiation", "nosuch"]\n', "bench.solvers[1]: unknown allocator"),
    ('[bench.options.negotiation-dist]\nloss = 1.5\n', "bench.options.negotiation-dist"),
    ('[bench.options.lns]\ndestroy_min = "two"\n', "bench.options.lns"),
    ('[bench.limits.nosuch]\nmax_uavs = 3\n', "bench.limits.nosuch")])
def test_a_manifest_is_checked_for_solvers_not_run(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture,
                                                   manifest: str, field: str) -> None:
    folder = tmp_path / "suite"
    folder.mkdir()
    (folder / "paper.toml").write_text(PAPER.read_text())
    (folder / "suite.toml").write_text(manifest)
    out = tmp_path / "out"
    code = main(["bench", "--instances", str(folder), "--solvers", "negotiation", "--out",
                 str(out), "--no-progress"])
    assert code == EXIT_INPUT
    line = _one_line(capsys.readouterr().err)
    assert f"{folder / 'suite.toml'}: {field}" in line
    assert not (out / "results.jsonl").exists()  # refused before any run


@pytest.mark.parametrize("lengths", [{"U1": -5000.0}, {"U1": math.nan}, {"U1": math.inf},
                                     {"U9": 10.0}, {"U1": "10"}])
def test_plan_refuses_start_lengths_it_cannot_use(lengths: dict[str, Any]) -> None:
    key = next(iter(lengths))
    with pytest.raises(ValueError, match=rf"start_lengths\[{key!r}\]"):
        plan(load_scenario(PAPER), SolveOptions(estimator="straight", planner="none"),
             start_lengths=lengths)


def test_simulate_mission_says_what_it_expects() -> None:
    with pytest.raises(TypeError, match="options must be a SolveOptions"):
        simulate_mission(load_scenario(PAPER), "negotiation")  # type: ignore[arg-type]


def test_negotiation_dist_stopped_by_its_limit_reports_the_time_reached(
        small_problem: AllocationProblem) -> None:
    import dataclasses

    from missionopt.budget import Budget

    class Ticks:
        """A clock that advances one second per reading: the budget stops the simulation
        after a fixed number of events, whatever the machine's speed."""

        def __init__(self) -> None:
            self.now = 0.0

        def __call__(self) -> float:
            self.now += 1.0
            return self.now

    problem = dataclasses.replace(small_problem, comms=Comms(delay=2.0))
    result = negotiation_dist(problem, seed=0, budget=Budget.seconds(40.0, clock=Ticks()))
    report = result.info["comms"]
    assert result.termination is Termination.TIME_LIMIT
    assert report["decision_time"] > 0 and report["consensus_time"] > 0
