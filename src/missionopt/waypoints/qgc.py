"""QGroundControl ``.plan`` files, one per UAV.

A fixed-wing mission of a speed change and the sampled waypoints at the UAV's altitude layer,
the obstacles as exclusion geofences, and the planned arrivals in the mission's ``missionopt``
metadata (QGroundControl keeps unknown keys out of its way)."""

from __future__ import annotations

from typing import Any

from .mission import Mission, UavMission

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_TYPE_FIXED_WING = 1
MAV_AUTOPILOT_GENERIC = 0
SPEED_TYPE_GROUND = 1  # DO_CHANGE_SPEED param 1: the plan's timing is in ground speed


def _item(seq: int, command: int, frame: int, params: list[Any], altitude: float | None = None
          ) -> dict[str, Any]:
    item: dict[str, Any] = {"autoContinue": True, "command": command, "doJumpId": seq,
                            "frame": frame, "params": params, "type": "SimpleItem"}
    if altitude is not None:
        item.update({"AMSLAltAboveTerrain": None, "Altitude": altitude, "AltitudeMode": 1})
    return item


def plan_document(mission: Mission, uav: UavMission) -> dict[str, Any]:
    """The ``.plan`` JSON of one UAV."""
    items = [_item(1, MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION,
                   [SPEED_TYPE_GROUND, uav.speed, -1, 0, 0, 0, 0])]
    for k, (lat, lon) in enumerate(uav.latlon.tolist()):
        items.append(_item(k + 2, MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           [0, 0, 0, None, lat, lon, uav.altitude], uav.altitude))
    targets = {t.id: t for t in mission.targets}
    meta = {**mission.metadata(), "uav": uav.uav, "speed_mps": uav.speed,
            "min_turn_radius_m": uav.min_turn_radius, "altitude_m": uav.altitude,
            "planned_arrivals": [
                {"target": target, "time_s": arrival, "item": index + 2,
                 "coalition": list(targets[target].coalition)}
                for target, arrival, index in zip(uav.targets, uav.arrivals, uav.target_index,
                                                  strict=True)]}
    home = [*uav.latlon[0].tolist(), 0]
    polygons = [{"inclusion": False, "polygon": [list(p) for p in o.ring], "version": 1}
                for o in mission.obstacles if o.center is None]
    circles = [{"circle": {"center": list(o.center), "radius": o.radius}, "inclusion": False,
                "version": 1} for o in mission.obstacles if o.center is not None]
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "missionopt",
        "mission": {"cruiseSpeed": uav.speed, "firmwareType": MAV_AUTOPILOT_GENERIC,
                    "globalPlanAltitudeMode": 1, "hoverSpeed": uav.speed, "items": items,
                    "plannedHomePosition": home, "vehicleType": MAV_TYPE_FIXED_WING,
                    "version": 2, "missionopt": meta},
        "geoFence": {"circles": circles, "polygons": polygons, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }
