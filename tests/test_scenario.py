"""Scenario model: loading, validation errors, save/load round trip."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from missionopt.scenario import (
    UAV,
    Params,
    Scenario,
    ScenarioError,
    Target,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.mark.parametrize("path", sorted(MODELS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_models_load_and_round_trip(path: Path, tmp_path: Path) -> None:
    scenario = load_scenario(path)
    for suffix in (".toml", ".json"):
        out = tmp_path / f"copy{suffix}"
        save_scenario(scenario, out)
        assert load_scenario(out) == scenario


def test_paper_5_1_tables() -> None:
    s = load_scenario(MODELS / "paper_5_1.toml")
    assert [u.id for u in s.uavs] == ["U1", "U2", "U3", "U4", "U5", "U6"]
    assert s.uav("U3").heading == pytest.approx(3 * 3.141592653589793 / 4)
    assert s.uav("U6").heading == pytest.approx(-3 * 3.141592653589793 / 4)
    assert s.target("T2").requirement == (5, 4)
    assert s.params.length_unit == 1000.0
    assert all(u.speed == 50.0 and u.min_turn_radius == 50.0 for u in s.uavs)


def test_defaults_apply_and_overrides_win() -> None:
    s = load_scenario(MODELS / "forest_fire.toml")
    assert s.uav("tanker-1").speed == 35.0
    assert s.uav("bomber-1").speed == 40.0


def _minimal() -> dict:
    return {
        "name": "t",
        "region": {"bounds": [0, 0, 100, 100]},
        "uavs": [{"id": "A", "position": [1, 1], "heading": 0.0, "resources": [1, 1]}],
        "targets": [{"id": "T", "position": [50, 50], "requirement": [1, 0], "value": 10}],
    }


def test_error_message_names_file_field_and_problem() -> None:
    doc = _minimal()
    doc["uavs"][0]["resources"] = [1, -2]
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(doc, "x.toml")
    assert str(err.value) == "x.toml: uavs[0].resources[1]: must be >= 0, got -2"
    assert "\n" not in str(err.value)


def test_unknown_key_is_refused() -> None:
    doc = _minimal()
    doc["targets"][0]["colour"] = "red"
    with pytest.raises(ScenarioError, match=r"targets\[0\]\.colour: unknown key"):
        scenario_from_dict(doc, "x")


def test_enclosed_target_is_refused() -> None:
    doc = _minimal()
    doc["obstacles"] = [{"polygon": [[40, 40], [60, 40], [60, 60], [40, 60]]},
                        {"circle": {"center": [50, 50], "radius": 5}}]
    doc["obstacles"] = [{"polygon": [[30, 30], [70, 30], [70, 70], [30, 70], [30, 30],
                                     [45, 45], [45, 55], [55, 55], [55, 45], [45, 45]]}]
    with pytest.raises(ScenarioError):
        scenario_from_dict(doc, "x")
    ring = [{"polygon": [[30, 30], [70, 30], [70, 35], [30, 35]]},
            {"polygon": [[30, 65], [70, 65], [70, 70], [30, 70]]},
            {"polygon": [[30, 30], [35, 30], [35, 70], [30, 70]]},
            {"polygon": [[65, 30], [70, 30], [70, 70], [65, 70]]}]
    doc["obstacles"] = ring
    with pytest.raises(ScenarioError, match=r"targets\[0\]\.position: .* enclosed"):
        scenario_from_dict(doc, "x")


def test_json_nan_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    text = json.dumps(_minimal()).replace('"value": 10', '"value": NaN')
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"bad\.json"):
        load_scenario(path)


_ids = st.text(alphabet="abcdefgh", min_size=1, max_size=4)
_coord = st.floats(0, 1000, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(_coord, _coord, st.floats(-3.14, 3.14),
                          st.lists(st.integers(0, 9), min_size=2, max_size=2)),
                min_size=1, max_size=5),
       st.lists(st.tuples(_coord, _coord, st.lists(st.integers(0, 9), min_size=2, max_size=2),
                          st.floats(0, 500)), min_size=1, max_size=5),
       st.booleans())
def test_save_load_round_trip(uavs, targets, serve_all) -> None:
    scenario = Scenario(
        name="prop", params=Params(serve_all=serve_all), region=(0.0, 0.0, 1000.0, 1000.0),
        uavs=tuple(UAV(f"U{k}", (x, y), h, tuple(r)) for k, (x, y, h, r) in enumerate(uavs)),
        targets=tuple(Target(f"T{k}", (x, y), tuple(r), v)
                      for k, (x, y, r, v) in enumerate(targets)))
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario
