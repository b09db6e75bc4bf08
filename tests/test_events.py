"""[[events]] in scenario files: parsing, the one-line errors, writing, and solve's warning."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from missionopt.cli import main
from missionopt.dynamic import Piece, simulate_mission
from missionopt.dynamic.flight import TRACK_DS, replay_rows
from missionopt.geometry import PHPath
from missionopt.pipeline import SolveOptions
from missionopt.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "models" / "paper_5_1.toml"

EVENTS: list[dict[str, Any]] = [
    {"t": 25.0, "kind": "target_appears",
     "target": {"id": "T3", "position": [1200.0, 2700.0], "requirement": [1, 1], "value": 80.0}},
    {"t": 20.0, "kind": "uav_lost", "uav": "U4"},
    {"t": 30.0, "kind": "target_moves", "target": "T3", "position": [1300.0, 2700.0]},
    {"t": 30.0, "kind": "target_value", "target": "T1", "value": 50.0},
    {"t": 31.0, "kind": "obstacle_appears",
     "obstacle": {"circle": {"center": [400.0, 400.0], "radius": 100.0}}},
    {"t": 32.0, "kind": "speed_change", "uav": "U1", "speed": 40.0},
    {"t": 40.0, "kind": "target_removed", "target": "T3"},
]


def _doc(events: list[dict[str, Any]]) -> dict[str, Any]:
    doc = tomllib.loads(PAPER.read_text())
    doc["events"] = copy.deepcopy(events)
    return doc


def test_every_kind_parses_in_time_order_and_round_trips(tmp_path: Path) -> None:
    scenario = scenario_from_dict(_doc(EVENTS), "x.toml")
    assert [e.t for e in scenario.events] == sorted(e["t"] for e in EVENTS)
    assert {e.kind for e in scenario.events} == {e["kind"] for e in EVENTS}
    appears = next(e for e in scenario.events if e.kind == "target_appears")
    assert appears.target == "T3" and appears.new_target is not None
    assert appears.new_target.requirement == (1, 1)
    for suffix in (".toml", ".json"):
        save_scenario(scenario, tmp_path / f"s{suffix}")
        assert load_scenario(tmp_path / f"s{suffix}") == scenario
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario


def test_a_target_appearing_may_be_named_at_the_same_time() -> None:
    events = [EVENTS[0], {"t": 25.0, "kind": "target_value", "target": "T3", "value": 1.0}]
    assert len(scenario_from_dict(_doc(events[::-1])).events) == 2


@pytest.mark.parametrize(("event", "field", "problem"), [
    ({"t": -1.0, "kind": "uav_lost", "uav": "U4"}, "events[0].t", "must be >= 0"),
    ({"t": 1.0, "kind": "uav_lost", "uav": "U9"}, "events[0].uav", "unknown UAV 'U9'"),
    ({"t": 1.0, "kind": "explode", "uav": "U4"}, "events[0].kind", "unknown kind 'explode'"),
    ({"t": 1.0, "kind": "speed_change", "uav": "U4"}, "events[0].speed", "missing"),
    ({"kind": "uav_lost", "uav": "U4"}, "events[0].t", "missing"),
    ({"t": 1.0, "kind": "uav_lost", "uav": "U4", "speed": 3.0}, "events[0].speed",
     "unknown key"),
    ({"t": 1.0, "kind": "target_removed", "target": "T7"}, "events[0].target",
     "unknown target 'T7'"),
    ({"t": 1.0, "kind": "target_moves", "target": "T1", "position": [800.0, 1000.0]},
     "events[0].position", "inside obstacles[1]"),
    ({"t": 1.0, "kind": "target_appears", "target": {
        "id": "T1", "position": [10.0, 10.0], "requirement": [1, 1], "value": 1.0}},
     "events[0].target.id", "duplicate target id 'T1'"),
    ({"t": 1.0, "kind": "target_appears", "target": {
        "id": "T5", "position": [10.0, 10.0], "requirement": [1], "value": 1.0}},
     "events[0].target.requirement", "has 1 resource types"),
    ({"t": 1.0, "kind": "target_appears", "target": {
        "id": "T5", "position": [2500.0, 2000.0], "requirement": [1, 1], "value": 1.0}},
     "events[0].target.position", "inside obstacles[0]"),
    ({"t": 1.0, "kind": "obstacle_appears", "obstacle": {
        "circle": {"center": [1500.0, 1600.0], "radius": 50.0}}},
     "events[0].obstacle", "covers target 'T1'"),
    ({"t": 1.0, "kind": "obstacle_appears", "obstacle": {"polygon": [[0, 0], [1, 1]]}},
     "events[0].obstacle.polygon", "at least 3 vertices"),
    ({"t": 1.0, "kind": "target_value", "target": "T1", "value": -3.0}, "events[0].value",
     "must be >= 0"),
])
def test_bad_event_is_one_line_naming_the_field(event: dict[str, Any], field: str,
                                                problem: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(_doc([event]), "m.toml")
    assert info.value.field == field
    assert problem in info.value.problem
    assert str(info.value).startswith(f"m.toml: {field}: ") and "\n" not in str(info.value)


def test_events_are_checked_along_the_timeline() -> None:
    lost_twice = [{"t": 1.0, "kind": "uav_lost", "uav": "U4"},
                  {"t": 2.0, "kind": "speed_change", "uav": "U4", "speed": 10.0}]
    with pytest.raises(ScenarioError, match=r"events\[1\].uav: UAV 'U4' is lost before"):
        scenario_from_dict(_doc(lost_twice))
    removed = [{"t": 5.0, "kind": "target_value", "target": "T2", "value": 1.0},
               {"t": 2.0, "kind": "target_removed", "target": "T2"}]
    with pytest.raises(ScenarioError, match=r"events\[0\].target: target 'T2' is removed"):
        scenario_from_dict(_doc(removed))
    # An obstacle that appears later blocks later arrivals of targets, not earlier ones.
    later = [{"t": 1.0, "kind": "obstacle_appears",
              "obstacle": {"circle": {"center": [100.0, 2900.0], "radius": 80.0}}},
             {"t": 2.0, "kind": "target_appears", "target": {
                 "id": "T5", "position": [100.0, 2900.0], "requirement": [1, 1], "value": 1.0}}]
    with pytest.raises(ScenarioError, match="an obstacle that appeared earlier"):
        scenario_from_dict(_doc(later))
    assert len(scenario_from_dict(_doc([later[1]])).events) == 1


def test_solve_ignores_events_with_one_warning_line(tmp_path: Path, capsys) -> None:
    path = tmp_path / "ev.toml"
    save_scenario(scenario_from_dict(_doc(EVENTS[:2])), path)
    code = main(["solve", str(path), "--estimator", "straight", "--planner", "none"])
    err = capsys.readouterr().err
    assert code == 0
    assert err.count("\n") == 1 and "events: 2 [[events]] ignored by solve" in err


def _ring(center: tuple[float, float], radius: float = 200.0) -> list[dict[str, Any]]:
    """16 overlapping circles round ``center``: a closed ring with free space inside."""
    return [{"circle": {"center": [center[0] + radius * math.cos(2 * math.pi * k / 16),
                                   center[1] + radius * math.sin(2 * math.pi * k / 16)],
                        "radius": 40.0}} for k in range(16)]


POPUP = {"id": "T3", "position": [1200.0, 2700.0], "requirement": [1, 1], "value": 80.0}


def _ringed(events: list[dict[str, Any]]) -> dict[str, Any]:
    doc = _doc(events)
    doc["obstacles"] += _ring((1200.0, 2700.0))
    return doc


def test_a_ring_of_obstacles_alone_is_valid() -> None:
    assert len(scenario_from_dict(_ringed([])).obstacles) == 18
    outside = copy.deepcopy(POPUP) | {"position": [1200.0, 2300.0]}
    assert scenario_from_dict(_ringed([{"t": 5.0, "kind": "target_appears", "target": outside}]))


@pytest.mark.parametrize(("doc", "field", "problem"), [
    (_ringed([{"t": 25.0, "kind": "target_appears", "target": POPUP}]),
     "events[0].target.position", "(1200.0, 2700.0) is enclosed by obstacles: no UAV can reach "
     "it (obstacles in force at t = 25 s)"),
    (_ringed([{"t": 9.0, "kind": "uav_lost", "uav": "U4"},
              {"t": 10.0, "kind": "target_moves", "target": "T1", "position": [1200.0, 2700.0]}]),
     "events[1].position", "(1200.0, 2700.0) is enclosed by obstacles"),
    # The ring closes with its last circle: that event is named.
    (_doc([{"t": 5.0 + (k == 9), "kind": "obstacle_appears", "obstacle": o}
           for k, o in enumerate(_ring((1500.0, 1600.0)))]),
     "events[9].obstacle", "with it, target 'T1' at (1500.0, 1600.0) is enclosed by obstacles: "
     "no UAV can reach it (obstacles in force at t = 6 s)"),
    # One obstacle round a target, open only by a slit narrower than the safety margin.
    (_doc([{"t": 3.0, "kind": "obstacle_appears", "obstacle": {"polygon": [
        [1500, 1400], [1700, 1400], [1700, 1800], [1300, 1800], [1300, 1400], [1495, 1400],
        [1495, 1450], [1350, 1450], [1350, 1750], [1650, 1750], [1650, 1450], [1500, 1450]]}}]),
     "events[0].obstacle", "with it, target 'T1' at (1500.0, 1600.0) can be reached only "
     "through gaps narrower than the safety margin"),
    # A wall across the region cuts T1 off from every UAV's start.
    (_doc([{"t": 3.0, "kind": "obstacle_appears", "obstacle": {"polygon": [
        [0, 1200], [3200, 1200], [3200, 1250], [0, 1250]]}},
           {"t": 2.0, "kind": "obstacle_appears", "obstacle": {"polygon": [
               [0, 1900], [3200, 1900], [3200, 1950], [0, 1950]]}}]),
     "events[0].obstacle", "with it, target 'T1' at (1500.0, 1600.0) is enclosed"),
    # A gap narrower than the safety margin is closed for the planners.
    (_doc([{"t": 3.0, "kind": "obstacle_appears", "obstacle": {"polygon": [
        [0, 1200], [3200, 1200], [3200, 1250], [0, 1250]]}},
           {"t": 2.0, "kind": "obstacle_appears", "obstacle": {"polygon": [
               [0, 1900], [1000, 1900], [1000, 1950], [0, 1950]]}},
           {"t": 2.0, "kind": "obstacle_appears", "obstacle": {"polygon": [
               [1015, 1900], [3200, 1900], [3200, 1950], [1015, 1950]]}}]),
     "events[0].obstacle", "gaps narrower than the safety margin (10 m"),
    ({**_doc([{"t": 1.0, "kind": "speed_change", "uav": "U1", "speed": 1e-9}])},
     "events[0].speed", "must be >= 0.001"),
    (_doc([{"t": 1.0, "kind": "speed_change", "uav": "U1", "speed": 1e300}]),
     "events[0].speed", "must be <= 100000"),
    (_doc([{"t": 1.0, "kind": "target_value", "target": "T1", "value": 1e300}]),
     "events[0].value", "must be <= 1e+12"),
])
def test_unflyable_events_are_refused_on_load(tmp_path: Path, capsys, doc: dict[str, Any],
                                              field: str, problem: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(doc, "m.toml")
    assert info.value.field == field and problem in info.value.problem
    path = tmp_path / "m.json"
    path.write_text(json.dumps(doc))
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: {field}: " in err


def test_an_obstacle_may_close_round_a_removed_target() -> None:
    events = [{"t": 5.0, "kind": "obstacle_appears", "obstacle": o}
              for o in _ring((1500.0, 1600.0))]
    events.append({"t": 5.0, "kind": "target_removed", "target": "T1"})
    assert len(scenario_from_dict(_doc(events)).events) == 17


SMALL = ROOT / "tests" / "data" / "dynamic_small.toml"
FLY = SolveOptions(estimator="straight", allocator="negotiation", planner="cpso", seed=3)


def _small(events: list[dict[str, Any]]) -> Scenario:
    doc = tomllib.loads(SMALL.read_text())
    doc["events"] = copy.deepcopy(events)
    return scenario_from_dict(doc, "dynamic_small.toml")


def test_track_rows_grow_with_the_metres_flown_not_the_inverse_speed() -> None:
    line = PHPath.from_list([[[20.0 * k, 0.0] for k in range(6)]])  # straight, 100 m
    fast = replay_rows([Piece(line, 0.0, 50.0, "T")])
    assert len(fast) == 21 and np.allclose(np.diff(fast[:, 0]), 0.1)  # every 0.1 s
    slow = replay_rows([Piece(line, 3.05, 1e-3, "T")])
    assert len(slow) <= 100 / TRACK_DS + 2
    assert slow[-1, 0] == pytest.approx(3.05 + 1e5) and slow[-1, 1] == pytest.approx(100.0)
    # The rows sit on a grid of the speed alone: a cut later keeps the rows before it.
    cut, _ = Piece(line, 3.05, 1e-3, "T").split(5e4)
    assert cut is not None
    early = replay_rows([cut])
    np.testing.assert_array_equal(early[:-1, 0], slow[:len(early) - 1, 0])
    np.testing.assert_allclose(early[:-1], slow[:len(early) - 1], rtol=0, atol=1e-9)


def test_a_uav_slowed_to_a_crawl_is_released_within_bounded_memory() -> None:
    # B alone serves T3; at 1e-3 m/s its last 700 m would take 7e5 s: 7e6 rows of track.
    result = simulate_mission(_small([{"t": 5.0, "kind": "speed_change", "uav": "B",
                                       "speed": 1e-3}]), FLY, clairvoyant=False)
    rows = {u: len(r) for u, r in result.tracks.items()}
    assert sum(rows.values()) < 5000, rows
    assert result.tracks["B"][-1, 0] <= result.engine.horizon
    (replan,) = result.engine.replans
    assert "T3" in replan.policy["released"]
    assert any("past the flight horizon" in note for note in replan.notes)
    doc = result.to_json()
    assert "T3" in doc["achieved"]["unserved"]


def test_a_target_walled_off_in_flight_is_unserved_with_the_reason() -> None:
    # T5 pops up beside A's start, reachable from it; a ring closes round both when A has
    # long left: no UAV can reach T5 any more.
    ring = [{"t": 20.0, "kind": "obstacle_appears", "obstacle": o}
            for o in _ring((160.0, 160.0), radius=150.0)]
    popup = {"t": 10.0, "kind": "target_appears", "target": {
        "id": "T5", "position": [200.0, 220.0], "requirement": [1, 0], "value": 50.0}}
    doc = simulate_mission(_small([popup, *ring]), FLY, clairvoyant=False).to_json()
    assert "is enclosed by obstacles: no UAV can reach it" in doc["achieved"]["unserved"]["T5"]
    assert doc["achieved"]["targets"]


def test_a_failed_replan_names_the_file_and_event_and_keeps_the_flight(
        tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    from missionopt.budget import Budget
    from missionopt.dynamic.engine import Engine

    def fail(self: Engine, tau: float, notes: list[str], budget: Budget) -> list[str]:
        raise ScenarioError("<scenario>", "targets[0].position", "something unplannable")

    monkeypatch.setattr(Engine, "_residual", fail)
    path, out = tmp_path / "m.toml", tmp_path / "out" / "m.json"
    events = [{"t": 9.0, "kind": "target_value", "target": "T1", "value": 3.0},
              {"t": 8.0, "kind": "uav_lost", "uav": "B"}]
    doc = tomllib.loads(SMALL.read_text()) | {"events": events}
    path.write_text(_toml(doc))
    code = main(["simulate", str(path), "--estimator", "straight", "--allocator",
                 "negotiation", "--seed", "3", "--no-clairvoyant", "--json", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.err == (f"missionopt: error: {path}: events[1]: the replan at t = 8 s "
                            "(uav_lost B) failed: something unplannable\n")
    flown = json.loads(out.read_text())
    assert flown["achieved"]["stopped"]["t"] == 8.0
    assert max(row[0] for rows in flown["tracks"].values() for row in rows) <= 8.0 + 1e-9
    assert flown["events"][0]["kind"] == "uav_lost"


def _toml(doc: dict[str, Any]) -> str:
    from missionopt.scenario.io import _to_toml

    return _to_toml(doc)


def test_a_pop_up_after_the_horizon_is_unserved_and_has_no_clairvoyant_value() -> None:
    late = {"t": 20000.0, "kind": "target_appears", "target": {
        "id": "T5", "position": [500.0, 500.0], "requirement": [1, 0], "value": 50.0}}
    result = simulate_mission(_small([late]), FLY)  # e^(0.05 * 20000) overflows a float
    achieved = result.achieved
    assert "free before the flight horizon (3600 s)" in achieved["unserved"]["T5"]
    assert achieved["clairvoyant_utility"] is None
    assert "would be worth more than 1e+12 at t = 0" in achieved["clairvoyant_notes"][0]
    assert set(achieved["targets"]) == {"T1", "T2", "T3"}


def test_simulate_refuses_an_unflyable_event_before_flying(tmp_path: Path, capsys) -> None:
    path, out = tmp_path / "ring.json", tmp_path / "out.json"
    path.write_text(json.dumps(_ringed([{"t": 25.0, "kind": "target_appears",
                                         "target": POPUP}])))
    assert main(["simulate", str(path), "--json", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and not out.exists()
    assert captured.err == (f"missionopt: error: {path}: events[0].target.position: "
                            "(1200.0, 2700.0) is enclosed by obstacles: no UAV can reach it "
                            "(obstacles in force at t = 25 s)\n")
