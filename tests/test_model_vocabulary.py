"""The model vocabulary: windows, services and rules read, validated, evaluated and checked."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from missionopt.allocation import (
    Allocation,
    AllocationProblem,
    Constraint,
    Forbid,
    MaxCoalition,
    MaxTargets,
    PlanView,
    Precedence,
    Require,
    Scorer,
    UnsupportedModel,
    allocate,
    evaluate,
)
from missionopt.results import SolutionStatus
from missionopt.scenario import ScenarioError, load_scenario, save_scenario, scenario_from_dict

MODELS = Path(__file__).resolve().parents[1] / "models"


def _doc(**target_extra: Any) -> dict[str, Any]:
    """Two UAVs, two targets on a line; U1 alone covers either target; skipping is allowed."""
    return {
        "name": "vocab",
        "params": {"serve_all": False},
        "region": {"bounds": [0, 0, 2000, 2000]},
        "uavs": [{"id": "U1", "position": [0, 0], "heading": 0.0, "resources": [2]},
                 {"id": "U2", "position": [0, 1000], "heading": 0.0, "resources": [2]}],
        "targets": [{"id": "T1", "position": [500, 0], "requirement": [1], "value": 100,
                     **target_extra},
                    {"id": "T2", "position": [1000, 0], "requirement": [1], "value": 90}],
    }


def _problem(doc: dict[str, Any]) -> AllocationProblem:
    return AllocationProblem.from_scenario(scenario_from_dict(doc))


def _error(doc: dict[str, Any]) -> str:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(doc, "f.toml")
    message = str(info.value)
    assert "\n" not in message and message.startswith("f.toml: ")
    return message


@pytest.mark.parametrize("change, expected", [
    ({"constraints": [{"kind": "sometimes"}]}, "constraints[0].kind: unknown kind 'sometimes'"),
    ({"constraints": [{"kind": "forbid", "uav": "U9"}]}, "constraints[0].uav: unknown UAV 'U9'"),
    ({"constraints": [{"kind": "precedence", "before": "T1", "after": "T7"}]},
     "constraints[0].after: unknown target 'T7'"),
    ({"constraints": [{"kind": "precedence", "before": "T1", "after": "T2", "gap": -1}]},
     "constraints[0].gap: must be >= 0"),
    ({"constraints": [{"kind": "precedence", "before": "T1", "after": "T2"},
                      {"kind": "precedence", "before": "T2", "after": "T1"}]},
     "constraints[1]: precedences form a cycle: T1 -> T2 -> T1"),
    ({"constraints": [{"kind": "require", "uav": "U1", "target": "T1"},
                      {"kind": "forbid", "uav": "U1"}]},
     "constraints[0]: requires U1 at T1, which constraints[1] forbids"),
    ({"constraints": [{"kind": "require", "uav": "U1", "target": "T1"},
                      {"kind": "require", "uav": "U2", "target": "T1"},
                      {"kind": "max_coalition", "size": 1}]},
     "constraints[1]: requires 2 members at T1, constraints[2] allows 1"),
    ({"constraints": [{"kind": "require", "uav": "U1", "target": "T1"},
                      {"kind": "require", "uav": "U1", "target": "T2"},
                      {"kind": "max_targets", "uav": "U1", "count": 1}]},
     "constraints[1]: requires U1 at 2 targets, constraints[2] allows 1"),
    ({"constraints": [{"kind": "max_targets", "count": 0}]}, "constraints[0].count: must be >= 1"),
    ({"constraints": [{"kind": "max_coalition", "size": 1.5}]},
     "constraints[0].size: must be a whole number"),
    ({"constraints": [{"kind": "require", "uav": "U1"}]},
     "constraints[0].target: missing (a require constraint needs uav, target)"),
    ({"constraints": [{"kind": "forbid", "uav": "U1", "size": 2}]},
     "constraints[0].size: unknown key"),
])
def test_bad_rules_are_one_line_errors(change: dict[str, Any], expected: str) -> None:
    assert expected in _error({**_doc(), **change})


@pytest.mark.parametrize("extra, expected", [
    ({"earliest": 50.0, "latest": 40.0}, "targets[0].earliest: 50 s is after latest = 40 s"),
    ({"earliest": -1.0}, "targets[0].earliest: must be >= 0"),
    ({"service": -2.0}, "targets[0].service: must be >= 0"),
    ({"latest": float("inf")}, "targets[0].latest: must be finite"),
])
def test_bad_windows_are_one_line_errors(extra: dict[str, Any], expected: str) -> None:
    assert expected in _error(_doc(**extra))


def test_target_window_event_is_checked_along_the_timeline() -> None:
    doc = {**_doc(latest=60.0), "events": [
        {"t": 5.0, "kind": "target_window", "target": "T1", "earliest": 70.0}]}
    assert "events[0]: leaves T1's window empty" in _error(doc)
    doc["events"][0] = {"t": 5.0, "kind": "target_window", "target": "T1"}
    assert "events[0]: a target_window event needs earliest and/or latest" in _error(doc)
    doc["events"][0] = {"t": 5.0, "kind": "target_window", "target": "T1", "latest": 80.0}
    assert scenario_from_dict(doc).events[0].latest == 80.0


def test_rules_and_windows_round_trip(tmp_path: Path) -> None:
    doc = {**_doc(earliest=12.5, latest=90.0, service=5.0), "constraints": [
        {"kind": "precedence", "before": "T1", "after": "T2", "gap": 10.0},
        {"kind": "forbid", "uav": "U2", "target": "T1"},
        {"kind": "require", "uav": "U1", "target": "T2"},
        {"kind": "max_coalition", "size": 1},
        {"kind": "max_targets", "uav": "U1", "count": 2}]}
    scenario = scenario_from_dict(doc)
    for suffix in (".toml", ".json"):
        save_scenario(scenario, tmp_path / f"s{suffix}")
        assert load_scenario(tmp_path / f"s{suffix}") == scenario


def test_windows_services_and_gaps_enter_the_recursion() -> None:
    problem = _problem({**_doc(earliest=30.0, service=5.0), "constraints": [
        {"kind": "precedence", "before": "T1", "after": "T2", "gap": 40.0}]})
    # U1: T1 then T2. T1 at max(earliest 30, 500/50 = 10) = 30; T2 at max(30 + 5 + 10, 30 + 40).
    ev = evaluate(problem, Allocation.from_sequences(problem, [(0, 1), ()]))
    assert ev.feasible
    assert ev.arrival_times == {0: 30.0, 1: 70.0}
    assert ev.flown[0] == pytest.approx(50.0 * 70.0)
    # Eq. 6 unchanged on these times: members fly while waiting and serving.
    expected = sum(0.8 * v * math.exp(-0.05 * t) - 0.2 * 50.0 * t / 1000.0
                   for v, t in ((100, 30.0), (90, 70.0)))
    assert ev.utility == pytest.approx(expected, rel=1e-12)
    assert Scorer(problem).sequences([(0, 1), ()]) == pytest.approx(ev.utility, rel=1e-12)


def test_service_counts_against_range() -> None:
    doc = _doc(service=100.0)
    doc["uavs"][0]["max_range"] = 5000.0  # 500 m there, then 100 s x 50 m/s serving
    problem = _problem(doc)
    ev = evaluate(problem, Allocation.from_sequences(problem, [(0,), (1,)]))
    assert not ev.feasible
    assert "U1: flies 5500.0 m, range is 5000.0 m (Eq. 8)" in ev.violations


@pytest.mark.parametrize("rules, sequences, violation", [
    ([{"kind": "precedence", "before": "T1", "after": "T2"}], [(1,), ()],
     "precedence: T2 served without T1"),
    ([{"kind": "forbid", "uav": "U1", "target": "T2"}], [(1,), (0,)], "forbid: U1 serves T2"),
    ([{"kind": "forbid", "uav": "U2"}], [(1,), (0,)], "forbid: U2 serves T1 but may serve nothing"),
    ([{"kind": "require", "uav": "U2", "target": "T2"}], [(0, 1), ()],
     "require: U2 is not a member of T2's coalition"),
    ([{"kind": "max_coalition", "size": 1, "target": "T1"}], [(0,), (0, 1)],
     "max_coalition: T1 has 2 members > 1"),
    ([{"kind": "max_targets", "count": 1}], [(0, 1), ()], "max_targets: U1 serves 2 targets > 1"),
])
def test_each_rule_names_its_violation(rules: list[dict[str, Any]],
                                       sequences: list[tuple[int, ...]], violation: str) -> None:
    problem = _problem({**_doc(), "constraints": rules})
    plan = Allocation.from_sequences(problem, sequences)
    ev = evaluate(problem, plan)
    assert not ev.feasible and ev.utility is None
    assert violation in ev.violations
    assert Scorer(problem).sequences(sequences) is None
    # Without the rule the same plan is feasible: the rule, not the plan, is what fails.
    assert evaluate(_problem(_doc()), plan).feasible


def test_latest_names_the_late_arrival() -> None:
    problem = _problem(_doc(latest=9.0))
    ev = evaluate(problem, Allocation.from_sequences(problem, [(0,), (1,)]))
    assert ev.violations == ("latest: T1 reached at 10.0 s > 9.0 s",)


def test_precedence_against_the_sequence_is_a_cycle() -> None:
    problem = _problem({**_doc(), "constraints": [
        {"kind": "precedence", "before": "T2", "after": "T1"}]})
    ev = evaluate(problem, Allocation.from_sequences(problem, [(0, 1), ()]))
    assert not ev.feasible
    assert any("precedences wait on each other in a cycle" in v for v in ev.violations)


@dataclass(frozen=True)
class NotBefore(Constraint):
    """A user's own rule: UAV ``uav`` reaches nothing before ``t`` s."""

    uav: int
    t: float
    kind: ClassVar[str] = "not_before"

    def violations(self, problem: AllocationProblem, plan: PlanView) -> Any:
        for j in plan.sequences[self.uav]:
            if plan.times.get(j, math.inf) < self.t:
                yield f"not_before: {problem.uav_ids[self.uav]} reaches {problem.target_ids[j]}"


def test_a_users_constraint_is_honoured_through_the_protocol() -> None:
    base = _problem(_doc())
    problem = AllocationProblem(**{**{f: getattr(base, f) for f in (
        "uav_ids", "target_ids", "resources", "requirement", "value", "speed", "max_range",
        "start_leg", "leg")}, "constraints": (NotBefore(0, 15.0),)})
    assert problem.constraints[0].feature == "custom"
    unconstrained = allocate(base, "brute")
    assert 0 in unconstrained.allocation.coalitions[0]  # U1 reaches T1 at 10 s
    result = allocate(problem, "brute")
    ev = evaluate(problem, result.allocation)
    assert ev.feasible and result.solution_status is SolutionStatus.OPTIMAL
    assert all(ev.arrival_times[j] >= 15.0 for j in result.allocation.sequences[0])
    assert ev.utility < evaluate(base, unconstrained.allocation).utility


def test_allocators_refuse_what_they_cannot_honour() -> None:
    problem = _problem(_doc(earliest=5.0))
    with pytest.raises(UnsupportedModel, match="cannot honour the model's earliest arrival"):
        from missionopt.allocation import register_allocator

        register_allocator("test-plain-only", lambda p, **kw: None)
        allocate(problem, "test-plain-only")


def test_rule_objects_check_their_indices() -> None:
    base = _problem(_doc())
    fields = {f: getattr(base, f) for f in ("uav_ids", "target_ids", "resources", "requirement",
                                             "value", "speed", "max_range", "start_leg", "leg")}
    for rule in (Forbid(5), Require(0, 9), Precedence(0, 0), MaxCoalition(0),
                 MaxTargets(1, uav=-1)):
        with pytest.raises(ValueError):
            AllocationProblem(**fields, constraints=(rule,))
    with pytest.raises(ValueError, match="time windows"):
        AllocationProblem(**fields, earliest=np.array([5.0, 0.0]), latest=np.array([4.0, 9.0]))


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "missionopt", *args], capture_output=True,
                          text=True, timeout=120)


def test_check_a_plan_from_elsewhere(tmp_path: Path) -> None:
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({**_doc(latest=9.0), "constraints": [
        {"kind": "forbid", "uav": "U2", "target": "T2"}]}))
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"coalitions": {"T2": ["U1"]}, "sequences": {"U1": ["T2"]}}))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"coalitions": {"T1": ["U1"], "T2": ["U2"]},
                               "sequences": {"U1": ["T1"], "U2": ["T2"]}}))
    run = _cli("check", str(scenario), str(good), "--json", str(tmp_path / "v.json"))
    assert run.returncode == 0, run.stderr
    verdict = json.loads((tmp_path / "v.json").read_text())
    assert verdict["feasible"] and verdict["arrival_times"] == {"T2": 20.0}
    assert verdict["utility"] == pytest.approx(0.8 * 90 * math.exp(-1.0) - 0.2 * 50 * 20 / 1000)

    run = _cli("check", str(scenario), str(bad))
    assert run.returncode == 3
    assert "violation: latest: T1 reached at 10.0 s > 9.0 s" in run.stdout
    assert "violation: forbid: U2 serves T2" in run.stdout

    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"coalitions": {}, "sequences": {"U7": []}}))
    run = _cli("check", str(scenario), str(unknown))
    assert run.returncode == 2
    assert run.stderr.strip() == f"missionopt: error: {unknown}: sequences.U7: unknown UAV 'U7'"


def test_check_agrees_with_solve_on_the_paper(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    solved = _cli("solve", str(MODELS / "paper_5_1.toml"), "--estimator", "straight",
                  "--planner", "none", "--json", str(out))
    assert solved.returncode == 0, solved.stderr
    run = _cli("check", str(MODELS / "paper_5_1.toml"), str(out), "--json",
               str(tmp_path / "v.json"))
    assert run.returncode == 0, run.stderr
    verdict = json.loads((tmp_path / "v.json").read_text())
    assert verdict["utility"] == json.loads(out.read_text())["utility"]


def test_bench_records_a_model_the_solver_cannot_honour_as_skipped(tmp_path: Path) -> None:
    instance = Path(__file__).resolve().parents[1] / "benchmarks" / "constrained" / \
        "cf-3x3-s33-c-000.toml"
    run = _cli("bench", "--instances", str(instance), "--solvers", "cbba,brute", "--jobs", "1",
               "--no-progress", "--out", str(tmp_path / "out"))
    assert run.returncode == 0, run.stderr
    rows = {r["solver"]: r for r in map(json.loads, (tmp_path / "out" / "results.jsonl")
                                         .read_text().splitlines())}
    assert rows["cbba"]["status"] == "skipped"
    assert "cannot honour the model's precedence constraints" in rows["cbba"]["message"]
    assert rows["brute"]["status"] == "optimal" and rows["brute"]["feasible"]
