"""Property-based tests (hypothesis): evaluator invariants, exact >= heuristic, scenario files.

The scenario round trip here covers what tests/test_scenario.py does not: obstacles, per-UAV
limits, entry sectors, parameters and metadata, through files of both formats; and a fuzz test
that a mutated document only ever raises ScenarioError.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from instances import random_problem

from missionopt.allocation import (
    Allocation,
    AllocationProblem,
    allocate,
    assign_consumption,
    evaluate,
    term_utility,
)
from missionopt.results import SolutionStatus, Termination
from missionopt.scenario import (
    UAV,
    Obstacle,
    Params,
    Scenario,
    ScenarioError,
    Target,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from missionopt.scenario.io import _plain_targets, _read_target, _Reader

# -- evaluator invariants ----------------------------------------------------------------------


@st.composite
def problems_and_plans(draw: st.DrawFn) -> tuple[AllocationProblem, Allocation]:
    """A random small problem (possibly with coincident targets) and a random plan for it:
    random ordered subsets per UAV, consumption by max flow or drawn at random."""
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 4))
    k = draw(st.integers(1, 2))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    xy_u = rng.uniform(0, 2000, (n, 2))
    xy_t = rng.uniform(0, 2000, (m, 2))
    if m > 1 and draw(st.booleans()):
        xy_t[1] = xy_t[0]
    start_leg = np.linalg.norm(xy_u[:, None] - xy_t[None], axis=-1)
    leg = np.broadcast_to(np.linalg.norm(xy_t[:, None] - xy_t[None], axis=-1), (n, m, m))
    problem = AllocationProblem(
        uav_ids=tuple(f"U{i}" for i in range(n)), target_ids=tuple(f"T{j}" for j in range(m)),
        resources=rng.integers(0, 4, (n, k)), requirement=rng.integers(0, 3, (m, k)),
        value=rng.uniform(0, 100, m), speed=rng.uniform(10, 60, n),
        max_range=rng.uniform(500, 10_000, n), start_leg=start_leg, leg=leg.copy(),
        beta=float(rng.uniform(0, 0.1)), serve_all=draw(st.booleans()))
    sequences = []
    for _ in range(n):
        chosen = draw(st.lists(st.integers(0, m - 1), unique=True, max_size=m))
        sequences.append(tuple(chosen))
    if draw(st.booleans()):
        allocation = Allocation.from_sequences(problem, sequences)
    else:
        members: dict[int, list[int]] = {}
        for i, seq in enumerate(sequences):
            for j in seq:
                members.setdefault(j, []).append(i)
        consumption = {j: {i: tuple(int(a) for a in rng.integers(0, 3, k)) for i in row}
                       for j, row in members.items()}
        allocation = Allocation.from_sequences(problem, sequences, consumption)
    return problem, allocation


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems_and_plans())
def test_evaluator_invariants(case: tuple[AllocationProblem, Allocation]) -> None:
    problem, allocation = case
    verdict = evaluate(problem, allocation)
    assert verdict.feasible == (not verdict.violations)
    if not verdict.feasible:
        assert verdict.utility is None and verdict.violations

    spent = np.zeros_like(problem.resources)
    for row in allocation.consumption.values():
        for i, amounts in row.items():
            spent[i] += np.asarray(amounts)
    if np.any(spent > problem.resources):
        assert not verdict.feasible
        assert any("(Eq. 9)" in v for v in verdict.violations)
    if verdict.feasible:  # resources conserved and every served requirement covered
        assert np.all(spent <= problem.resources)
        for j in allocation.coalitions:
            given_j = sum(np.asarray(c) for c in allocation.consumption[j].values())
            assert np.all(given_j >= problem.requirement[j])
        if problem.serve_all:
            assert not allocation.unserved
        terms = sum(term_utility(problem, j, verdict.arrival_times[j], members)
                    for j, members in allocation.coalitions.items())
        assert verdict.utility == pytest.approx(terms, rel=1e-12, abs=1e-9)
        assert np.all(verdict.flown <= problem.max_range * (1 + 1e-9))

    if verdict.objective is not None:  # arrival times are defined: check the recursion
        times = verdict.arrival_times
        assert verdict.mission_time == max(times.values(), default=0.0)
        for i, seq in enumerate(allocation.sequences):
            previous, t_previous = None, 0.0
            for j in seq:
                assert times[j] >= t_previous + problem.travel_time(i, previous, j) - 1e-9
                assert times[j] >= t_previous
                previous, t_previous = j, times[j]
        for j, members in allocation.coalitions.items():  # some member sets the time
            assert any(math.isclose(
                times[j], (0.0 if p is None else times[p]) + problem.travel_time(i, p, j),
                rel_tol=1e-12, abs_tol=1e-12)
                for i in members
                for p in [_previous(allocation.sequences[i], j)])


def _previous(sequence: tuple[int, ...], j: int) -> int | None:
    position = sequence.index(j)
    return None if position == 0 else sequence[position - 1]


@settings(max_examples=60, deadline=None)
@given(problems_and_plans())
def test_max_flow_consumption_is_feasible_when_coverage_is(
        case: tuple[AllocationProblem, Allocation]) -> None:
    problem, allocation = case
    found = assign_consumption(problem, allocation.coalitions)
    if found is None:
        return
    spent = np.zeros_like(problem.resources)
    for j, row in found.items():
        assert np.all(sum(np.asarray(c) for c in row.values()) >= problem.requirement[j])
        for i, amounts in row.items():
            assert i in allocation.coalitions[j]
            spent[i] += np.asarray(amounts)
    assert np.all(spent <= problem.resources)


# -- exact >= heuristics -----------------------------------------------------------------------

HEURISTICS = {"negotiation": {}, "pso": {"population": 20, "iterations": 30}, "welfare": {}}


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 3), st.integers(1, 3), st.booleans(),
       st.booleans())
def test_milp_beats_every_heuristic_and_bounds_itself(seed: int, n: int, m: int,
                                                      coalitions: bool, serve_all: bool) -> None:
    pytest.importorskip("missionopt.allocation.milp")
    problem = random_problem(seed, n, m, force_coalitions=coalitions, serve_all=serve_all)
    exact = allocate(problem, "milp", seed=0)
    exact_score = evaluate(problem, exact.allocation)
    if exact.termination is Termination.INFEASIBLE:
        for name, options in HEURISTICS.items():
            assert not evaluate(problem, allocate(problem, name, seed=1, **options)
                                .allocation).feasible, name
        return
    assert exact.solution_status is SolutionStatus.OPTIMAL and exact_score.feasible
    assert exact.bound is not None and exact.bound >= exact_score.utility - 1e-9
    for name, options in HEURISTICS.items():
        score = evaluate(problem, allocate(problem, name, seed=1, **options).allocation)
        if score.feasible:
            assert exact_score.utility >= score.utility - 1e-6 * max(1.0, abs(score.utility)), \
                name


# -- scenario files ----------------------------------------------------------------------------

_x = st.floats(0, 1000, allow_nan=False)
_y = st.floats(0, 1900, allow_nan=False)
_counts = st.lists(st.integers(0, 10**9), min_size=2, max_size=2).map(tuple)


@st.composite
def scenarios(draw: st.DrawFn) -> Scenario:
    """Scenarios with obstacles only in the band y in [2000, 3000] and every UAV and target
    below it, so placement is always valid."""
    uavs = draw(st.lists(st.builds(
        lambda k, x, y, h, r, v, rad, rng: (x, y, h, r, v, rad, rng),
        st.none(), _x, _y, st.floats(-math.pi, math.pi), _counts, st.floats(0.1, 300),
        st.floats(1, 500), st.floats(1, 1e9)), min_size=1, max_size=4))
    sector = st.none() | st.tuples(st.floats(-3, 3), st.floats(0, 6)).map(
        lambda ab: (ab[0], ab[0] + ab[1]))
    targets = draw(st.lists(st.tuples(_x, _y, _counts, st.floats(0, 1e6), sector),
                            min_size=1, max_size=4))
    circles = st.builds(lambda cx, cy, r: Obstacle(center=(cx, cy), radius=r),
                        _x, st.floats(2100, 2900), st.floats(0.5, 99))
    boxes = st.builds(lambda x, y, w, h: Obstacle(vertices=((x, y), (x + w, y), (x + w, y + h),
                                                            (x, y + h))),
                      _x, st.floats(2000, 2800), st.floats(1, 200), st.floats(1, 200))
    obstacles = draw(st.lists(circles | boxes, max_size=4))
    params = Params(beta=draw(st.floats(0, 1)), w1=draw(st.floats(0, 2)),
                    w2=draw(st.floats(0, 2)), length_unit=draw(st.floats(1, 1e4)),
                    smooth_weight=draw(st.floats(0, 1)), serve_all=draw(st.booleans()),
                    safety_margin=draw(st.floats(0, 50)))
    ident = st.text("abcXYZ019_-", min_size=1, max_size=6)
    ids = draw(st.lists(ident, min_size=len(uavs), max_size=len(uavs), unique=True))
    tids = draw(st.lists(ident, min_size=len(targets), max_size=len(targets), unique=True))
    return Scenario(
        name=draw(ident), params=params, region=(0.0, 0.0, 1000.0, 3000.0),
        uavs=tuple(UAV(ids[n], (x, y), h, r, v, rad, rng)
                   for n, (x, y, h, r, v, rad, rng) in enumerate(uavs)),
        targets=tuple(Target(tids[n], (x, y), r, value, s)
                      for n, (x, y, r, value, s) in enumerate(targets)),
        obstacles=tuple(obstacles),
        description=draw(st.text(max_size=20)),
        meta=tuple(sorted(draw(st.dictionaries(ident, ident.filter(str.strip),
                                               max_size=2)).items())))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(scenarios(), st.sampled_from([".toml", ".json"]))
def test_scenario_files_round_trip(tmp_path: Path, scenario: Scenario, suffix: str) -> None:
    path = tmp_path / f"s{suffix}"
    save_scenario(scenario, path)
    assert load_scenario(path) == scenario


_records = st.lists(st.fixed_dictionaries({
    "id": st.text("abT01", min_size=1, max_size=4),
    "position": st.tuples(st.integers(0, 99) | st.floats(0, 99), st.floats(0, 99)).map(list),
    "requirement": st.lists(st.integers(0, 5), min_size=2, max_size=2),
    "value": st.integers(0, 50) | st.floats(0, 50),
}), min_size=1, max_size=6)


@settings(max_examples=80, deadline=None)
@given(_records)
def test_bulk_target_reading_equals_record_by_record(records: list[dict[str, Any]]) -> None:
    read = _Reader("x")
    assert _plain_targets(records) == tuple(_read_target(read, r, f"targets[{j}]")
                                            for j, r in enumerate(records))


def _valid_document() -> dict[str, Any]:
    return {
        "name": "fuzz", "params": {"beta": 0.05, "serve_all": True},
        "region": {"bounds": [0.0, 0.0, 1000.0, 1000.0]},
        "uavs": [{"id": "U1", "position": [100.0, 100.0], "heading": 0.0, "resources": [2, 1]},
                 {"id": "U2", "position": [900.0, 100.0], "heading": 1.0, "resources": [1, 2],
                  "speed": 40.0}],
        "targets": [{"id": "T1", "position": [500.0, 600.0], "requirement": [2, 2],
                     "value": 100.0},
                    {"id": "T2", "position": [200.0, 800.0], "requirement": [1, 1],
                     "value": 50.0, "entry_sector": [0.0, 1.0]}],
        "obstacles": [{"polygon": [[400.0, 300.0], [600.0, 300.0], [600.0, 400.0]]},
                      {"circle": {"center": [800.0, 700.0], "radius": 80.0}}],
    }


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(node, dict):
        for key, value in node.items():
            out.extend(_paths(value, (*prefix, key)))
    elif isinstance(node, list):
        for n, value in enumerate(node):
            out.extend(_paths(value, (*prefix, n)))
    return out


_junk = st.recursive(
    st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner,
                                                                 max_size=3),
    max_leaves=6)
_PATHS = _paths(_valid_document())


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(_PATHS), _junk, st.booleans()), min_size=1,
                max_size=3))
def test_mutated_documents_only_raise_scenario_errors(
        mutations: list[tuple[tuple[Any, ...], Any, bool]]) -> None:
    doc: Any = _valid_document()
    for path, junk, delete in mutations:
        if not path:
            doc = junk
            continue
        node = doc
        try:
            for key in path[:-1]:
                node = node[key]
            if delete and isinstance(node, dict):
                node.pop(path[-1], None)
            else:
                node[path[-1]] = junk
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed or replaced this path
    try:
        scenario = scenario_from_dict(doc, "fuzz.json")
    except ScenarioError as err:
        message = str(err)
        assert message.startswith("fuzz.json") and "\n" not in message
    else:
        assert scenario_from_dict(scenario_to_dict(scenario)) == scenario
