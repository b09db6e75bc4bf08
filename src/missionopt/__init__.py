"""missionopt: multi-UAV coalition mission planning (Yan, Zhu, Zhou, Chu) and beyond.

scenario -> estimate -> allocate -> plan -> evaluate.
"""

from importlib.metadata import PackageNotFoundError, version

from .scenario import Scenario, ScenarioError, load_scenario, save_scenario

try:
    __version__ = version("missionopt")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

__all__ = ["Scenario", "ScenarioError", "__version__", "load_scenario", "save_scenario"]
