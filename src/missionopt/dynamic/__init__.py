"""Dynamic missions: events during the flight, and replanning at each (``docs/dynamic.md``).

Replanning starts from the state at each event; what was achieved is compared with a plan
that knew the events in advance.

``simulate_mission(scenario, SolveOptions(...), tracking="replay")`` flies a scenario with
``[[events]]``; ``animate(result_doc, out_gif)`` draws the flight.
"""

from .engine import TRACKING, Commitment, Engine, FlightError, MissionState, Replan
from .flight import Piece
from .result import DynamicResult, hindsight_scenario, simulate_mission, summary_text

__all__ = ["TRACKING", "Commitment", "DynamicResult", "Engine", "FlightError", "MissionState",
           "Piece", "Replan", "hindsight_scenario", "simulate_mission", "summary_text"]
