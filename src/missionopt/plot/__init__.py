"""Figures: one function per figure, each drawing on an ``ax=`` it is given."""

from .mission import draw_arrivals, draw_curvature, draw_paths, mission_figure
from .scenario import draw_obstacles, draw_scenario, save_figure, scenario_figure

__all__ = ["draw_arrivals", "draw_curvature", "draw_obstacles", "draw_paths", "draw_scenario",
           "mission_figure", "save_figure", "scenario_figure"]
