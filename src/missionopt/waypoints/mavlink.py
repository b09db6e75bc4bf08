"""MAVLink waypoint files (``QGC WPL 110`` text), one per UAV.

As pymavlink's ``MAVWPLoader`` and MAVProxy read them: home, a speed change, then the
waypoints at the UAV's layer. A ``#`` line after the header records the tolerance and the
planned arrivals (the loader skips it)."""

from __future__ import annotations

from .mission import Mission, UavMission
from .qgc import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_MISSION,
    SPEED_TYPE_GROUND,
)

MAV_FRAME_GLOBAL = 0


def _row(seq: int, current: int, frame: int, command: int, params: list[float]) -> str:
    numbers = [f"{p:.8f}" if k < 4 or k == 6 else f"{p:.7f}" for k, p in enumerate(params)]
    return "\t".join([str(seq), str(current), str(frame), str(command), *numbers, "1"])


def waypoints_text(mission: Mission, uav: UavMission) -> str:
    """The ``.waypoints`` text of one UAV."""
    arrivals = ", ".join(f"{t} at {a:.3f} s (waypoint {i + 2})" for t, a, i in
                         zip(uav.targets, uav.arrivals, uav.target_index, strict=True))
    lines = ["QGC WPL 110",
             f"# missionopt waypoints: UAV {uav.uav} of {mission.name}, tolerance "
             f"{mission.tolerance:g} m, speed {uav.speed:g} m/s, altitude {uav.altitude:g} m "
             f"above home; planned arrivals: {arrivals}"]
    home_lat, home_lon = uav.latlon[0].tolist()
    lines.append(_row(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT,
                      [0, 0, 0, 0, home_lat, home_lon, 0]))
    lines.append(_row(1, 0, MAV_FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED,
                      [SPEED_TYPE_GROUND, uav.speed, -1, 0, 0, 0, 0]))
    for k, (lat, lon) in enumerate(uav.latlon.tolist()):
        lines.append(_row(k + 2, 0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT,
                          [0, 0, 0, 0, lat, lon, uav.altitude]))
    return "\n".join(lines) + "\n"
