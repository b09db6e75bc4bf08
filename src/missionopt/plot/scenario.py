"""Scenario drawing: region, obstacles (raw and inflated), UAV poses, targets."""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ..scenario import Scenario, write_atomic


def draw_obstacles(ax: Axes, scenario: Scenario, margin: float | None = None) -> None:
    """Obstacles filled grey, their safety-inflated outline dashed."""
    margin = scenario.params.safety_margin if margin is None else margin
    for obstacle in scenario.obstacles:
        for shape, style in ((obstacle.shape(), {"fc": "0.75", "ec": "0.4", "lw": 1.0}),
                             (obstacle.shape(margin), {"fc": "none", "ec": "0.5", "lw": 0.6,
                                                       "ls": "--"})):
            if margin == 0 and style["fc"] == "none":
                continue
            x, y = shape.exterior.xy
            ax.fill(x, y, zorder=1, **style)


def draw_scenario(ax: Axes, scenario: Scenario, *, labels: bool = True) -> None:
    """Region, obstacles, UAVs with heading arrows and targets with requirement and value."""
    xmin, ymin, xmax, ymax = scenario.region
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    draw_obstacles(ax, scenario)
    arrow = 0.04 * max(xmax - xmin, ymax - ymin)
    for uav in scenario.uavs:
        x, y = uav.position
        ax.plot(x, y, marker="^", color="tab:blue", zorder=4)
        ax.annotate("", xy=(x + arrow * math.cos(uav.heading), y + arrow * math.sin(uav.heading)),
                    xytext=(x, y), arrowprops={"arrowstyle": "->", "color": "tab:blue"},
                    zorder=4)
        if labels:
            ax.annotate(f"{uav.id} {list(uav.resources)}", (x, y), textcoords="offset points",
                        xytext=(4, -10), fontsize=7, color="tab:blue")
    for target in scenario.targets:
        x, y = target.position
        ax.plot(x, y, marker="*", markersize=12, color="tab:red", zorder=5)
        if labels:
            ax.annotate(f"{target.id} {list(target.requirement)} v={target.value:g}", (x, y),
                        textcoords="offset points", xytext=(6, 4), fontsize=7, color="tab:red")
    from ..geo import axis_labels

    xlabel, ylabel = axis_labels(scenario)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)


def scenario_figure(scenario: Scenario, **kwargs: Any) -> Figure:
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_scenario(ax, scenario, **kwargs)
    ax.set_title(scenario.name)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 130) -> None:
    """Save atomically (temporary file, then rename), in the format the suffix names."""
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)
    write_atomic(path, buffer.getvalue())
