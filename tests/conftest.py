"""Test-wide settings, and fixtures shared by the path-layer tests: the paper's Section 5.1
scenario and its world."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from missionopt.geometry import World
from missionopt.scenario import load_scenario

# Property tests draw the same examples on every run, so CI results do not depend on chance.
settings.register_profile("missionopt", derandomize=True, print_blob=True)
settings.load_profile("missionopt")

# The suite's commands compile the kernels in their own process, as the Python API does: no
# background compile competes with the tests (test_twin sets the mode it tests).
os.environ.setdefault("MISSIONOPT_COLD_START", "compile")

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(MODELS / "paper_5_1.toml")


@pytest.fixture(scope="module")
def world(scenario):
    return World.from_scenario(scenario)


@pytest.fixture
def registrations():
    """Solvers a test registers are gone afterwards, and the built-ins it replaced are back."""
    from missionopt.registry import REGISTRIES

    before = {kind: (dict(registry.entries), set(registry._replaced))
              for kind, registry in REGISTRIES.items()}
    yield
    for kind, registry in REGISTRIES.items():
        entries, replaced = before[kind]
        for name, entry in list(registry.entries.items()):
            if name in entries:
                registry.entries[name] = entries[name]
            elif getattr(entry.factory, "__module__", None) != registry.builtin.get(name):
                del registry.entries[name]  # a test's own, or its replacement of a built-in
        registry._replaced = replaced
