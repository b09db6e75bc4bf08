"""Scenario model and file format: UAVs, targets, obstacles, parameters."""

from .comms import Comms, CommsError, read_comms
from .io import (
    ScenarioError,
    check_scenario,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
    write_atomic,
)
from .model import (
    EVENT_KINDS,
    RULE_KINDS,
    UAV,
    Event,
    Geo,
    Obstacle,
    Params,
    Rule,
    Scenario,
    Target,
)

__all__ = [
    "EVENT_KINDS",
    "RULE_KINDS",
    "UAV",
    "Comms",
    "CommsError",
    "Event",
    "Geo",
    "Obstacle",
    "Params",
    "Rule",
    "Scenario",
    "ScenarioError",
    "Target",
    "check_scenario",
    "load_scenario",
    "read_comms",
    "save_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "write_atomic",
]
