"""Path following: the unicycle integrator, the path table, NMPC and pure pursuit on a straight
line, a circle of radius R_min and a paper-like path, and following a result document."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from missionopt.follow import (
    NMPCController,
    PathTable,
    PurePursuitController,
    follow_result,
    follow_summary,
    rk4_step,
    simulate,
)
from missionopt.geometry import PHPath, hermite
from missionopt.scenario import ScenarioError, scenario_from_dict

V = 50.0
R_MIN = 50.0
W_MAX = V / R_MIN


def straight_line(length: float = 400.0) -> PHPath:
    return PHPath((hermite([0.0, 0.0], 0.0, length, [length, 0.0], 0.0, length),))


def circle(n_segments: int = 12) -> PHPath:
    """A closed counter-clockwise loop of PH quintics through points of a circle with tangent
    headings, scaled so its largest curvature is exactly 1 / R_MIN (radius within 0.6 % of R_MIN).
    """
    angles = np.linspace(0.0, 2.0 * np.pi, n_segments + 1)

    def build(radius: float) -> PHPath:
        step = radius * (angles[1] - angles[0])
        return PHPath(tuple(
            hermite([radius * math.cos(a), radius * math.sin(a)], a + math.pi / 2, step,
                    [radius * math.cos(b), radius * math.sin(b)], b + math.pi / 2, step)
            for a, b in itertools.pairwise(angles)))

    unit = build(1.0)
    return build(R_MIN * unit.max_curvature())


def paper_like_path() -> PHPath:
    """Hermite PH segments through waypoints, S-turns near the curvature bound."""
    points = [(0.0, 0.0), (300.0, 150.0), (450.0, 450.0), (700.0, 550.0), (850.0, 350.0),
              (1100.0, 300.0)]
    headings = [math.pi / 6, 0.9, 1.0, 0.0, -0.9, 0.2]
    segs = []
    for k in range(len(points) - 1):
        chord = math.dist(points[k], points[k + 1])
        segs.append(hermite(points[k], headings[k], chord, points[k + 1], headings[k + 1],
                            chord))
    return PHPath(tuple(segs))


def cross_track(track) -> np.ndarray:
    flight = track.t <= track.table.length / track.speed
    d, _, _ = track.table.project(track.state[flight, :2], track.speed * track.t[flight], 150.0)
    return d


def test_rk4_holds_an_exact_circle() -> None:
    state = np.array([R_MIN, 0.0, math.pi / 2])
    for _ in range(200):
        state = rk4_step(state, V, W_MAX, 0.05)
    # 10 s at 1 rad/s: still on the circle of radius V / omega, at angle 10 rad.
    assert math.hypot(state[0], state[1]) == pytest.approx(R_MIN, abs=1e-5)
    assert math.atan2(state[1], state[0]) == pytest.approx(10.0 - 4 * math.pi, abs=1e-6)


def test_path_table_projection_and_extension() -> None:
    table = PathTable.from_paths([straight_line(100.0)])
    d, foot, heading = table.project([[30.3, 2.5], [70.0, -4.0]], [30.0, 70.0], 20.0)
    np.testing.assert_allclose(d, [2.5, -4.0], atol=1e-9)
    np.testing.assert_allclose(foot, [30.3, 70.0], atol=1e-9)
    np.testing.assert_allclose(heading, 0.0, atol=1e-9)
    xy, _, kappa = table.at([150.0])
    np.testing.assert_allclose(xy[0], [150.0, 0.0], atol=1e-9)
    assert kappa[0] == 0.0


def test_path_table_matches_the_circle() -> None:
    path = circle()
    table = PathTable.from_paths([path])
    radius = np.hypot(*table.xy.T)
    assert table.length == pytest.approx(path.length(), rel=1e-12)
    assert np.ptp(radius) < 0.01 * R_MIN
    assert np.max(table.kappa) == pytest.approx(1.0 / R_MIN, rel=1e-3)
    assert np.min(table.kappa) > 0.98 / R_MIN
    assert table.heading[-1] - table.heading[0] == pytest.approx(2 * math.pi, abs=1e-9)


def test_nmpc_converges_onto_a_straight_line_from_an_offset() -> None:
    track = simulate(straight_line(), V, R_MIN, NMPCController(), initial_state=[0.0, 20.0, 0.0])
    d = cross_track(track)
    assert abs(d[0]) == pytest.approx(20.0)
    settled = track.t[: d.size] >= 5.0
    assert np.max(np.abs(d[settled])) < 0.1
    assert np.max(np.abs(track.omega)) <= W_MAX
    assert track.controller_stats["failures"] == 0


def test_nmpc_holds_a_circle_of_radius_r_min_at_the_bound() -> None:
    path = circle()
    track = simulate(path, V, R_MIN, NMPCController())
    d = cross_track(track)
    assert np.max(np.abs(d)) < 0.5
    assert np.max(np.abs(track.omega)) <= W_MAX
    # The reference needs omega = V kappa, within 2 % of the bound everywhere on the loop; at
    # the end the horizon sees the straight extension and the controller straightens early.
    horizon = NMPCController().horizon * NMPCController().dt
    on_loop = track.t <= path.length() / V - horizon
    assert np.min(track.omega[on_loop]) > 0.97 * W_MAX
    assert np.mean(track.saturated) > 0.1


def test_nmpc_follows_a_paper_like_path() -> None:
    path = paper_like_path()
    assert path.max_curvature() <= 1.0 / R_MIN
    track = simulate(path, V, R_MIN, NMPCController())
    d = cross_track(track)
    assert np.max(np.abs(d)) < 1.0
    assert np.max(np.abs(track.omega)) <= W_MAX
    # Time-indexed reference: the UAV reaches the end of the path when the plan says.
    end = np.array(path.end_pose()[:2])
    t_end = path.length() / V
    k = int(np.argmin(np.abs(track.t - t_end)))
    assert np.hypot(*(track.state[k, :2] - end)) < 1.0


def test_pure_pursuit_converges_onto_a_straight_line() -> None:
    track = simulate(straight_line(), V, R_MIN, PurePursuitController(),
                     initial_state=[0.0, 20.0, 0.0])
    d = cross_track(track)
    settled = track.t[: d.size] >= 6.0
    assert np.max(np.abs(d[settled])) < 0.1
    assert np.max(np.abs(track.omega)) <= W_MAX


def test_saturation_is_reported_and_never_exceeded() -> None:
    # A 60 m offset and a heading error of 90 degrees force the turn rate onto its bound.
    track = simulate(straight_line(), V, R_MIN, NMPCController(),
                     initial_state=[0.0, -60.0, math.pi / 2])
    assert track.saturated.any()
    assert np.max(np.abs(track.omega)) <= W_MAX


def test_simulation_is_deterministic() -> None:
    path = paper_like_path()
    a = simulate(path, V, R_MIN, NMPCController(), initial_state=[0.0, 5.0, 0.3])
    b = simulate(path, V, R_MIN, NMPCController(), initial_state=[0.0, 5.0, 0.3])
    np.testing.assert_array_equal(a.rows(), b.rows())


def test_controller_interval_must_divide_into_steps() -> None:
    with pytest.raises(ValueError, match="whole multiple"):
        simulate(straight_line(), V, R_MIN, NMPCController(dt=0.07))


def _result_document(through_obstacle: bool) -> dict:
    """Two UAVs into one target (equal planned arrival), one of them then on to a second."""
    obstacle = ({"circle": {"center": [200.0, 0.0], "radius": 20.0}} if through_obstacle else
                {"circle": {"center": [200.0, 200.0], "radius": 20.0}})
    scenario = {
        "name": "follow-test",
        "region": {"bounds": [-100.0, -400.0, 1200.0, 600.0]},
        "uavs": [{"id": "A", "position": [0.0, 0.0], "heading": 0.0, "resources": [1]},
                 {"id": "B", "position": [0.0, -300.0], "heading": math.pi / 2,
                  "resources": [1]}],
        "targets": [{"id": "T1", "position": [500.0, 0.0], "requirement": [2], "value": 1.0},
                    {"id": "T2", "position": [900.0, 200.0], "requirement": [1],
                     "value": 1.0}],
        "obstacles": [obstacle],
    }
    a1 = PHPath((hermite([0.0, 0.0], 0.0, 500.0, [500.0, 0.0], 0.0, 500.0),))
    b1 = PHPath((hermite([0.0, -300.0], math.pi / 2, 450.0, [500.0, 0.0], 0.0, 450.0),))
    a2 = PHPath((hermite([500.0, 0.0], 0.0, 450.0, [900.0, 200.0], 0.0, 450.0),))
    # Give A's first leg B's length in time by reporting planned arrivals from the lengths.
    legs_a = [{"target": "T1", "segments": a1.to_list(), "length": a1.length(),
               "arrival_time": a1.length() / V},
              {"target": "T2", "segments": a2.to_list(), "length": a2.length(),
               "arrival_time": (a1.length() + a2.length()) / V}]
    legs_b = [{"target": "T1", "segments": b1.to_list(), "length": b1.length(),
               "arrival_time": b1.length() / V}]
    return {"coalitions": {"T1": ["A", "B"], "T2": ["A"]},
            "paths": {"A": {"legs": legs_a, "length": a1.length() + a2.length()},
                      "B": {"legs": legs_b, "length": b1.length()}},
            "scenario": scenario}


def test_follow_result_on_a_hand_built_document() -> None:
    doc = _result_document(through_obstacle=False)
    report = follow_result(doc)
    summary = report.summary_json()
    assert set(summary) >= {"controller", "uavs", "targets", "mission"}
    assert summary["controller"] == "nmpc"
    assert summary["mission"]["max_cross_track"] < 1.0
    assert summary["mission"]["obstacle_hit"] is False
    t1 = report.targets["T1"]
    assert set(t1.members) == {"A", "B"}
    for uav, planned in t1.planned.items():
        assert t1.members[uav] == pytest.approx(planned, abs=0.05)
    assert t1.spread == pytest.approx(t1.planned_spread, abs=0.05)
    assert report.uavs["A"].arrivals[1] == pytest.approx(report.uavs["A"].planned_arrivals[1],
                                                         abs=0.05)
    tracks = report.tracks_json(max_rows=100)
    assert set(tracks) == {"A", "B"}
    for rows in tracks.values():
        assert len(rows) <= 100 and all(len(r) == 5 for r in rows)
        assert rows[0][0] == 0.0
    assert tracks["A"][-1][0] == pytest.approx(report.uavs["A"].track.duration)
    text = follow_summary(report)
    assert "T1" in text and "A" in text


def test_follow_result_reports_a_track_through_an_obstacle() -> None:
    report = follow_result(_result_document(through_obstacle=True), controller="pure-pursuit")
    assert report.uavs["A"].obstacle_hit
    assert not report.uavs["B"].obstacle_hit
    assert report.summary_json()["mission"]["obstacle_hit"] is True


def test_follow_result_uses_a_given_scenario_and_rejects_bad_documents() -> None:
    doc = _result_document(through_obstacle=False)
    scenario = scenario_from_dict(doc["scenario"])
    report = follow_result({k: v for k, v in doc.items() if k != "scenario"}, scenario,
                           controller="pure-pursuit")
    assert report.controller == "pure-pursuit"
    with pytest.raises(ScenarioError, match="no planned paths"):
        follow_result({**doc, "paths": {}})
    broken = {**doc, "paths": {"A": {"legs": [{"target": "T1", "segments": [[[0, 0]]]}]}}}
    with pytest.raises(ScenarioError, match="legs"):
        follow_result(broken)
    with pytest.raises(ValueError, match="unknown controller"):
        follow_result(doc, controller="lqr")


def test_parallel_following_gives_the_same_tracks() -> None:
    doc = _result_document(through_obstacle=False)
    serial = follow_result(doc)
    parallel = follow_result(doc, jobs=2)
    for uav in ("A", "B"):
        np.testing.assert_array_equal(serial.uavs[uav].track.rows(),
                                      parallel.uavs[uav].track.rows())
    assert parallel.summary_json()["targets"] == serial.summary_json()["targets"]
