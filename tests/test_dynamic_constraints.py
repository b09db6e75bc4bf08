"""simulate under the model beyond the paper: target_window events, and the windows and rules
carried into the residual problems (docs/dynamic.md)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from missionopt.dynamic import MissionState, simulate_mission
from missionopt.dynamic.engine import Commitment, Served
from missionopt.dynamic.result import scenario_at
from missionopt.pipeline import SolveOptions
from missionopt.scenario import Rule, check_scenario, scenario_from_dict

DATA = Path(__file__).resolve().parent / "data" / "dynamic_small.toml"


def _scenario(events: list[dict[str, Any]] | None = None, **target_fields: dict[str, Any]):
    doc = tomllib.loads(DATA.read_text())
    for target in doc["targets"]:
        target.update(target_fields.get(target["id"], {}))
    doc["events"] = events or []
    return scenario_from_dict(doc, "dynamic_small.toml")


def test_a_target_window_event_retimes_the_coalition_into_the_window() -> None:
    options = SolveOptions(estimator="straight", allocator="brute", planner="cpso", seed=3)
    event = {"t": 5.0, "kind": "target_window", "target": "T1", "earliest": 45.0}
    scenario = _scenario([event], T3={"service": 2.0})
    result = simulate_mission(scenario, options, clairvoyant=False)
    doc = result.to_json()
    assert doc["planned"]["arrival_times"]["T1"] < 40.0  # the event moves it
    (replan,) = doc["replans"]
    assert replan["policy"]["retimed"] == ["T1"]
    served = doc["achieved"]["targets"]["T1"]
    for t in served["arrivals"].values():
        assert t == pytest.approx(45.0, abs=1e-6)
    assert doc["events"][0]["kind"] == "target_window"
    # Members fly (loiter) while they serve T3: its 2 s count as flown.
    state = result.engine.state
    for uav, t in doc["achieved"]["targets"]["T3"]["arrivals"].items():
        speed = state.scenario.uav(uav).speed
        assert state.flown(uav, t + 2.0) - state.flown(uav, t) == pytest.approx(2.0 * speed)
    # Replayed events (the figures' scenario at t) change the window too.
    assert scenario_at(scenario, 4.0).targets[0].earliest == 0.0
    assert scenario_at(scenario, 6.0).targets[0].earliest == 45.0
    assert scenario_at(scenario, 6.0).targets[0].latest == math.inf


def test_windows_and_rules_carry_over_to_the_residual_problem_shifted_to_tau() -> None:
    base = _scenario(T2={"earliest": 30.0, "latest": 60.0}, T3={"latest": 10.0})
    scenario = replace(base, constraints=(
        Rule("precedence", before="T1", after="T2", gap=15.0),
        Rule("forbid", uav="C", target="T3"),
        Rule("require", uav="D", target="T2"),
        Rule("max_targets", count=2),
    ))
    state = MissionState.initial(scenario)
    state.served["T1"] = Served("T1", ("A",), {"A": 18.0}, {})
    tau = 20.0
    uavs = list(state.uavs.values())
    open_targets = [state.targets["T2"], state.targets["T3"]]
    notes: list[str] = []
    targets, rules = state.rules_from(tau, uavs, open_targets, notes)
    by_id = {t.id: t for t in targets}
    assert set(by_id) == {"T2"}  # T3's latest time (10 s) has passed
    assert "latest" in state.reasons["T3"]
    # T1 was served at 18 s: T2 at least 18 + 15 - 20 = 13 s from tau (its window says 10).
    assert by_id["T2"].earliest == pytest.approx(13.0)
    assert by_id["T2"].latest == pytest.approx(40.0)
    kinds = sorted((r.kind, r.uav, r.count) for r in rules)
    assert ("require", "D", None) in kinds
    assert not any(r.kind == "precedence" for r in rules)  # satisfied, turned into a window
    assert not any(r.kind == "forbid" for r in rules)  # T3 is gone
    counts = {r.uav: r.count for r in rules if r.kind == "max_targets"}
    assert counts == {"A": 1, "B": 2, "C": 2, "D": 2}  # A has served one of its two
    residual = replace(state.current_scenario(uavs, targets, False), constraints=rules)
    check_scenario(residual)
    # A UAV committed to as many targets as it may serve is forbidden every new one.
    state.pending["T2"] = Commitment("T2", ("A",), {}, 30.0)
    _, rules = state.rules_from(tau, uavs, [state.targets["T3"]], [])
    assert Rule("forbid", uav="A") in rules
