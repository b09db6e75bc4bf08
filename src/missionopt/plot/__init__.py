"""Figures: one function per figure, each drawing on an ``ax=`` it is given."""

from .scenario import draw_obstacles, draw_scenario, save_figure, scenario_figure

__all__ = ["draw_obstacles", "draw_scenario", "save_figure", "scenario_figure"]
