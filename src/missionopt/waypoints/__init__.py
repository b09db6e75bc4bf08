"""Waypoint missions from a planned result, written for autopilots and checked by flying.

Curvature-adaptive sampling of the PH paths, the QGroundControl, MAVLink, KML and GeoJSON
writers, and the check that flies the waypoints under L1 guidance. See docs/real-world.md."""

from .check import SPREAD_BOUND, CheckReport, check_mission, check_summary
from .l1 import L1Guidance
from .mission import Mission, UavMission, build_mission
from .output import FORMATS, planned_files, write_mission
from .sampling import DEFAULT_TOLERANCE, MIN_TOLERANCE, Polyline, sample_legs

__all__ = [
    "DEFAULT_TOLERANCE",
    "FORMATS",
    "MIN_TOLERANCE",
    "SPREAD_BOUND",
    "CheckReport",
    "L1Guidance",
    "Mission",
    "Polyline",
    "UavMission",
    "build_mission",
    "check_mission",
    "check_summary",
    "planned_files",
    "sample_legs",
    "write_mission",
]
