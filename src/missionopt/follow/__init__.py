"""Path following, the last layer of the paper's Figure 1: each UAV flies its planned path.

Each UAV flies its planned PH path under the kinematics of Eq. 4 and the turn-rate bound of
Eq. 5, steered by an NMPC controller (CasADi + IPOPT) or a pure-pursuit baseline. See
docs/following.md."""

from .controllers import Controller, NMPCController, NMPCWeights, PurePursuitController
from .model import max_turn_rate, rk4_step
from .plot import draw_tracks
from .reference import PathTable
from .report import (
    FollowReport,
    Leg,
    TargetFollow,
    UavFollow,
    evaluate_track,
    follow_legs,
    follow_mission,
    follow_result,
    follow_summary,
    make_controller,
)
from .simulate import Track, simulate

__all__ = [
    "Controller",
    "FollowReport",
    "Leg",
    "NMPCController",
    "NMPCWeights",
    "PathTable",
    "PurePursuitController",
    "TargetFollow",
    "Track",
    "UavFollow",
    "draw_tracks",
    "evaluate_track",
    "follow_legs",
    "follow_mission",
    "follow_result",
    "follow_summary",
    "make_controller",
    "max_turn_rate",
    "rk4_step",
    "simulate",
]
