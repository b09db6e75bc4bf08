"""The mission as one GeoJSON FeatureCollection (``mission.geojson``, RFC 7946).

Positions are [longitude, latitude(, altitude)]: a LineString per UAV path, a Point per
target, a Polygon per obstacle (a circle as a 64-gon, with its centre and radius), each with
its properties."""

from __future__ import annotations

from typing import Any

from .mission import Mission


def geojson_document(mission: Mission) -> dict[str, Any]:
    features: list[dict[str, Any]] = []
    for uav in mission.uavs:
        features.append({"type": "Feature", "geometry": {
            "type": "LineString",
            "coordinates": [[lon, lat, uav.altitude] for lat, lon in uav.latlon.tolist()]},
            "properties": {"kind": "path", "uav": uav.uav, "speed_mps": uav.speed,
                           "altitude_m": uav.altitude, "tolerance_m": mission.tolerance,
                           "targets": list(uav.targets),
                           "planned_arrivals_s": list(uav.arrivals),
                           "planned_times_s": [round(t, 3) for t in uav.times.tolist()]}})
    for target in mission.targets:
        lat, lon = target.latlon
        features.append({"type": "Feature",
                         "geometry": {"type": "Point", "coordinates": [lon, lat]},
                         "properties": {"kind": "target", "id": target.id,
                                        "coalition": list(target.coalition),
                                        "arrival_time_s": target.arrival,
                                        "value": target.value}})
    for obstacle in mission.obstacles:
        ring = [[lon, lat] for lat, lon in obstacle.ring]
        if _signed_area(ring) < 0:  # RFC 7946: exterior rings counter-clockwise
            ring.reverse()
        props: dict[str, Any] = {"kind": "obstacle", "id": obstacle.id,
                                 "shape": "polygon" if obstacle.center is None else "circle"}
        if obstacle.center is not None:
            props.update({"center": [obstacle.center[1], obstacle.center[0]],
                          "radius_m": obstacle.radius})
        features.append({"type": "Feature",
                         "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]},
                         "properties": props})
    return {"type": "FeatureCollection", "missionopt": mission.metadata(),
            "features": features}


def _signed_area(ring: list[list[float]]) -> float:
    return 0.5 * sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(ring, ring[1:] + ring[:1],
                                                               strict=True))
