"""Test-wide settings, and fixtures shared by the path-layer tests: the paper's Section 5.1
scenario and its world."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

from missionopt.geometry import World
from missionopt.scenario import load_scenario

# Property tests draw the same examples on every run, so CI results do not depend on chance.
settings.register_profile("missionopt", derandomize=True, print_blob=True)
settings.load_profile("missionopt")

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(MODELS / "paper_5_1.toml")


@pytest.fixture(scope="module")
def world(scenario):
    return World.from_scenario(scenario)
