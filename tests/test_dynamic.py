"""missionopt.dynamic: events in flight, replanning, and what was achieved (docs/dynamic.md)."""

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
from missionopt.dynamic import simulate_mission
from missionopt.pipeline import SolveOptions, plan
from missionopt.scenario import load_scenario, save_scenario, scenario_from_dict

DATA = Path(__file__).resolve().parent / "data" / "dynamic_small.toml"
OPTIONS = SolveOptions(estimator="straight", allocator="negotiation", planner="cpso", seed=3)

LOST = {"t": 8.0, "kind": "uav_lost", "uav": "B"}
APPEARS = {"t": 12.0, "kind": "target_appears",
           "target": {"id": "T4", "position": [300.0, 1500.0], "requirement": [0, 1],
                      "value": 70.0}}
LATER = [{"t": 14.0, "kind": "target_moves", "target": "T2", "position": [1350.0, 1200.0]},
         {"t": 14.0, "kind": "target_value", "target": "T1", "value": 120.0},
         {"t": 15.0, "kind": "speed_change", "uav": "A", "speed": 45.0},
         {"t": 16.0, "kind": "obstacle_appears",
          "obstacle": {"circle": {"center": [1700.0, 300.0], "radius": 100.0}}}]


def _scenario(events: list[dict[str, Any]]):
    doc = tomllib.loads(DATA.read_text())
    doc["events"] = copy.deepcopy(events)
    return scenario_from_dict(doc, "dynamic_small.toml")


def _run(events: list[dict[str, Any]], options: SolveOptions = OPTIONS, **kwargs: Any):
    return simulate_mission(_scenario(events), options, **kwargs).to_json()


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, Any]]:
    return {"none": _run([], clairvoyant=False), "lost": _run([LOST], clairvoyant=False),
            "two": _run([LOST, APPEARS]), "all": _run([LOST, APPEARS, *LATER],
                                                      clairvoyant=False)}


def _rows(doc: dict[str, Any], uav: str) -> np.ndarray:
    return np.asarray(doc["tracks"].get(uav, []), dtype=float).reshape(-1, 5)


def _check_invariants(doc: dict[str, Any], scenario) -> None:
    achieved = doc["achieved"]
    # No target served twice: one arrival per member, and no other UAV ever arrives there.
    arrivals_at: dict[str, list[str]] = {}
    for uav, entry in doc["flown"]["paths"].items():
        for leg in entry["legs"]:
            if not leg["cut"]:
                arrivals_at.setdefault(leg["target"], []).append(uav)
    for target, uavs in arrivals_at.items():
        assert len(uavs) == len(set(uavs))
        if target in achieved["targets"]:
            assert sorted(uavs) == sorted(achieved["targets"][target]["members"])
    assert not set(achieved["targets"]) & set(achieved["unserved"])
    # Resources never negative, every served requirement covered.
    carried = {u.id: np.array(u.resources) for u in scenario.uavs}
    need = {t.id: np.array(t.requirement) for t in scenario.targets}
    need.update({e.target: np.array(e.new_target.requirement) for e in scenario.events
                 if e.kind == "target_appears"})
    for target, entry in achieved["targets"].items():
        given = sum((np.array(c) for c in entry["consumption"].values()), 0)
        assert np.all(given >= need[target])
        for uav, c in entry["consumption"].items():
            carried[uav] = carried[uav] - np.array(c)
            assert uav in entry["members"]
    assert all(np.all(left >= 0) for left in carried.values())
    # A lost UAV stops at its loss and is in no coalition planned after it.
    for uav, t_lost in achieved["lost"].items():
        assert np.all(_rows(doc, uav)[:, 0] <= t_lost + 1e-9)
        for replan in doc["replans"]:
            if replan["t"] >= t_lost:
                for target, members in replan["coalitions"].items():
                    served_before = (target in achieved["targets"]
                                     and achieved["targets"][target]["time"] <= t_lost)
                    assert uav not in members or served_before
    # Coalitions arrive together.
    assert all(entry["spread"] < 1e-3 for entry in achieved["targets"].values())


def test_no_events_flies_exactly_the_solve_plan(runs) -> None:
    doc = runs["none"]
    solved = plan(_scenario([]), OPTIONS).to_json()
    for key in ("coalitions", "sequences", "unserved", "consumption", "utility", "paths",
                "planned_utility", "arrival_times", "planned", "feasible", "status"):
        assert doc[key] == solved[key], key
    assert doc["events"] == [] and doc["replans"] == []
    achieved = doc["achieved"]
    assert set(achieved["targets"]) == set(solved["coalitions"])
    assert achieved["utility"] == pytest.approx(solved["planned_utility"], abs=1e-6)
    for target, members in solved["planned"]["member_arrival_times"].items():
        assert achieved["targets"][target]["arrivals"] == pytest.approx(members, abs=1e-9)


def test_a_replan_never_changes_the_past(runs) -> None:
    for earlier, later, tau in (("none", "lost", LOST["t"]), ("lost", "two", APPEARS["t"]),
                                ("two", "all", LATER[0]["t"])):
        for uav in runs[earlier]["tracks"]:
            a, b = _rows(runs[earlier], uav), _rows(runs[later], uav)
            past_a, past_b = a[a[:, 0] < tau - 1e-9], b[b[:, 0] < tau - 1e-9]
            assert len(past_a) > 10
            np.testing.assert_array_equal(past_a, past_b)


def test_invariants_hold_through_every_kind_of_event(runs) -> None:
    for name, events in (("lost", [LOST]), ("two", [LOST, APPEARS]),
                         ("all", [LOST, APPEARS, *LATER])):
        _check_invariants(runs[name], _scenario(events))
    doc = runs["all"]
    assert [e["kind"] for e in doc["events"]] == [
        "uav_lost", "target_appears", "target_moves", "target_value", "speed_change",
        "obstacle_appears"]
    assert [r["t"] for r in doc["replans"]] == [8.0, 12.0, 14.0, 15.0, 16.0]
    for replan in doc["replans"]:
        assert set(replan) >= {"t", "trigger", "coalitions", "sequences", "runtime",
                               "planned_utility"}
    # The moved target's coalition is re-timed (same members, new paths) or re-negotiated.
    moved = doc["replans"][2]["policy"]
    assert "T2" in moved["retimed"] + moved["released"] + moved["dropped"] or (
        "T2" in doc["achieved"]["targets"]
        and doc["achieved"]["targets"]["T2"]["time"] <= 14.0)


def test_lost_member_policy_and_unserved_reasons(runs) -> None:
    doc = runs["two"]
    first = doc["replans"][0]
    assert first["trigger"] == "uav_lost B"
    initial = doc["coalitions"]
    with_b = [t for t, members in initial.items() if "B" in members]
    assert with_b  # B had work to do, which the replan had to deal with
    assert set(with_b) <= set(first["policy"]["repaired"] + first["policy"]["released"])
    kept = [t for t, members in initial.items() if "B" not in members]
    assert set(kept) <= set(first["policy"]["kept"])
    achieved = doc["achieved"]
    assert "T4" in achieved["targets"]  # the pop-up is served by what is left
    for target, reason in achieved["unserved"].items():
        assert reason and target not in achieved["targets"]
    # Kept coalitions keep their arrival times.
    for target in kept:
        planned = max(doc["planned"]["member_arrival_times"][target].values())
        assert achieved["targets"][target]["time"] == pytest.approx(planned, abs=1e-9)
    assert achieved["utility"] == pytest.approx(sum(
        t["utility"] for t in achieved["targets"].values()))
    # The hindsight plan knows B is lost and where T4 appears: regret is a number.
    assert achieved["clairvoyant_utility"] is not None
    assert achieved["regret"] == pytest.approx(achieved["clairvoyant_utility"]
                                               - achieved["utility"])


def _without_runtimes(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_runtimes(v) for k, v in value.items()
                if k not in ("runtime", "timings", "replan_runtime", "max_replan_runtime")}
    if isinstance(value, list):
        return [_without_runtimes(v) for v in value]
    return value


def test_same_seed_same_json(runs) -> None:
    again = _run([LOST, APPEARS, *LATER], clairvoyant=False)
    assert json.dumps(_without_runtimes(again), sort_keys=True) == json.dumps(
        _without_runtimes(runs["all"]), sort_keys=True)


@pytest.mark.parametrize("allocator", ["lns", "milp"])
def test_residual_problems_go_through_other_allocators(allocator: str) -> None:
    options = SolveOptions(estimator="straight", allocator=allocator, planner="cpso", seed=1,
                           time_limit=8.0)
    doc = _run([LOST, APPEARS], options, clairvoyant=False)
    _check_invariants(doc, _scenario([LOST, APPEARS]))
    assert doc["solver"]["allocator"] == allocator
    assert "T4" in doc["achieved"]["targets"] or "T4" in doc["achieved"]["unserved"]


def test_nmpc_tracking_flies_the_replans(runs) -> None:
    doc = _run([LOST], tracking="nmpc", clairvoyant=False)
    assert doc["tracking"] == "nmpc"
    replay = runs["lost"]
    assert doc["coalitions"] == replay["coalitions"]
    for target, entry in doc["achieved"]["targets"].items():
        assert entry["spread"] < 0.1
        assert entry["time"] == pytest.approx(replay["achieved"]["targets"][target]["time"],
                                              abs=0.1)
    assert doc["achieved"]["utility"] == pytest.approx(replay["achieved"]["utility"], abs=0.1)


def test_cli_simulate_writes_json_figure_and_gif(tmp_path: Path, capsys) -> None:
    from PIL import Image

    path = tmp_path / "m.toml"
    save_scenario(_scenario([LOST]), path)
    out, png, gif = tmp_path / "r.json", tmp_path / "f.png", tmp_path / "f.gif"
    code = main(["simulate", str(path), "--estimator", "straight", "--seed", "3",
                 "--no-clairvoyant", "--json", str(out), "--plot", str(png),
                 "--animate", str(gif), "--frames", "3"])
    assert code == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert {"events", "replans", "tracks", "achieved", "coalitions", "paths"} <= set(doc)
    assert {"targets", "unserved", "utility", "clairvoyant_utility", "regret"} <= set(
        doc["achieved"])
    with Image.open(gif) as image:
        assert image.n_frames == 3
        image.seek(2)
    assert png.stat().st_size > 10_000
    assert math.isclose(doc["achieved"]["utility"], runs_utility(doc))


def test_cli_animation_is_legible_shows_progress_and_caps_its_frames(tmp_path: Path,
                                                                     capsys) -> None:
    import inspect

    from matplotlib.figure import Figure
    from matplotlib.text import Text
    from PIL import Image

    from missionopt.cli import build_parser
    from missionopt.dynamic.animate import animate, draw_flight

    path = tmp_path / "m.toml"
    save_scenario(_scenario([LOST]), path)
    gif = tmp_path / "f.gif"
    code = main(["simulate", str(path), "--estimator", "straight", "--seed", "3",
                 "--no-clairvoyant", "--animate", str(gif), "--frames", "4"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "animate" in err and "4/4" in err  # a bar of frames on stderr
    with Image.open(gif) as image:
        assert min(image.size) >= 900 and image.n_frames == 4
    # Every text of a frame at least 10 px tall at the GIF's resolution.
    dpi = inspect.signature(animate).parameters["dpi"].default
    result = simulate_mission(load_scenario(path), SolveOptions(estimator="straight", seed=3),
                              clairvoyant=False).to_json()
    figure = Figure(dpi=dpi)
    draw_flight(figure.add_subplot(), result, load_scenario(path), 30.0)
    sizes = [t.get_fontsize() * dpi / 72 for t in figure.findobj(Text) if t.get_text()]
    assert sizes and min(sizes) >= 10
    for frames in ("301", "100000000"):
        with pytest.raises(SystemExit) as refused:
            build_parser().parse_args(["simulate", str(path), "--animate", str(gif),
                                       "--frames", frames])
        assert refused.value.code == 2
    assert "at most 300 frames" in capsys.readouterr().err
    with pytest.raises(ValueError, match="between 1 and 300"):
        animate(result, load_scenario(path), tmp_path / "g.gif", frames=301)


def runs_utility(doc: dict[str, Any]) -> float:
    return sum(t["utility"] for t in doc["achieved"]["targets"].values())


def test_cli_refuses_bad_events_before_flying(tmp_path: Path, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(DATA.read_text() + '\n[[events]]\nt = 3.0\nkind = "uav_lost"\nuav = "Z"\n')
    assert main(["simulate", str(path), "--estimator", "straight"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "events[0].uav: unknown UAV 'Z'" in err
    assert main(["simulate", str(DATA), "--planner", "none"]) == 2


def test_bench_simulates_scenarios_with_events(tmp_path: Path) -> None:
    from missionopt.bench import BenchOptions, run_bench

    suite = tmp_path / "suite"
    suite.mkdir()
    save_scenario(_scenario([LOST, APPEARS]), suite / "m.toml")
    report = run_bench(BenchOptions(instances=suite, solvers=("negotiation",),
                                    out=tmp_path / "out", progress=False, time_limit=30.0))
    (row,) = report.rows
    assert row["status"] != "error", row["message"]
    assert row["planner"] == "none" and row["flown_planner"] == "cpso"
    assert row["replans"] == 2 and row["regret"] is not None
    assert row["achieved_utility"] == pytest.approx(row["clairvoyant_utility"] - row["regret"])
    text = report.summary_text()
    assert "dynamic missions:" in text and "negotiation" in text.split("dynamic missions:")[1]
    header = (tmp_path / "out" / "results.csv").read_text().splitlines()[0]
    assert "achieved_utility" in header and "regret" in header


def test_cli_simulate_takes_solver_options(tmp_path: Path) -> None:
    # --option reaches the allocator; the MILP's hindsight plan runs on its own defaults
    # (the negotiation's option would be unknown to it).
    path, out = tmp_path / "m.toml", tmp_path / "r.json"
    save_scenario(_scenario([LOST]), path)
    code = main(["simulate", str(path), "--estimator", "straight", "--seed", "3",
                 "--option", "max_coalition_size=4", "--option", "cpso.iterations=60",
                 "--json", str(out)])
    assert code == 0
    notes = json.loads(out.read_text())["achieved"]["clairvoyant_notes"]
    milp = next(n for n in notes if n.startswith("milp: "))
    float(milp.removeprefix("milp: "))


def test_a_replan_shares_one_budget_between_its_retimings_and_its_residual(
        registrations: None) -> None:
    from missionopt.paths import get_planner, register_planner

    roots: list[Any] = []

    class Recording:
        name = "t-recording"

        def __init__(self) -> None:
            self.inner = get_planner("cpso")

        def plan(self, *args: Any, budget: Any, **kwargs: Any):
            root = budget
            while root.parent is not None:
                root = root.parent
            if not any(root is seen for seen in roots):
                roots.append(root)
            return self.inner.plan(*args, budget=budget, **kwargs)

    register_planner("t-recording", Recording)
    moved_and_new = [{**LATER[0], "t": 12.0}, APPEARS]
    doc = _run(moved_and_new, SolveOptions(estimator="straight", planner="t-recording", seed=3,
                                           time_limit=600.0), clairvoyant=False)
    (replan,) = doc["replans"]
    assert replan["policy"]["retimed"] == ["T2"] and replan["policy"]["new"] == ["T4"]
    # One root for the plan at t = 0, one for the replan: its re-timings and its residual
    # solve are parts of one budget.
    assert len(roots) == 2
