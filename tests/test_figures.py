"""The mission figure: the legend hides no UAV or target, a colour means one thing (a
coalition) in every panel, simulated tracks are in the legend, the title names the utility."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest

from missionopt.pipeline import plan
from missionopt.plot import mission_figure
from missionopt.scenario import load_scenario

MODEL = Path(__file__).parents[1] / "models" / "paper_5_1.toml"


@pytest.fixture(scope="module")
def solved():
    base = load_scenario(MODEL)
    # U1 in the top left corner, where a legend inside the axes would sit.
    corner = dataclasses.replace(base.uavs[0], position=(150.0, 3050.0), heading=-0.5)
    scenario = dataclasses.replace(base, obstacles=(), uavs=(corner, *base.uavs[1:]))
    mission = plan(scenario, estimator="straight", planner="cpso", seed=0)
    return scenario, mission.to_json()


def _hex(colour) -> str:
    return mcolors.to_hex(colour)


def test_legend_hides_no_uav_or_target(solved) -> None:
    scenario, result = solved
    fig = mission_figure(result, scenario)
    fig.canvas.draw()
    ax = fig.axes[0]
    legend = ax.get_legend()
    assert legend is not None
    box = legend.get_window_extent()
    points = [u.position for u in scenario.uavs] + [t.position for t in scenario.targets]
    for x, y in ax.transData.transform(np.array(points)):
        assert not box.contains(x, y), (x, y)


@pytest.mark.parametrize("case", ["tracks", "30-coalitions"])
def test_the_legend_is_inside_the_figure(solved, case) -> None:
    """The legend below the paths panel is on the canvas (it was cut off the saved figure)."""
    scenario, result = solved
    if case == "tracks":
        uav = next(u for u, e in result["paths"].items() if e["legs"])
        result = {**result, "tracks": {uav: [[0.0, *scenario.uav(uav).position, 0.0, 0.0],
                                             [1.0, 10.0, 10.0, 0.0, 0.0]]}}
    else:
        scenario = load_scenario(MODEL.parents[1] / "benchmarks" / "paper-mc"
                                 / "mc-6x30-s30-000.toml")
        result = plan(scenario, estimator="straight", planner="none", seed=0).to_json()
    fig = mission_figure(result, scenario)
    fig.canvas.draw()
    box, canvas = fig.axes[0].get_legend().get_window_extent(), fig.bbox
    assert canvas.x0 <= box.x0 and box.x1 <= canvas.x1
    assert canvas.y0 <= box.y0 and box.y1 <= canvas.y1
    x_label = fig.axes[0].xaxis.label.get_window_extent()
    assert box.y1 <= x_label.y0  # below the axis label, not over it


def test_a_colour_means_a_coalition_in_every_panel(solved) -> None:
    scenario, result = solved
    fig = mission_figure(result, scenario)
    paths, curvature, arrivals = fig.axes[:3]
    marker_colours = {_hex(line.get_color()) for line in paths.lines if line.get_marker() in
                      ("^", "*")}
    coalition = {text.get_text().removeprefix("coalition "): _hex(handle.get_color())
                 for handle, text in zip(paths.get_legend().legend_handles,
                                         paths.get_legend().get_texts(), strict=True)
                 if text.get_text().startswith("coalition ")}
    assert coalition and not set(coalition.values()) & marker_colours
    assert "#7f7f7f" not in coalition.values()  # the obstacles' grey
    curve_colours = {_hex(line.get_color()) for line in curvature.lines
                     if line.get_linestyle() == "-"}
    assert curve_colours <= set(coalition.values())
    bar_colours = {_hex(bar.get_facecolor()) for bar in arrivals.patches}
    assert bar_colours <= set(coalition.values())


def test_tracks_are_in_the_legend_and_the_title_names_the_utility(solved) -> None:
    scenario, result = solved
    uav = next(u for u, e in result["paths"].items() if e["legs"])
    track = [[0.0, *scenario.uav(uav).position, 0.0, 0.0], [1.0, 10.0, 10.0, 0.0, 0.0]]
    fig = mission_figure({**result, "tracks": {uav: track}}, scenario)
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "simulated track" in texts
    assert f"planned utility {result['planned_utility']:.3f}" in fig._suptitle.get_text()
    estimated = {**result, "planned_utility": None, "paths": {}}
    title = mission_figure(estimated, scenario)._suptitle.get_text()
    assert f"estimated utility {result['utility']:.3f}" in title


def test_solve_follow_prints_the_follow_table(monkeypatch: pytest.MonkeyPatch) -> None:
    """``solve --follow`` prints the same table with units as ``missionopt follow``."""
    import missionopt.follow as follow
    from missionopt.pipeline import summary_text

    mission = plan(load_scenario(MODEL), estimator="straight", planner="none")
    mission.follow_report = object()
    monkeypatch.setattr(follow, "follow_summary",
                        lambda report: "UAV     flight s  xte max m" if report else "")
    assert "UAV     flight s  xte max m" in summary_text(mission).splitlines()
