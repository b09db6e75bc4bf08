"""The local metre frame of a geographic scenario, and the way into and out of it.

A transverse Mercator projection centred on the scenario's origin, its inverse, true bearings
as frame headings, and its distortion.

The frame is pyproj's ``+proj=tmerc +lat_0=LAT +lon_0=LON +k=1 +x_0=0 +y_0=0 +datum=WGS84``:
x east and y north in metres, scale exactly 1 along the origin's meridian. The projection is
conformal, so angles are kept; lengths are stretched by the point scale factor k >= 1, which
grows with the distance east or west of the origin (about 1 + x^2 / (2 R^2), R the Earth's
radius: 1.2e-6 at 10 km, 3.1e-5 at 50 km).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from .scenario import Scenario

FloatArray = NDArray[np.float64]

# Latitude step of the finite difference that finds true north in the frame (about 1 m).
_NORTH_STEP = 1e-5


def projection_string(origin: tuple[float, float]) -> str:
    """The PROJ string of the frame centred on ``origin`` = (latitude, longitude)."""
    lat, lon = origin
    return (f"+proj=tmerc +lat_0={lat!r} +lon_0={lon!r} +k=1 +x_0=0 +y_0=0 +datum=WGS84 "
            "+units=m +no_defs")


@dataclass(frozen=True)
class LocalFrame:
    """The transverse Mercator frame centred on ``origin`` (WGS84 latitude, longitude)."""

    origin: tuple[float, float]

    @cached_property
    def _proj(self):  # -> pyproj.Proj (imported on first use: it loads the PROJ database)
        import pyproj

        return pyproj.Proj(projection_string(self.origin))

    def to_local(self, lat: ArrayLike, lon: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(x, y) metres of points given in degrees; inf where the projection fails."""
        x, y = self._proj(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float),
                          errcheck=False)
        return np.asarray(x, dtype=float), np.asarray(y, dtype=float)

    def to_latlon(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(latitude, longitude) degrees of points given in frame metres."""
        lon, lat = self._proj(np.asarray(x, dtype=float), np.asarray(y, dtype=float),
                              inverse=True, errcheck=False)
        return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)

    def north_heading(self, lat: float, lon: float) -> float:
        """The frame heading (radians, counter-clockwise from x) of true north at a point:
        pi/2 on the origin's meridian, off it by the meridian convergence."""
        x, y = self.to_local([lat, lat + _NORTH_STEP], [lon, lon])
        return math.atan2(float(y[1] - y[0]), float(x[1] - x[0]))

    def heading_from_bearing(self, lat: float, lon: float, bearing: float) -> float:
        """The frame heading of a true bearing (degrees clockwise from north) at a point; the
        projection is conformal, so the turn from north is kept."""
        return self.north_heading(lat, lon) - math.radians(bearing)

    def scale_factors(self, lat: ArrayLike, lon: ArrayLike) -> FloatArray:
        """The point scale factor k at points given in degrees (metres in the frame per metre
        on the ellipsoid)."""
        factors = self._proj.get_factors(np.asarray(lon, dtype=float),
                                         np.asarray(lat, dtype=float), errcheck=False)
        return np.asarray(factors.meridional_scale, dtype=float)

    def region_latlon(self, region: tuple[float, float, float, float]
                      ) -> tuple[float, float, float, float]:
        """[south, west, north, east] of the frame box ``region`` (its corners and edges)."""
        x, y = _box_outline(region)
        lat, lon = self.to_latlon(x, y)
        return (float(lat.min()), float(lon.min()), float(lat.max()), float(lon.max()))

    def region_from_latlon(self, bounds: tuple[float, float, float, float]
                           ) -> tuple[float, float, float, float]:
        """The smallest frame box holding the latitude/longitude box [south, west, north,
        east] (its edges are curves in the frame)."""
        south, west, north, east = bounds
        lon, lat = _box_outline((west, south, east, north))
        x, y = self.to_local(lat, lon)
        return (float(x.min()), float(y.min()), float(x.max()), float(y.max()))

    def scale_error(self, region: tuple[float, float, float, float]) -> float:
        """The largest |k - 1| over the frame box ``region``: lengths measured in the frame
        differ from the ground's by at most this fraction. k grows with the distance from the
        origin's meridian, so the box's outline holds the maximum."""
        x, y = _box_outline(region)
        lat, lon = self.to_latlon(x, y)
        return float(np.max(np.abs(self.scale_factors(lat, lon) - 1.0)))


def _box_outline(box: tuple[float, float, float, float], per_edge: int = 64
                 ) -> tuple[FloatArray, FloatArray]:
    """Points along the four edges of (xmin, ymin, xmax, ymax), corners included."""
    xmin, ymin, xmax, ymax = box
    u = np.linspace(0.0, 1.0, per_edge + 1)
    xs = np.concatenate([xmin + (xmax - xmin) * u, np.full_like(u, xmax),
                         xmax - (xmax - xmin) * u, np.full_like(u, xmin)])
    ys = np.concatenate([np.full_like(u, ymin), ymin + (ymax - ymin) * u,
                         np.full_like(u, ymax), ymax - (ymax - ymin) * u])
    return xs, ys


def describe_frame(scenario: Scenario) -> list[str]:
    """``validate``'s lines on a geographic scenario: the origin, the region in both frames,
    the projection's distortion over it and the UAVs' altitude layers ([] without [geo])."""
    geo = scenario.geo
    if geo is None:
        return []
    frame = LocalFrame(geo.origin)
    south, west, north, east = frame.region_latlon(scenario.region)
    error = frame.scale_error(scenario.region)
    top = geo.uav_altitude(len(scenario.uavs) - 1)
    layers = (f"{geo.altitude:g} m above home" if geo.layer == 0 else
              f"{geo.altitude:g} m to {top:g} m above home, {geo.layer:g} m apart")
    return [f"  geo: origin {_degrees(geo.origin)}; local frame {projection_string(geo.origin)}",
            f"  region in metres from the origin: x {scenario.region[0]:.1f} to "
            f"{scenario.region[2]:.1f} (east), y {scenario.region[1]:.1f} to "
            f"{scenario.region[3]:.1f} (north)",
            f"  region in degrees: south {south:.6f}, west {west:.6f}, north {north:.6f}, "
            f"east {east:.6f}",
            f"  distortion: scale factor error at most {error:.2e} over the region "
            f"({error * 1e6:.3g} mm per km)",
            f"  altitudes: {layers}"]


def _degrees(point: tuple[float, float]) -> str:
    lat, lon = point
    return (f"{abs(lat):.6f} {'N' if lat >= 0 else 'S'}, "
            f"{abs(lon):.6f} {'E' if lon >= 0 else 'W'}")


def axis_labels(scenario: Scenario | None) -> tuple[str, str]:
    """Axis labels of a scenario's figures: metres east and north of the origin when it is
    geographic."""
    if scenario is None or scenario.geo is None:
        return "x (m)", "y (m)"
    where = _degrees(scenario.geo.origin)
    return f"x: metres east of {where}", f"y: metres north of {where}"
