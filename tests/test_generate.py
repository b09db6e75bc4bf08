"""Scenario generator: determinism, the documented distributions, and the shipped suites."""

from __future__ import annotations

import math
import shlex
import tomllib
from pathlib import Path

import numpy as np
import pytest
import shapely

from missionopt.allocation import AllocationProblem, assign_consumption
from missionopt.bench import discover, generate_scenario, generate_suite
from missionopt.bench import generate as gen
from missionopt.cli import main
from missionopt.scenario import load_scenario

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _arrays(scenario):
    carry = np.array([u.resources for u in scenario.uavs])
    need = np.array([t.requirement for t in scenario.targets])
    return carry, need


def test_same_seed_same_bytes_and_prefix_stable(tmp_path):
    for coalitions in (False, True):
        a = generate_suite(tmp_path / f"a{coalitions}", uavs=5, targets=4, count=3, seed=7,
                           coalitions=coalitions)
        b = generate_suite(tmp_path / f"b{coalitions}", uavs=5, targets=4, count=2, seed=7,
                           coalitions=coalitions)
        c = generate_suite(tmp_path / f"c{coalitions}", uavs=5, targets=4, count=2, seed=8,
                           coalitions=coalitions)
        assert [p.name for p in a[:2]] == [p.name for p in b]
        for x, y in zip(a[:2], b, strict=True):
            assert x.read_bytes() == y.read_bytes()  # a larger count keeps the first files
        assert a[0].read_bytes() != a[1].read_bytes()
        assert a[0].read_text().split("\n", 1)[1] != c[0].read_text().split("\n", 1)[1]


def test_paper_mc_distribution_ranges(tmp_path):
    paths = generate_suite(tmp_path, uavs=6, targets=12, count=4, seed=3, obstacles=5)
    for path in paths:
        scenario = load_scenario(path)  # validation includes reachability of every target
        carry, need = _arrays(scenario)
        assert carry.shape == (6, 3) and need.shape == (12, 3)
        assert carry.min() >= 20 and carry.max() <= 30
        assert need.min() >= 3 and need.max() <= 5
        assert np.all(carry.sum(axis=0) >= need.sum(axis=0))
        meta = dict(scenario.meta)
        assert meta["distribution"] == "paper-mc" and meta["seed"] == "3"
        assert len(scenario.obstacles) == 5
        shapes = [o.shape() for o in scenario.obstacles]
        for k, s in enumerate(shapes):
            assert shapely.box(*scenario.region).buffer(-gen.OBSTACLE_GAP + 1e-6).contains(s)
            for other in shapes[k + 1:]:
                assert s.distance(other) >= gen.OBSTACLE_GAP - 1e-6
        points = np.array([u.position for u in scenario.uavs]
                          + [t.position for t in scenario.targets])
        blocked = shapely.union_all(shapes)
        assert np.all(shapely.distance(blocked, shapely.points(points))
                      >= gen.POINT_CLEARANCE - 1e-6)
        gaps = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))
        assert gaps[~np.eye(len(points), dtype=bool)].min() >= gen.POINT_SEPARATION - 1e-6
        values = np.array([t.value for t in scenario.targets])
        assert values.min() >= 50 and values.max() <= 100


@pytest.mark.parametrize(("uavs", "targets"), [(2, 3), (3, 4), (4, 2), (6, 4), (6, 12)])
def test_coalition_forcing_really_forces_and_is_feasible(tmp_path, uavs, targets):
    for path in generate_suite(tmp_path, uavs=uavs, targets=targets, count=5, seed=11,
                               coalitions=True, obstacles=2):
        scenario = load_scenario(path)
        carry, need = _arrays(scenario)
        # No single UAV covers any target: some resource type is always short.
        assert np.all(np.any(need[:, None, :] > carry[None, :, :], axis=2))
        assert np.all(carry.sum(axis=0) >= need.sum(axis=0))
        # Feasible with serve_all: every target served by the whole team has a consumption.
        problem = AllocationProblem.from_scenario(scenario)
        everyone = {j: tuple(range(uavs)) for j in range(targets)}
        assert assign_consumption(problem, everyone) is not None
        assert dict(scenario.meta)["distribution"] == "coalition"


def test_generator_refuses_bad_input(tmp_path):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="at least 2 UAVs"):
        generate_scenario(rng, uavs=1, targets=2, coalitions=True)
    with pytest.raises(ValueError, match="obstacles"):
        generate_scenario(rng, uavs=2, targets=2, obstacles=400)
    with pytest.raises(ValueError, match="count"):
        generate_suite(tmp_path, uavs=2, targets=2, count=0)
    with pytest.raises(ValueError, match="more UAVs"):
        generate_scenario(rng, uavs=1, targets=40)


def test_cli_generate(tmp_path, capsys):
    out = tmp_path / "g"
    assert main(["generate", "--uavs", "3", "--targets", "2", "--count", "2", "--seed", "5",
                 "--coalitions", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["cf-3x2-s5-000.toml", "cf-3x2-s5-001.toml"]
    assert main(["generate", "--uavs", "1", "--targets", "2", "--coalitions",
                 "--out", str(out)]) == 2
    assert "at least 2 UAVs" in capsys.readouterr().err


def _regenerate(command: str, out: Path) -> list[Path]:
    words = shlex.split(command)
    assert words[:2] == ["missionopt", "generate"]
    flags = dict(zip(words[2::2], words[3::2], strict=False))
    return generate_suite(out, uavs=int(flags["--uavs"]), targets=int(flags["--targets"]),
                          count=int(flags["--count"]), seed=int(flags["--seed"]),
                          obstacles=int(flags["--obstacles"]),
                          coalitions="--coalitions" in words,
                          events=int(flags.get("--events", 0)),
                          constraints="--constraints" in words,
                          event_kinds=tuple(flags.get("--event-kinds",
                                                      ",".join(gen.DEFAULT_EVENT_KINDS))
                                            .split(",")))


@pytest.mark.parametrize("suite", ["small", "paper-mc", "paper-mc-20", "dynamic",
                                   "constrained", "scale"])
def test_shipped_suites_match_their_manifests(tmp_path, suite):
    manifest = tomllib.loads((BENCHMARKS / suite / "suite.toml").read_text())
    made = [p for c in manifest["generate"]["commands"] for p in _regenerate(c, tmp_path)]
    shipped = sorted(p for p in (BENCHMARKS / suite).glob("*.toml") if p.name != "suite.toml")
    assert sorted(p.name for p in made) == [p.name for p in shipped]
    for path in made:
        assert path.read_bytes() == (BENCHMARKS / suite / path.name).read_bytes()


def test_small_suite_shape():
    (small,) = discover(BENCHMARKS / "small")
    assert len(small.instances) >= 30
    for instance in small.instances:
        assert 3 <= instance.n_uavs <= 6 and 2 <= instance.n_targets <= 4
        carry, need = _arrays(load_scenario(instance.path))
        assert np.all(np.any(need[:, None, :] > carry[None, :, :], axis=2))
    suites = {s.name: s for s in discover(BENCHMARKS)}
    assert {"small", "paper", "paper-mc"} <= set(suites)
    sizes = {i.n_targets for i in suites["paper-mc"].instances}
    assert sizes == {10, 15, 20, 25, 30}
    assert all(i.n_uavs == 6 for i in suites["paper-mc"].instances)


def test_random_events_are_valid_reproducible_and_leave_the_scenario_alone(tmp_path):
    plain = generate_suite(tmp_path / "a", uavs=4, targets=3, count=4, seed=9, coalitions=True)
    first = generate_suite(tmp_path / "b", uavs=4, targets=3, count=4, seed=9, coalitions=True,
                           events=5)
    again = generate_suite(tmp_path / "c", uavs=4, targets=3, count=4, seed=9, coalitions=True,
                           events=5)
    kinds = set()
    for p, e, f in zip(plain, first, again, strict=True):
        assert e.read_bytes() == f.read_bytes()
        base, dynamic = load_scenario(p), load_scenario(e)  # load checks every event
        assert len(dynamic.events) == 5
        assert (base.uavs, base.targets, base.obstacles) == (
            dynamic.uavs, dynamic.targets, dynamic.obstacles)
        kinds |= {event.kind for event in dynamic.events}
    assert len(kinds) >= 4
    only = generate_suite(tmp_path / "d", uavs=3, targets=2, count=3, seed=1, events=4,
                          event_kinds=("uav_lost", "target_appears"))
    for path in only:
        events = load_scenario(path).events
        assert {e.kind for e in events} <= {"uav_lost", "target_appears"}
        assert sum(e.kind == "uav_lost" for e in events) <= 1  # at most a third is lost
    with pytest.raises(ValueError, match="unknown event kinds"):
        generate_suite(tmp_path / "e", uavs=3, targets=2, events=1, event_kinds=("boom",))


def test_uavs_near_a_wall_do_not_head_out_of_the_region():
    # A UAV 35 m from the south wall heading south cannot turn back inside at R_min = 50 m:
    # every planner then (rightly) reports the mission infeasible.
    near = 60.0
    seen = 0
    for k in range(60):
        rng = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(k,)))
        scenario = generate_scenario(rng, uavs=6, targets=2, obstacles=0)
        (xmin, ymin, xmax, ymax) = scenario.region
        for u in scenario.uavs:
            (x, y), dx, dy = u.position, math.cos(u.heading), math.sin(u.heading)
            walls = [(x - xmin, -dx), (xmax - x, dx), (y - ymin, -dy), (ymax - y, dy)]
            for distance, towards in walls:
                if distance < near:
                    seen += 1
                    assert towards <= 1e-3, (u.id, u.position, u.heading)
    assert seen >= 5


def test_constrained_instances_are_feasible_and_their_rules_cut_the_unconstrained_optimum(
        tmp_path):
    from dataclasses import replace

    from missionopt.allocation import allocate, evaluate
    from missionopt.pipeline.stages import estimate_legs

    paths = [*generate_suite(tmp_path, uavs=3, targets=3, count=3, seed=33, obstacles=2,
                             coalitions=True, constraints=True),
             *generate_suite(tmp_path, uavs=4, targets=3, count=3, seed=43, obstacles=2,
                             coalitions=True, constraints=True)]
    again = generate_suite(tmp_path / "again", uavs=3, targets=3, count=3, seed=33,
                           obstacles=2, coalitions=True, constraints=True)
    assert [p.read_bytes() for p in again] == [p.read_bytes() for p in paths[:3]]
    cut = 0
    for path in paths:
        scenario = load_scenario(path)  # validates every window and rule
        kinds = {r.kind for r in scenario.constraints}
        assert {"require", "max_coalition", "max_targets", "precedence"} <= kinds
        assert any(t.earliest > 0 for t in scenario.targets)
        assert any(t.service > 0 for t in scenario.targets)
        legs = estimate_legs(scenario, "straight", None)
        problem = AllocationProblem.from_scenario(scenario, legs)
        best = allocate(problem, "brute")
        assert evaluate(problem, best.allocation).feasible
        plain = replace(scenario, constraints=(), targets=tuple(
            replace(t, earliest=0.0, latest=math.inf, service=0.0) for t in scenario.targets))
        optimum = allocate(AllocationProblem.from_scenario(plain, legs), "brute").allocation
        cut += not evaluate(problem, optimum).feasible
    assert cut >= 4  # of 6: the rules bind


def test_target_window_events_are_drawn_only_when_asked_for(tmp_path):
    assert "target_window" not in gen.DEFAULT_EVENT_KINDS
    paths = generate_suite(tmp_path, uavs=3, targets=3, count=3, seed=4, events=3,
                           event_kinds=("target_window",))
    for path in paths:
        for event in load_scenario(path).events:  # load checks every window
            assert event.kind == "target_window" and event.latest is None
            assert event.earliest is not None and event.earliest >= event.t + 5.0
