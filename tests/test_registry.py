"""Registries with capabilities, options schemas, the result statuses and the public face."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest
from instances import DirectPlanner, random_problem

import missionopt
from missionopt.allocation import (
    Allocation,
    AllocatorResult,
    allocate,
    allocator_info,
    register_allocator,
)
from missionopt.bench import add_gaps
from missionopt.paths import planner_info, register_planner
from missionopt.pipeline import SolveInputError, SolveOptions, plan
from missionopt.registry import ALLOCATORS, ESTIMATORS, REGISTRIES, Option, RoundHook
from missionopt.results import SolutionStatus, Termination, relative_gap
from missionopt.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[1] / "models" / "paper_5_1.toml"


def test_builtins_declare_what_the_pipeline_asks() -> None:
    assert allocator_info("negotiation").hook == RoundHook(legs_on_demand=True)
    assert allocator_info("welfare").hook == RoundHook(legs_on_demand=True)
    assert allocator_info("negotiation-dist").hook == RoundHook()
    assert allocator_info("lns").hook == RoundHook(every_round=False)
    assert allocator_info("pso").hook is None and allocator_info("milp").hook is None
    assert planner_info("ipopt").backup == "cpso" and planner_info("cpso").backup is None
    assert allocator_info("pso").option("inertia").type == (float, float)
    # Option docs are declared with the schema, one for every option of every built-in.
    assert allocator_info("lns").option("iterations").doc.startswith("destroy-repair")
    assert allocator_info("milp").option("start").doc.startswith("a plan (e.g. another")
    for kind, registry in REGISTRIES.items():
        for name in registry.builtin:
            for option in registry.get(name).options or ():
                assert option.doc, f"{kind} {name!r} option {option.name!r} has no doc"


def test_every_registration_form_works(registrations: None) -> None:
    def empty(problem, *, seed=None, budget=None, **options):
        return AllocatorResult(Allocation.empty(problem), "empty",
                               termination=Termination.OPTIMAL,
                               solution_status=SolutionStatus.FEASIBLE, seed=seed)

    problem = random_problem(1, 2, 2, serve_all=False)
    register_allocator("t-decorated")(empty)
    register_allocator("t-call", empty, fallback="negotiation")
    for name in ("t-decorated", "t-call"):
        assert allocate(problem, name).solution_status is SolutionStatus.FEASIBLE
        assert allocator_info(name).options is None  # **options: undeclared, passed through
    assert allocator_info("t-call").fallback == "negotiation"
    assert ALLOCATORS.get("t-call").factory is empty


def test_the_legacy_name_to_function_dicts_are_gone() -> None:
    """One store: the registrations. Nothing else maps names to solver functions."""
    for module, name in [("missionopt.allocation", "ALLOCATORS"),
                         ("missionopt.allocation.problem", "ALLOCATORS"),
                         ("missionopt.paths", "ESTIMATORS"), ("missionopt.paths", "PLANNERS"),
                         ("missionopt.paths.base", "ESTIMATORS"),
                         ("missionopt.paths.base", "PLANNERS")]:
        with pytest.raises(ImportError):
            exec(f"from {module} import {name}")
    assert not hasattr(ALLOCATORS, "factories")
    assert all(type(entry).__name__ == "Registration" for registry in REGISTRIES.values()
               for entry in registry.entries.values())


def _takes_everything(problem, *, seed=None, budget=None, feedback=None, legs=None):
    return allocate(problem, "negotiation", feedback=feedback)


@pytest.mark.parametrize(("capabilities", "message"), [
    ({"hook": RoundHook(every_round=False, legs_on_demand=True)},
     "allocator 't-bad': RoundHook(legs_on_demand=True) needs every_round=True"),
    ({"hook": True}, "allocator 't-bad': hook must be a RoundHook"),
    ({"round_planning": True}, "allocator 't-bad': unknown capability round_planning"),
])
def test_an_impossible_round_hook_is_refused_at_registration(
        registrations: None, capabilities: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)) as raised:
        register_allocator("t-bad", _takes_everything, **capabilities)
    assert "\n" not in str(raised.value)
    with pytest.raises(ValueError, match="unknown allocator 't-bad'"):
        allocator_info("t-bad")


def test_a_hook_needs_a_function_that_takes_it(registrations: None) -> None:
    def no_hook(problem, *, seed=None, budget=None):
        raise AssertionError("never run")

    def no_legs(problem, *, seed=None, budget=None, feedback=None):
        raise AssertionError("never run")

    with pytest.raises(ValueError, match="its hook needs the function to take feedback="):
        register_allocator("t-no-hook", no_hook, hook=RoundHook())
    with pytest.raises(ValueError, match="to take legs="):
        register_allocator("t-no-legs", no_legs, hook=RoundHook(legs_on_demand=True))
    with pytest.raises(ValueError, match="only an allocator takes a round hook"):
        register_planner("t-planner-hook", hook=RoundHook())(DirectPlanner)
    problem = random_problem(1, 2, 2, serve_all=False)
    with pytest.raises(ValueError, match="'pso' takes no round hook"):
        allocate(problem, "pso", feedback=lambda *args: {})


def test_option_docs_are_declared_not_parsed(registrations: None) -> None:
    def documented(problem, *, seed=None, budget=None, order: str = "value"):
        """``order``: this docstring text is not an option's documentation."""
        raise AssertionError("never run")

    register_allocator("t-plain", documented)
    assert allocator_info("t-plain").option("order").doc == ""
    register_allocator("t-documented", documented, options={"order": "serve in this order"})
    assert allocator_info("t-documented").option("order").doc == "serve in this order"
    with pytest.raises(ValueError, match="documented options ordre are not among its options"):
        register_allocator("t-typo", documented, options={"ordre": "x"})
    with pytest.raises(ValueError, match="takes \\*\\*options: its documented options need"):
        register_allocator("t-open", lambda problem, **options: None, options={"order": "x"})


def test_options_are_typed_and_validated_once() -> None:
    option = Option("order", str, "value", choices=("value", "index"))
    assert option.parse("index") == "index"
    with pytest.raises(ValueError, match="must be one of value, index"):
        option.check("bogus")
    count = Option("count", int, None, nullable=True)
    assert count.parse("none") is None and count.parse("7") == 7
    with pytest.raises(ValueError, match="not a whole number"):
        count.parse("7.5")
    with pytest.raises(ValueError, match="must be int"):
        count.check(True)
    assert Option("x", float, 1.0).check(2) == 2.0
    assert Option("on", bool, False).parse("yes") is True
    entry = allocator_info("milp")
    assert entry.parse_option("max_iterations", "3") == 3
    with pytest.raises(ValueError, match=r"milp' option 'start' .*only be set from Python"):
        entry.parse_option("start", "x")
    with pytest.raises(SolveInputError, match="has no option 'iterationz'"):
        plan(load_scenario(PAPER), SolveOptions(estimator="straight", planner="none",
                                                allocator="lns",
                                                allocator_options={"iterationz": 3}))


@pytest.mark.parametrize(("hook", "gets_feedback"), [
    (RoundHook(), True), (RoundHook(every_round=False), True), (None, False)])
def test_the_pipeline_passes_feedback_by_hook(registrations: None, hook: RoundHook | None,
                                              gets_feedback: bool) -> None:
    seen: dict[str, Any] = {}

    def recording(problem, *, seed=None, budget=None, feedback=None):
        seen["feedback"], seen["budget"] = feedback, budget
        return allocate(problem, "negotiation", feedback=feedback)

    register_allocator("t-recording", recording, hook=hook)
    register_planner("t-straight-in", backup=None)(DirectPlanner)
    mission = plan(load_scenario(PAPER), SolveOptions(
        estimator="straight", allocator="t-recording", planner="t-straight-in",
        time_limit=600))
    assert (seen["feedback"] is not None) == gets_feedback
    # An allocator planning every round has its budget enforced through the hook instead.
    assert (not seen["budget"].limited) == (hook is not None and hook.every_round)
    assert mission.coalition_plans
    if gets_feedback:
        assert all("planned_lengths" in r for r in mission.result.rounds)


def test_one_gap() -> None:
    assert relative_gap(10.0, 9.0) == pytest.approx(0.1)
    assert relative_gap(None, 9.0) is None and relative_gap(10.0, None) is None
    assert relative_gap(0.0, 0.0) == 0.0


def test_an_iteration_capped_milp_keeps_its_bound_in_the_bench() -> None:
    base = {"suite": "s", "instance": "i", "estimator": "straight", "planner": "none",
            "seed": 0, "feasible": True, "n_uavs": 2, "n_targets": 2}
    rows = add_gaps([
        {**base, "solver": "milp", "status": "feasible", "termination": "iteration_limit",
         "utility": 9.0, "solver_bound": 10.0},
        {**base, "solver": "negotiation", "status": "feasible", "utility": 8.0,
         "solver_bound": None}])
    by_solver = {r["solver"]: r for r in rows}
    assert by_solver["negotiation"]["bound"] == 10.0
    assert by_solver["negotiation"]["gap"] == pytest.approx(0.2)
    assert by_solver["milp"]["gap_kind"] == "bound"


def test_negotiation_stopped_by_time_limit_holds_no_solution() -> None:
    problem = random_problem(3, 4, 4)
    result = allocate(problem, "negotiation", time_limit=0.0)
    assert result.allocation.unserved
    assert (result.termination, result.solution_status) == (Termination.TIME_LIMIT,
                                                            SolutionStatus.NONE)


def test_public_face_lists_what_users_import() -> None:
    for name in missionopt.__all__:
        assert getattr(missionopt, name) is not None
    assert missionopt.register_allocator is register_allocator
    assert missionopt.allocate is allocate
    assert ALLOCATORS.get("negotiation").factory.__module__ == "missionopt.allocation.negotiation"


class _NoPaths:
    name = "t-no-paths"

    def plan(self, target, goal, members, world, **_options):
        from missionopt.paths import CoalitionPlan

        return CoalitionPlan(target, {}, {}, {}, {}, float("inf"), False, False, "no-path",
                             "nothing flyable")


def test_a_plugin_planner_has_the_backup_it_declares_and_none_else(registrations: None) -> None:
    register_planner("t-no-paths")(_NoPaths)
    assert planner_info("t-no-paths").backup is None
    mission = plan(load_scenario(PAPER), SolveOptions(estimator="straight",
                                                      planner="t-no-paths"))
    assert not mission.coalition_plans, "no backup declared: nothing plans its coalitions"
    assert not any("instead" in w for w in mission.warnings)


def test_a_backup_naming_no_planner_is_refused_in_one_line(registrations: None) -> None:
    register_planner("t-lost-backup", backup="t-nowhere")(_NoPaths)
    with pytest.raises(SolveInputError) as caught:
        plan(load_scenario(PAPER), SolveOptions(estimator="straight", planner="t-lost-backup"))
    message = str(caught.value)
    assert "\n" not in message
    assert "'t-lost-backup'" in message and "'t-nowhere'" in message


@pytest.mark.parametrize("fast", [True, False])
def test_an_estimator_declaring_freespace_gets_the_solves_fast_legs(registrations: None,
                                                                    fast: bool) -> None:
    from missionopt.paths import LegEstimate, register_estimator

    seen: list[bool] = []

    class Straight:
        name = "t-freespace"

        def __init__(self, freespace: bool = False) -> None:
            seen.append(freespace)

        def estimate_many(self, queries, world, seed=None):
            return [LegEstimate(length=math.dist(q.start[:2], q.goal), status="ok")
                    for q in queries]

    register_estimator("t-freespace", Straight, freespace=True)
    assert not ESTIMATORS.get("straight").freespace and ESTIMATORS.get("ph-pso").freespace
    plan(load_scenario(PAPER), SolveOptions(estimator="t-freespace", planner="none",
                                            fast_legs=fast))
    assert seen and set(seen) == {fast}


def test_freespace_is_an_estimators_capability_only(registrations: None) -> None:
    with pytest.raises(ValueError, match="freespace"):
        register_planner("t-freespace-planner", freespace=True)(DirectPlanner)
    with pytest.raises(ValueError, match="freespace"):
        from missionopt.paths import register_estimator

        register_estimator("t-no-switch", lambda: None, freespace=True)
