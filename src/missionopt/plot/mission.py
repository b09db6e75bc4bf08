"""Mission figures, drawn from a result document (the JSON ``missionopt solve`` writes).

Paths over obstacles coloured by coalition (the paper's Fig. 2a), curvature along arc length
against the bound (Fig. 2b), and arrival times per target and member (Fig. 3)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.transforms import offset_copy

from ..geometry import PHPath
from ..scenario import Scenario, scenario_from_dict
from .scenario import draw_scenario

# Colour means coalition in every panel: tab10 without the blue and red of the UAV and target
# markers and the grey of the obstacles.
_COLOURS = tuple(c for k, c in enumerate(plt.get_cmap("tab10").colors) if k not in (0, 3, 7))


# Points from the paths axes' bottom to the legend's top: below the tick labels and "x (m)".
_LEGEND_DROP = 36.0


def _target_colours(result: Mapping[str, Any]) -> dict[str, Any]:
    return {t: _COLOURS[k % len(_COLOURS)] for k, t in enumerate(sorted(result["coalitions"]))}


def place_legend(ax: Axes) -> None:
    """The paths panel's legend below the axes, where it cannot hide a UAV or a target."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        # Anchored a fixed distance in points below the axes (clear of the tick labels and
        # the axis label), so that tight_layout, which shrinks the axes to make room for it,
        # does not move it: anchored at a fraction of the axes' height it fell off the canvas.
        below = offset_copy(ax.transAxes, fig=ax.figure, y=-_LEGEND_DROP, units="points")
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                  bbox_transform=below, ncol=min(len(handles), 4), fontsize=7, frameon=False)


def _legs(result: Mapping[str, Any]):
    """(uav id, leg dict, PHPath) for every planned leg in the result."""
    for uav_id, entry in sorted((result.get("paths") or {}).items()):
        for leg in entry.get("legs", []):
            yield uav_id, leg, PHPath.from_list(leg["segments"])


def draw_paths(ax: Axes, result: Mapping[str, Any], scenario: Scenario | None = None) -> None:
    """Planned PH paths coloured by the target (coalition) they fly to; straight dashed
    lines stand in for legs when the result has no planned paths."""
    if scenario is not None:
        draw_scenario(ax, scenario)
    colours = _target_colours(result)
    labelled: set[str] = set()
    have_paths = False
    for _uav, leg, path in _legs(result):
        have_paths = True
        xy = path.sample_by_arclength(5.0)
        target = leg["target"]
        ax.plot(xy[:, 0], xy[:, 1], color=colours.get(target, "k"), lw=1.4, zorder=3,
                label=None if target in labelled else f"coalition {target}")
        labelled.add(target)
    if not have_paths and scenario is not None:
        positions = {t.id: t.position for t in scenario.targets}
        starts = {u.id: u.position for u in scenario.uavs}
        for uav_id, seq in result["sequences"].items():
            here = starts[uav_id]
            for target in seq:
                there = positions[target]
                ax.plot([here[0], there[0]], [here[1], there[1]], ls="--", lw=1.0, zorder=3,
                        color=colours.get(target, "k"),
                        label=None if target in labelled else f"coalition {target}")
                labelled.add(target)
                here = there
    place_legend(ax)
    ax.set_title("paths (Fig. 2a)")


def draw_curvature(ax: Axes, result: Mapping[str, Any],
                   scenario: Scenario | None = None) -> None:
    """Curvature along each UAV's whole path against its bound 1/R_min (Fig. 2b), each leg
    in the colour of the coalition it flies to (as in the other panels), each UAV labelled
    at its start."""
    radius = {u.id: u.min_turn_radius for u in scenario.uavs} if scenario else {}
    colours = _target_colours(result)
    offsets: dict[str, float] = {}
    drawn = False
    for uav_id, leg, path in _legs(result):
        s, kappa = path.curvature_profile(2.0)
        start = offsets.get(uav_id, 0.0)
        ax.plot(s + start, kappa, color=colours.get(leg["target"], "k"), lw=1.0)
        if uav_id not in offsets and len(kappa):
            ax.annotate(uav_id, (start, kappa[0]), textcoords="offset points", xytext=(2, 2),
                        fontsize=6)
        drawn = True
        offsets[uav_id] = start + path.length()
    for bound in sorted(set(radius.values())):
        ax.axhline(1.0 / bound, color="k", ls=":", lw=0.8)
        ax.axhline(-1.0 / bound, color="k", ls=":", lw=0.8)
    ax.set_xlabel("arc length (m)")
    ax.set_ylabel("curvature (1/m)")
    if not drawn:
        ax.text(0.5, 0.5, "no planned paths (planner none)", ha="center",
                transform=ax.transAxes)
    ax.set_title("curvature by coalition, bound ±1/R_min dotted (Fig. 2b)")


def _flights(result: Mapping[str, Any]) -> list[tuple[str, str, float, float]]:
    """(target, uav, departure, arrival) of every flown leg: planned legs when the result
    has paths, otherwise the estimated synchronised times along each sequence."""
    flights = []
    paths = result.get("paths") or {}
    if any(entry.get("legs") for entry in paths.values()):
        for uav_id, entry in paths.items():
            departure = 0.0
            for leg in entry["legs"]:
                departure = leg.get("t0", departure)  # a dynamic flight's legs say when
                flights.append((leg["target"], uav_id, departure, leg["arrival_time"]))
                departure = leg["arrival_time"]
        return flights
    times = result.get("arrival_times") or {}
    for uav_id, seq in result["sequences"].items():
        departure = 0.0
        for target in seq:
            if times.get(target) is None:
                break
            flights.append((target, uav_id, departure, times[target]))
            departure = times[target]
    return flights


def draw_arrivals(ax: Axes, result: Mapping[str, Any]) -> None:
    """Each member's flight to each target as a bar from departure to arrival (Fig. 3):
    a coalition arrives together when its bars end on the same vertical line."""
    colours = _target_colours(result)
    flights = sorted(_flights(result), key=lambda f: (result["arrival_times"].get(f[0]) or 0.0,
                                                       f[0], f[1]))
    labels = []
    for row, (target, uav_id, departure, arrival) in enumerate(flights):
        ax.barh(row, arrival - departure, left=departure, color=colours.get(target, "k"),
                height=0.6)
        ax.annotate(f"{arrival:.3f}", (arrival, row), textcoords="offset points", xytext=(3, -3),
                    fontsize=6)
        labels.append(f"{target} {uav_id}")
    planned_times = (result.get("planned") or {}).get("arrival_times")
    for target, time_j in (planned_times or result.get("arrival_times") or {}).items():
        if time_j is not None and target in colours:
            ax.axvline(time_j, color=colours[target], ls=":", lw=0.8)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("time (s)")
    planned = any(e.get("legs") for e in (result.get("paths") or {}).values())
    ax.set_title("flights and arrival times (Fig. 3), " + ("planned" if planned else "estimated"))
    ax.grid(axis="x", lw=0.3)


def mission_figure(result: Mapping[str, Any], scenario: Scenario | None = None) -> Figure:
    """One figure with the paper's Fig. 2a, 2b and 3 panels (and simulated tracks, if any)."""
    if scenario is None and result.get("scenario"):
        scenario = scenario_from_dict(result["scenario"], "<result scenario>")
    fig = plt.figure(figsize=(13, 7))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.15, 1.0))
    ax_paths = fig.add_subplot(grid[:, 0])
    draw_paths(ax_paths, result, scenario)
    if result.get("tracks"):
        from ..follow import draw_tracks

        draw_tracks(ax_paths, result["tracks"])
        place_legend(ax_paths)  # again, with the tracks
    draw_curvature(fig.add_subplot(grid[0, 1]), result, scenario)
    draw_arrivals(fig.add_subplot(grid[1, 1]), result)
    name = (result.get("scenario") or {}).get("name", "")
    fig.suptitle(f"{name}  {utility_caption(result)}")
    # The paths axes keep an equal aspect, so their drawn box (and the legend hanging below
    # it) moves inside the slot tight_layout sizes: a second pass makes room where it ends up.
    fig.tight_layout()
    fig.tight_layout()
    return fig


def utility_caption(result: Mapping[str, Any]) -> str:
    """Which utility the figure shows: planned (on the flown paths) when there is one, else
    estimated (on the leg table), else why there is none."""
    if result.get("planned_utility") is not None:
        return f"planned utility {result['planned_utility']:.3f}"
    if result.get("utility") is not None:
        return f"estimated utility {result['utility']:.3f} (paths not planned)"
    return "infeasible: no utility"
