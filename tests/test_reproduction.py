"""The paper's Sections 5.1 and 5.2, locked: the coalitions it reports follow from our
reconstructed scenarios with the paper's method."""

from __future__ import annotations

from pathlib import Path

import pytest

from missionopt.pipeline import SolveOptions, plan
from missionopt.scenario import load_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"


def coalitions(mission) -> dict[str, frozenset[str]]:
    return {t: frozenset(m)
            for t, m in mission.allocation.to_ids(mission.problem)["coalitions"].items()}


@pytest.fixture(scope="module")
def paper_5_1():
    return plan(load_scenario(MODELS / "paper_5_1.toml"), SolveOptions(seed=0))


def test_section_5_1_default_method_forms_the_papers_coalitions(paper_5_1) -> None:
    assert coalitions(paper_5_1) == {"T1": frozenset({"U2", "U4", "U5"}),
                                     "T2": frozenset({"U1", "U3", "U4"})}
    sequences = paper_5_1.allocation.to_ids(paper_5_1.problem)["sequences"]
    assert sequences["U4"] == ["T1", "T2"]
    assert sequences["U6"] == []
    assert paper_5_1.result.rounds[0]["manager"] == "U5"
    assert paper_5_1.result.rounds[1]["manager"] == "U3"


def test_section_5_1_plan_is_flyable_clear_and_simultaneous(paper_5_1) -> None:
    from missionopt.geometry import World

    world = World.from_scenario(paper_5_1.scenario, margin=0.0)
    assert paper_5_1.planned is not None and paper_5_1.planned.feasible
    for j, coalition_plan in paper_5_1.coalition_plans.items():
        assert coalition_plan.synchronised, coalition_plan.message
        assert coalition_plan.spread <= 0.020
        for i, path in coalition_plan.paths.items():
            radius = paper_5_1.scenario.uavs[i].min_turn_radius
            assert path.max_curvature() <= (1 / radius) * (1 + 1e-6)
            assert world.path_clear(path, spacing=1.0), (j, i)


@pytest.mark.parametrize(("estimator", "expected"), [
    ("straight", {"T1": frozenset({"U1", "U3"}), "T2": frozenset({"U2", "U4"})}),
    ("ph-pso", {"T1": frozenset({"U3", "U4"}), "T2": frozenset({"U1", "U2"})}),
])
def test_section_5_2_estimators_decide_the_coalitions(estimator, expected) -> None:
    mission = plan(load_scenario(MODELS / "paper_5_2.toml"),
                   SolveOptions(estimator=estimator, planner="none", seed=0))
    assert coalitions(mission) == expected


def test_section_5_1_later_rounds_use_real_arrival_headings(paper_5_1) -> None:
    assert "reestimated" in paper_5_1.result.rounds[0]
    # The estimates the second round used start from the planned arrival poses at T1, so the
    # estimated and planned mission times agree closely.
    assert paper_5_1.estimated.mission_time == pytest.approx(
        paper_5_1.planned.mission_time, rel=0.01)
