"""The mission as one KML document (``mission.kml``, written with simplekml).

Each UAV's path at its altitude, the targets with their coalitions and planned arrivals, the
obstacles.

KML has no altitude above a home position: paths are drawn ``relativeToGround``, which equals
the plan's above-home altitude where the ground is as high as the home."""

from __future__ import annotations

from .mission import Mission

# KML colours are aabbggrr; one per UAV, cycled (matplotlib's tab10).
_COLOURS = ("ffb4771f", "ff0e7fff", "ff2ca02c", "ff2827d6", "ffbd6794", "ff4b568c",
            "ffc277e3", "ff7f7f7f", "ff22bdbc", "ffcfbe17")


def kml_text(mission: Mission) -> str:
    import simplekml

    kml = simplekml.Kml(name=f"{mission.name} (missionopt)")
    kml.document.description = (f"Waypoints of {mission.source}, sampled within "
                                 f"{mission.tolerance:g} m of the planned paths; frame "
                                 f"{mission.projection}")
    for key, value in mission.metadata().items():
        kml.document.extendeddata.newdata(key, str(value))
    paths = kml.newfolder(name="paths")
    for n, uav in enumerate(mission.uavs):
        line = paths.newlinestring(name=uav.uav, coords=[(lon, lat, uav.altitude)
                                                         for lat, lon in uav.latlon.tolist()])
        line.altitudemode = simplekml.AltitudeMode.relativetoground
        line.style.linestyle.color = _COLOURS[n % len(_COLOURS)]
        line.style.linestyle.width = 3
        arrivals = ", ".join(f"{t} at {a:.2f} s" for t, a in
                             zip(uav.targets, uav.arrivals, strict=True))
        line.description = (f"{uav.speed:g} m/s at {uav.altitude:g} m, {len(uav.latlon)} "
                            f"waypoints; arrives {arrivals}")
        for key, value in (("uav", uav.uav), ("speed_mps", uav.speed),
                           ("altitude_m", uav.altitude), ("tolerance_m", mission.tolerance),
                           ("targets", " ".join(uav.targets)),
                           ("planned_arrivals_s", " ".join(f"{a:.3f}" for a in uav.arrivals))):
            line.extendeddata.newdata(key, str(value))
    targets = kml.newfolder(name="targets")
    for target in mission.targets:
        lat, lon = target.latlon
        point = targets.newpoint(name=target.id, coords=[(lon, lat)])
        members = ", ".join(target.coalition) or "none (unserved)"
        when = "-" if target.arrival is None else f"{target.arrival:.3f}"
        point.description = f"coalition: {members}; planned arrival {when} s"
        for key, value in (("coalition", " ".join(target.coalition)),
                           ("arrival_time_s", when), ("value", f"{target.value:g}")):
            point.extendeddata.newdata(key, value)
    obstacles = kml.newfolder(name="obstacles")
    for obstacle in mission.obstacles:
        ring = [(lon, lat) for lat, lon in obstacle.ring]
        polygon = obstacles.newpolygon(name=obstacle.id, outerboundaryis=[*ring, ring[0]])
        polygon.style.polystyle.color = "660000ff"
        polygon.style.linestyle.color = "ff0000ff"
        if obstacle.radius is not None:
            polygon.description = f"circle of radius {obstacle.radius:g} m"
    return str(kml.kml())
