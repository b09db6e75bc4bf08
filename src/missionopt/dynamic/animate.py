"""Figures of a flown dynamic mission: the whole flight, and an animated GIF of it.

Both draw a ``missionopt simulate`` result document with the mission figures' own functions
(``plot.draw_paths``, ``plot.draw_arrivals``, ``follow.draw_tracks``) on the mission as it
stands at the frame's time (targets and obstacles of the events up to then), adding only the
moving UAVs, the events so far and the arrivals so far.
"""

from __future__ import annotations

import io
import math
import os
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ..scenario import Scenario
from .result import scenario_at


def _known_at(flown: Mapping[str, Any], t: float) -> dict[str, Any]:
    """The flown document reduced to the legs planned by time t (the plan known then)."""
    paths = {u: {"legs": [leg for leg in entry["legs"] if leg["planned_at"] <= t + 1e-9]}
             for u, entry in flown["paths"].items()}
    targets = {leg["target"] for entry in flown["paths"].values() for leg in entry["legs"]}
    return {**flown, "paths": paths, "coalitions": {k: [] for k in sorted(targets)}}


def _position(rows: np.ndarray, t: float) -> tuple[float, float, float] | None:
    """Where a track is at t (None before it starts); after its end, its last row."""
    if rows.size == 0 or t < rows[0, 0]:
        return None
    k = int(np.searchsorted(rows[:, 0], t, side="right")) - 1
    if k >= len(rows) - 1:
        return float(rows[-1, 1]), float(rows[-1, 2]), float(rows[-1, 3])
    u = (t - rows[k, 0]) / max(rows[k + 1, 0] - rows[k, 0], 1e-12)
    x, y = rows[k, 1:3] + u * (rows[k + 1, 1:3] - rows[k, 1:3])
    return float(x), float(y), float(rows[k, 3])


MAX_FRAMES = 300  # a 924 x 924 frame holds 0.85 MB until the GIF is written


def draw_flight(ax: Axes, result: Mapping[str, Any], scenario: Scenario, t: float) -> None:
    """The flight at time t: the plan known then coloured by coalition, the tracks flown so
    far, each UAV where it is (a cross where one was lost), served targets ringed, the events
    so far listed."""
    _draw_plan(ax, result, scenario, t)
    _draw_moving(ax, result, scenario, t)


def _epoch(result: Mapping[str, Any], t: float) -> tuple[int, int]:
    """What the plan layer at t depends on: the legs planned and the events happened by t."""
    legs = sum(leg["planned_at"] <= t + 1e-9 for entry in result["flown"]["paths"].values()
               for leg in entry["legs"])
    return legs, sum(e["t"] <= t for e in result.get("events", []))


def _draw_plan(ax: Axes, result: Mapping[str, Any], scenario: Scenario, t: float) -> None:
    """The layer that changes only at replans and events: the mission as it stands at t and
    the plan known then."""
    from ..plot import draw_paths

    draw_paths(ax, _known_at(result["flown"], t), scenario_at(scenario, t))
    ax.set_title("flight (coloured by coalition; x = UAV lost; ring = target served)")


def _draw_moving(ax: Axes, result: Mapping[str, Any], scenario: Scenario, t: float) -> None:
    """The layer of every frame: tracks so far, the UAVs, served targets, events so far."""
    from ..follow import draw_tracks

    tracks = {u: np.asarray(rows, dtype=float) for u, rows in result["tracks"].items()}
    draw_tracks(ax, {u: rows[rows[:, 0] <= t] for u, rows in tracks.items()})
    lost = result["achieved"].get("lost", {})
    arrow = 0.03 * max(scenario.region[2] - scenario.region[0],
                       scenario.region[3] - scenario.region[1])
    for uav, rows in tracks.items():
        pose = _position(rows, min(t, lost.get(uav, math.inf)))
        if pose is None:
            continue
        x, y, heading = pose
        if uav in lost and lost[uav] <= t:
            ax.plot(x, y, marker="x", color="k", markersize=11, mew=2.5, zorder=7)
            continue
        ax.annotate("", xy=(x + arrow * math.cos(heading), y + arrow * math.sin(heading)),
                    xytext=(x, y), arrowprops={"arrowstyle": "-|>", "color": "k"}, zorder=7)
        ax.annotate(uav, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    positions = {x.id: x.position for x in scenario_at(scenario, math.inf).targets}
    for target, entry in result["achieved"]["targets"].items():
        if entry["time"] <= t + 1e-3 and target in positions:  # tracks are rounded
            ax.plot(*positions[target], marker="o", markersize=18, mfc="none", mec="green",
                    mew=2.0, zorder=6)
    happened = [e for e in result.get("events", []) if e["t"] <= t]
    text = [f"t = {t:5.1f} s"] + [
        f"{e['t']:g} s {e['kind']} "
        + str(e.get("uav") or (e["target"]["id"] if isinstance(e.get("target"), dict)
                               else e.get("target", "")))
        for e in happened]
    ax.text(0.99, 0.01, "\n".join(text), transform=ax.transAxes, ha="right", va="bottom",
            fontsize=7, family="monospace", zorder=8,
            bbox={"fc": "white", "ec": "0.6", "alpha": 0.85})


def flight_figure(result: Mapping[str, Any], scenario: Scenario) -> Figure:
    """The whole flight and each served target's arrivals (the mission figure's panels)."""
    import matplotlib.pyplot as plt

    from ..plot import draw_arrivals

    end = max((rows[-1][0] for rows in result["tracks"].values() if rows), default=0.0)
    fig = plt.figure(figsize=(13, 6.5))
    grid = fig.add_gridspec(1, 2, width_ratios=(1.1, 1.0))
    draw_flight(fig.add_subplot(grid[0, 0]), result, scenario, end)
    draw_arrivals(fig.add_subplot(grid[0, 1]), {**_known_at(result["flown"], math.inf),
                                                "arrival_times": result["flown"]["arrival_times"]})
    a = result["achieved"]
    regret = "" if a.get("regret") is None else f", regret {a['regret']:.3f}"
    fig.suptitle(f"{scenario.name}: utility achieved {a['utility']:.3f} (initial plan "
                 f"{result.get('planned_utility') or float('nan'):.3f}){regret}")
    fig.tight_layout()
    return fig


def animate(result: Mapping[str, Any], scenario: Scenario, path: str | os.PathLike[str], *,
            frames: int = 60, fps: int = 8, dpi: int = 110, inches: float = 8.4,
            progress: bool = False) -> int:
    """Write an animated GIF of the flight with ``frames`` frames (1 to :data:`MAX_FRAMES`)
    evenly spaced from t = 0 to the last track row; the number of frames written. The
    default frame is 924 x 924 px, its smallest text (7 pt) 10.7 px tall. ``progress``: a
    bar of frames on stderr.

    The plan layer (mission, obstacles, paths known) is drawn once per replan or event and
    kept as a bitmap; each frame restores it and draws only the moving layer over it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image
    from tqdm import tqdm

    from ..outputs import write_atomic

    if not 1 <= frames <= MAX_FRAMES:
        raise ValueError(f"frames must be between 1 and {MAX_FRAMES}, got {frames}")
    end = max((rows[-1][0] for rows in result["tracks"].values() if rows), default=0.0)
    figure = Figure(figsize=(inches, inches), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    images = []
    epoch, background = None, None
    for t in tqdm(np.linspace(0.0, end, frames), desc="animate", unit="frame",
                  file=sys.stderr, disable=not progress, dynamic_ncols=True):
        if _epoch(result, t) != epoch:
            epoch = _epoch(result, t)
            ax.clear()
            _draw_plan(ax, result, scenario, float(t))
            ax.set_autoscale_on(False)  # the moving layer must not move the axes
            canvas.draw()
            background = canvas.copy_from_bbox(figure.bbox)
        else:
            canvas.restore_region(background)
        kept = set(ax.get_children())
        _draw_moving(ax, result, scenario, float(t))
        moving = sorted((a for a in ax.get_children() if a not in kept),
                        key=lambda a: a.get_zorder())
        for artist in moving:
            ax.draw_artist(artist)
        rgba = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(),
                                "raw", "RGBA", 0, 1)
        images.append(rgba.convert("RGB").quantize(method=Image.Quantize.FASTOCTREE))
        for artist in moving:
            artist.remove()
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:],
                   duration=round(1000 / fps), loop=0)
    write_atomic(path, buffer.getvalue())
    return frames
