"""negotiation-dist: Algorithms 1-2 by message passing over a communication model."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from instances import random_problem

from missionopt.allocation import AllocationProblem, allocate, evaluate
from missionopt.results import SolutionStatus
from missionopt.scenario import (
    Comms,
    ScenarioError,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

MODELS = Path(__file__).resolve().parents[1] / "models"


def with_positions(problem: AllocationProblem, seed: int, side: float = 2000.0
                   ) -> AllocationProblem:
    positions = np.random.default_rng(seed).uniform(0.0, side, (problem.n_uavs, 2))
    return replace(problem, uav_positions=positions)


def assert_same(reference, dist) -> None:
    assert dist.allocation == reference.allocation
    assert dist.rounds == reference.rounds
    # The terminations differ for a mission left short: the rounds ran to their end, the
    # agents found targets nobody could serve.
    assert (dist.solution_status, dist.message) == (reference.solution_status,
                                                    reference.message)


@pytest.mark.parametrize("model", sorted(p.name for p in MODELS.glob("*.toml")))
def test_perfect_links_give_the_centralised_rounds_on_every_model(model: str) -> None:
    problem = AllocationProblem.from_scenario(load_scenario(MODELS / model))
    dist = allocate(problem, "negotiation-dist")
    assert_same(allocate(problem, "negotiation"), dist)
    comms = dist.info["comms"]
    assert comms["messages_sent"] == comms["messages_delivered"] > 0
    assert comms["consensus_time"] == comms["decision_time"] == 0.0
    assert comms["conflicts"] == []


FLAGS = [{}, {"force_coalitions": True}, {"scarce": True},
         {"scarce": True, "serve_all": False}, {"tight_range": True}, {"detours": True}]


@pytest.mark.parametrize("flags", FLAGS, ids=lambda f: "-".join(f) or "plain")
def test_perfect_links_give_the_centralised_rounds_on_generated_instances(flags) -> None:
    for seed in range(12):
        problem = random_problem(seed, 2 + seed % 5, 1 + seed % 6, **flags)
        assert_same(allocate(problem, "negotiation"), allocate(problem, "negotiation-dist"))


def test_perfect_links_with_the_planner_hook_match_too() -> None:
    problem = random_problem(5, 5, 6, force_coalitions=True)

    def planner():
        flown = np.zeros(problem.n_uavs)

        def hook(target, coalition, previous):
            arrival = max((flown[i] + (problem.start_leg[i, target] if previous[i] is None
                                       else problem.leg[i, previous[i], target]))
                          / problem.speed[i] for i in coalition)
            planned = {i: problem.speed[i] * arrival - flown[i] + 250.0 for i in coalition}
            for i in coalition:
                flown[i] += planned[i]
            return planned

        return hook

    reference = allocate(problem, "negotiation", feedback=planner())
    assert_same(reference, allocate(problem, "negotiation-dist", feedback=planner()))
    assert all("planned_lengths" in r for r in reference.rounds)


LOSSY = [{"loss": 0.2, "delay": [0.01, 0.2], "timeout": 0.3},
         {"loss": 0.4, "delay": 0.05, "timeout": 0.1},
         {"graph": "range", "radius": 700.0, "loss": 0.1, "delay": [0.0, 0.5], "timeout": 0.2}]


@pytest.mark.parametrize("comms", LOSSY, ids=["loss0.2", "loss0.4", "range"])
def test_lossy_links_keep_the_plan_feasible_and_say_what_is_left(comms) -> None:
    kinds = set()
    for seed in range(10):
        problem = with_positions(random_problem(seed, 6, 7, force_coalitions=seed % 2 == 0),
                                 seed)
        result = allocate(problem, "negotiation-dist", seed=seed, **comms)
        relaxed = replace(problem, serve_all=False)
        evaluation = evaluate(relaxed, result.allocation)
        assert evaluation.feasible, evaluation.violations  # no resource twice, one coalition
        report = result.info["comms"]
        unserved = {problem.target_ids[j] for j in result.allocation.unserved}
        assert set(report["unallocated"]) == unserved
        assert all(report["unallocated"].values())
        assert report["messages_sent"] == report["messages_delivered"] + report["messages_lost"]
        assert report["messages_lost"] > 0
        if unserved:
            assert result.solution_status is SolutionStatus.NONE
            assert all(t in result.message for t in unserved)
        kinds |= {c["kind"] for c in report["conflicts"]}
        for conflict in report["conflicts"]:
            assert conflict["resolution"] and conflict["target"] in problem.target_ids
    assert kinds, "lossy links should create some conflict to resolve"


def test_a_seed_fixes_the_run() -> None:
    problem = with_positions(random_problem(3, 6, 8, force_coalitions=True), 3)
    options = {"loss": 0.2, "delay": [0.0, 0.3], "timeout": 0.2}
    a = allocate(problem, "negotiation-dist", seed=7, **options)
    b = allocate(problem, "negotiation-dist", seed=7, **options)
    c = allocate(problem, "negotiation-dist", seed=8, **options)
    assert a.allocation == b.allocation and a.rounds == b.rounds
    assert a.info["comms"] == b.info["comms"]
    assert a.info["comms"]["messages_lost"] != c.info["comms"]["messages_lost"]


def test_late_awards_and_two_managers_are_resolved() -> None:
    # Delays far above the timeout: UAVs decide on stale views and managers collide.
    seen = set()
    for seed in range(6):
        problem = random_problem(seed, 6, 8)
        result = allocate(problem, "negotiation-dist", seed=seed, delay=[0.0, 1.0],
                          timeout=0.05)
        assert evaluate(replace(problem, serve_all=False), result.allocation).feasible
        seen |= {c["kind"] for c in result.info["comms"]["conflicts"]}
    assert "two_managers" in seen


def test_disconnected_uavs_negotiate_in_their_own_component() -> None:
    # U1 hears nobody: it serves alone what it can, the other five negotiate among themselves.
    problem = random_problem(2, 6, 5)
    edges = [[f"U{a}", f"U{b}"] for a in range(2, 7) for b in range(a + 1, 7)]
    result = allocate(problem, "negotiation-dist", graph="edges", edges=edges)
    report = result.info["comms"]
    assert report["components"] == 2 and report["links"] == 10
    assert evaluate(replace(problem, serve_all=False), result.allocation).feasible
    served_by_u1 = [j for j, members in result.allocation.coalitions.items() if 0 in members]
    assert all(members == (0,) for j, members in result.allocation.coalitions.items()
               if j in served_by_u1)


def test_range_graph_uses_the_positions() -> None:
    problem = with_positions(random_problem(4, 5, 4), 4)
    far = allocate(problem, "negotiation-dist", graph="range", radius=1e6)
    assert far.info["comms"]["links"] == 10
    assert far.allocation == allocate(problem, "negotiation").allocation
    near = allocate(problem, "negotiation-dist", graph="range", radius=1.0)
    assert near.info["comms"]["links"] == 0 and near.info["comms"]["components"] == 5
    with pytest.raises(ValueError, match="positions"):
        allocate(replace(problem, uav_positions=None), "negotiation-dist", graph="range",
                 radius=10.0)


@pytest.mark.parametrize(("options", "message"), [
    ({"loss": 1.0}, "option loss: must be in"),
    ({"graph": "star"}, "option graph: must be one of"),
    ({"graph": "range"}, "option radius: missing"),
    ({"delay": [0.3, 0.1]}, "option delay: must satisfy"),
    ({"edges": [["U1", "U9"]]}, "unknown UAV id"),
    ({"timeout": 0}, "option timeout: must be positive"),
    ({"jitter": 1}, "option jitter: unknown key"),
])
def test_bad_options_are_named(options, message) -> None:
    problem = random_problem(1, 3, 2)
    with pytest.raises(ValueError, match=message):
        allocate(problem, "negotiation-dist", **options)


def test_comms_table_round_trips_and_reaches_the_allocator(tmp_path: Path) -> None:
    scenario = load_scenario(MODELS / "paper_5_2.toml")
    doc = scenario_to_dict(scenario)
    doc["comms"] = {"graph": "range", "radius": 1500.0, "delay": [0.01, 0.05], "loss": 0.1,
                    "timeout": 0.5}
    scenario = scenario_from_dict(doc, "x.toml")
    assert scenario.comms == Comms(graph="range", radius=1500.0, delay=(0.01, 0.05), loss=0.1,
                                   timeout=0.5)
    save_scenario(scenario, tmp_path / "s.toml")
    again = load_scenario(tmp_path / "s.toml")
    assert again.comms == scenario.comms
    problem = AllocationProblem.from_scenario(again)
    result = allocate(problem, "negotiation-dist", seed=1)
    assert result.info["comms"]["model"]["loss"] == 0.1
    overridden = allocate(problem, "negotiation-dist", seed=1, loss=0.0, graph="complete")
    assert overridden.info["comms"]["messages_lost"] == 0


@pytest.mark.parametrize(("comms", "field"), [
    ({"loss": -0.1}, "comms.loss"),
    ({"graph": "range"}, "comms.radius"),
    ({"edges": [["U1"]]}, "comms.edges[0]"),
    ({"delay": "fast"}, "comms.delay"),
    ({"hops": 2}, "comms.hops"),
])
def test_bad_comms_tables_fail_in_one_line(comms, field) -> None:
    doc = scenario_to_dict(load_scenario(MODELS / "paper_5_2.toml"))
    doc["comms"] = comms
    with pytest.raises(ScenarioError) as caught:
        scenario_from_dict(doc, "m.toml")
    text = str(caught.value)
    assert text.startswith(f"m.toml: {field}: ") and "\n" not in text


def test_cbba_serves_single_uav_targets_and_names_the_ones_needing_coalitions() -> None:
    for seed in range(6):
        problem = random_problem(seed, 5, 6)
        result = allocate(problem, "cbba", seed=seed)
        assert evaluate(replace(problem, serve_all=False), result.allocation).feasible
        report = result.info["comms"]
        assert all(len(m) == 1 for m in result.allocation.coalitions.values())
        needs = {problem.target_ids[j] for j in range(problem.n_targets)
                 if not np.all(problem.resources >= problem.requirement[j], axis=1).any()}
        assert set(report["needs_coalition"]) == needs
        assert needs <= set(report["unallocated"])
        assert set(report["unallocated"]) == {problem.target_ids[j]
                                              for j in result.allocation.unserved}


def test_cbba_converges_to_one_winner_per_target_under_loss() -> None:
    problem = with_positions(random_problem(2, 6, 8), 2)
    perfect = allocate(problem, "cbba")
    lossy = allocate(problem, "cbba", seed=3, loss=0.3, delay=[0.0, 0.1], timeout=0.2)
    again = allocate(problem, "cbba", seed=3, loss=0.3, delay=[0.0, 0.1], timeout=0.2)
    assert lossy.allocation == again.allocation
    for result in (perfect, lossy):
        assert evaluate(replace(problem, serve_all=False), result.allocation).feasible
    assert lossy.info["comms"]["messages_lost"] > 0 == perfect.info["comms"]["messages_lost"]
    # With perfect links the bids agree: no two UAVs left believing they won one target.
    assert perfect.info["comms"]["conflicts"] == []


def test_solve_reads_the_comms_table_and_writes_the_report(tmp_path: Path, capsys) -> None:
    import json

    from missionopt.cli import main

    doc = scenario_to_dict(load_scenario(MODELS / "paper_5_2.toml"))
    doc["comms"] = {"graph": "complete", "loss": 0.2, "delay": [0.0, 0.1], "timeout": 0.2}
    save_scenario(scenario_from_dict(doc, "c.toml"), tmp_path / "c.toml")
    out = tmp_path / "r.json"
    code = main(["solve", str(tmp_path / "c.toml"), "--allocator", "negotiation-dist",
                 "--estimator", "straight", "--planner", "none", "--json", str(out)])
    report = json.loads(out.read_text())["comms"]
    assert code in (0, 3)
    assert report["model"]["loss"] == 0.2 and report["messages_lost"] > 0
    for key in ("messages_sent", "messages_delivered", "bytes", "consensus_time",
                "decision_time", "conflicts"):
        assert key in report
    assert "comms:" in capsys.readouterr().out
