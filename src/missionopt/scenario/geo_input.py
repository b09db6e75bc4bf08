"""Geographic scenario input, turned into the metre document the scenario reader checks.

The ``[geo]`` table and every latitude/longitude key (``latlon``, ``bearing``,
``polygon_latlon``, ``center_latlon``, ``bounds_latlon``, ``geojson`` obstacle files).

A file places its points either in metres (``position``, ``polygon``, ``center``, ``bounds``)
or in degrees, never both; degrees need ``[geo]``. A ``[geo]`` table with metre positions is
a metre frame anchored on the Earth (what ``save_scenario`` writes for a geographic
scenario). Errors are raised through the reader, one line naming the file and the field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .model import Geo

if TYPE_CHECKING:
    from ..geo import LocalFrame
    from .io import _Reader

GEO_KEYS = {"origin", "altitude", "layer"}
MAX_ALTITUDE = 1e5  # m above home: far above any UAV, small enough for every file format

# The keys that place a point in metres, and those in degrees (with a bearing and a GeoJSON
# file, which need [geo] too).
_METRE_KEYS = ("position", "polygon", "center", "bounds")
_DEGREE_KEYS = ("latlon", "polygon_latlon", "center_latlon", "bounds_latlon", "geojson",
                "bearing")


def read_geo(read: _Reader, raw: Any) -> Geo:
    """The ``[geo]`` table."""
    table = read.table(raw, "geo", GEO_KEYS)
    for key in ("origin", "altitude"):
        if key not in table:
            raise read.fail(f"geo.{key}", "missing (give origin = [latitude, longitude] and "
                            "altitude = metres above home)")
    origin = _latlon(read, table["origin"], "geo.origin")
    altitude = read.number(table["altitude"], "geo.altitude", positive=True,
                           maximum=MAX_ALTITUDE)
    layer = read.number(table.get("layer", 0.0), "geo.layer", minimum=0.0,
                        maximum=MAX_ALTITUDE)
    return Geo(origin=origin, altitude=altitude, layer=layer)


def geo_to_dict(geo: Geo) -> dict[str, Any]:
    return {"origin": list(geo.origin), "altitude": geo.altitude, "layer": geo.layer}


def _latlon(read: _Reader, value: Any, field: str) -> tuple[float, float]:
    lat, lon = read.array(value, field, 2)
    lat = read.number(lat, f"{field}[0]")
    lon = read.number(lon, f"{field}[1]")
    if not -90.0 <= lat <= 90.0:
        raise read.fail(f"{field}[0]", f"latitude must lie in [-90, 90], got {lat:g}")
    if not -180.0 <= lon <= 180.0:
        raise read.fail(f"{field}[1]", f"longitude must lie in [-180, 180], got {lon:g}")
    return lat, lon


def localise(read: _Reader, doc: Mapping[str, Any]) -> tuple[Mapping[str, Any], Geo | None]:
    """``doc`` with every degree key replaced by its metre key, and the ``[geo]`` record
    (None without the table). A document without degree keys is returned as it is."""
    degree_fields, metre_fields = _placements(doc)
    if not degree_fields and "geo" not in doc:
        return doc, None
    if "geo" not in doc:
        raise read.fail(degree_fields[0], "needs a [geo] table (origin = [latitude, "
                        "longitude]) to place latitudes and longitudes")
    geo = read_geo(read, doc["geo"])
    located = [f for f in degree_fields if not f.endswith((".geojson", ".bearing"))]
    if located and metre_fields:
        raise read.fail(metre_fields[0], f"mixes latitude/longitude with metre positions "
                        f"(the file also has {located[0]}): give every point in one kind")
    if not degree_fields:
        return doc, geo
    from ..geo import LocalFrame

    return _Converter(read, LocalFrame(geo.origin)).document(doc), geo


def _placements(doc: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """The fields of ``doc`` given in degrees and those given in metres (for the mixing
    rule), each as its error name."""
    degrees: list[str] = []
    metres: list[str] = []

    def visit(record: Any, field: str) -> None:
        if not isinstance(record, Mapping):
            return
        for key in record:
            if key in _DEGREE_KEYS:
                degrees.append(f"{field}.{key}")
            elif key in _METRE_KEYS:
                metres.append(f"{field}.{key}")
        if isinstance(record.get("circle"), Mapping):
            visit(record["circle"], f"{field}.circle")

    visit(doc.get("region"), "region")
    for key in ("uavs", "targets", "obstacles", "events"):
        records = doc.get(key)
        for n, record in enumerate(records if isinstance(records, list) else []):
            visit(record, f"{key}[{n}]")
            if key == "events" and isinstance(record, Mapping):
                visit(record.get("target"), f"{key}[{n}].target")
                visit(record.get("obstacle"), f"{key}[{n}].obstacle")
    return degrees, metres


class _Converter:
    """Rewrites degree keys as metre keys, checking each coordinate as it goes."""

    def __init__(self, read: _Reader, frame: LocalFrame) -> None:
        self.read = read
        self.frame = frame

    def point(self, value: Any, field: str) -> list[float]:
        lat, lon = _latlon(self.read, value, field)
        return self._metres([(lat, lon)], field)[0]

    def _metres(self, points: list[tuple[float, float]], field: str) -> list[list[float]]:
        from .io import MAX_COORDINATE

        x, y = self.frame.to_local([p[0] for p in points], [p[1] for p in points])
        out = []
        for n, (px, py) in enumerate(zip(x.tolist(), y.tolist(), strict=True)):
            if not (math.isfinite(px) and math.isfinite(py)
                    and max(abs(px), abs(py)) <= MAX_COORDINATE):
                where = field if len(points) == 1 else f"{field}[{n}]"
                raise self.read.fail(where, f"{points[n]} lies too far from the origin "
                                     f"{self.frame.origin} for the local frame")
            out.append([px, py])
        return out

    def document(self, doc: Mapping[str, Any]) -> dict[str, Any]:
        out = dict(doc)
        if isinstance(doc.get("region"), Mapping):
            out["region"] = self.region(doc["region"])
        if isinstance(doc.get("uavs"), list):
            out["uavs"] = [self.uav(r, f"uavs[{n}]") for n, r in enumerate(doc["uavs"])]
        if isinstance(doc.get("targets"), list):
            out["targets"] = [self.located(r, f"targets[{n}]")
                              for n, r in enumerate(doc["targets"])]
        if isinstance(doc.get("obstacles"), list):
            obstacles: list[Any] = []
            for n, record in enumerate(doc["obstacles"]):
                field = f"obstacles[{n}]"
                if isinstance(record, Mapping) and "geojson" in record:
                    obstacles.extend(self.geojson(record, field))
                else:
                    obstacles.append(self.obstacle(record, field))
            out["obstacles"] = obstacles
        if isinstance(doc.get("events"), list):
            out["events"] = [self.event(r, f"events[{n}]") for n, r in enumerate(doc["events"])]
        return out

    def region(self, table: Mapping[str, Any]) -> Mapping[str, Any]:
        if "bounds_latlon" not in table:
            return table
        field = "region.bounds_latlon"
        south, west, north, east = self.read.array(table["bounds_latlon"], field, 4)
        south, north = (_latlon(self.read, [v, 0.0], f"{field}[{k}]")[0]
                        for k, v in ((0, south), (2, north)))
        west, east = (_latlon(self.read, [0.0, v], f"{field}[{k}]")[1]
                      for k, v in ((1, west), (3, east)))
        if not (south < north and west < east):
            raise self.read.fail(field, "must satisfy south < north and west < east (a region "
                                 "across the antimeridian is not supported)")
        self._metres([(south, west), (north, east), (south, east), (north, west)], field)
        rest = {k: v for k, v in table.items() if k != "bounds_latlon"}
        return {**rest, "bounds": list(self.frame.region_from_latlon((south, west, north,
                                                                      east)))}

    def located(self, record: Any, field: str) -> Any:
        """A target (or any record) with ``latlon`` as ``position``."""
        if not isinstance(record, Mapping) or "latlon" not in record:
            return record
        rest = {k: v for k, v in record.items() if k != "latlon"}
        return {**rest, "position": self.point(record["latlon"], f"{field}.latlon")}

    def uav(self, record: Any, field: str) -> Any:
        if not isinstance(record, Mapping) or "bearing" not in record:
            return self.located(record, field)
        if "heading" in record:
            raise self.read.fail(f"{field}.bearing", "give heading or bearing, not both")
        bearing = self.read.magnitude(record["bearing"], f"{field}.bearing", 1e6)
        out = dict(self.located(record, field))
        del out["bearing"]
        if "latlon" in record:
            lat, lon = _latlon(self.read, record["latlon"], f"{field}.latlon")
        else:  # a metre position in an anchored frame: true north there
            xy = out.get("position")
            try:
                lat_a, lon_a = self.frame.to_latlon(float(xy[0]), float(xy[1]))
                lat, lon = float(lat_a), float(lon_a)
            except (TypeError, ValueError, IndexError):
                return out  # the reader names the bad position
        out["heading"] = self.frame.heading_from_bearing(lat, lon, bearing)
        return out

    def obstacle(self, record: Any, field: str) -> Any:
        if not isinstance(record, Mapping):
            return record
        out = dict(record)
        if "polygon_latlon" in record:
            if "polygon" in record:
                raise self.read.fail(f"{field}.polygon_latlon", "give polygon or "
                                     "polygon_latlon, not both")
            vertices = self.read.array(record["polygon_latlon"], f"{field}.polygon_latlon")
            del out["polygon_latlon"]
            out["polygon"] = [self.point(v, f"{field}.polygon_latlon[{n}]")
                              for n, v in enumerate(vertices)]
        circle = record.get("circle")
        if isinstance(circle, Mapping) and "center_latlon" in circle:
            if "center" in circle:
                raise self.read.fail(f"{field}.circle.center_latlon", "give center or "
                                     "center_latlon, not both")
            rest = {k: v for k, v in circle.items() if k != "center_latlon"}
            out["circle"] = {**rest, "center": self.point(circle["center_latlon"],
                                                          f"{field}.circle.center_latlon")}
        return out

    def event(self, record: Any, field: str) -> Any:
        if not isinstance(record, Mapping):
            return record
        out = dict(self.located(record, field))
        if isinstance(record.get("target"), Mapping):
            out["target"] = self.located(record["target"], f"{field}.target")
        obstacle = record.get("obstacle")
        if isinstance(obstacle, Mapping):
            if "geojson" in obstacle:
                raise self.read.fail(f"{field}.obstacle.geojson", "a GeoJSON file is read in "
                                     "[[obstacles]] only; an appearing obstacle takes "
                                     "polygon_latlon or circle.center_latlon")
            out["obstacle"] = self.obstacle(obstacle, f"{field}.obstacle")
        return out

    def geojson(self, record: Mapping[str, Any], field: str) -> list[dict[str, Any]]:
        """The obstacles of a GeoJSON file: one per Polygon, one per part of a
        MultiPolygon."""
        import shapely

        from .io import ScenarioError, parse_document, read_input

        read = self.read
        table = read.table(record, field, {"geojson", "id"})
        name = read.string(table["geojson"], f"{field}.geojson")
        prefix = read.string(table["id"], f"{field}.id") if "id" in table else None
        path = Path(name)
        if not path.is_absolute():
            path = Path(read.source).parent / path
        where = f"{field}.geojson"
        try:
            data = parse_document(read_input(path), str(path), "json")
        except ScenarioError as exc:
            raise read.fail(where, f"{name}: {exc.problem}") from None
        features = _features(data)
        if features is None:
            raise read.fail(where, f"{name}: not GeoJSON (want a FeatureCollection, a Feature, "
                            "a Polygon or a MultiPolygon)")
        polygons: list[tuple[str, Any]] = []
        for k, feature in features:
            geometry = feature.get("geometry") if "geometry" in feature else feature
            kind = geometry.get("type") if isinstance(geometry, Mapping) else None
            label = f"features[{k}]" if k is not None else str(kind)
            if kind == "Polygon":
                polygons.append((label, geometry.get("coordinates")))
            elif kind == "MultiPolygon" and isinstance(geometry.get("coordinates"), list):
                polygons.extend((f"{label}.coordinates[{p}]", part)
                                for p, part in enumerate(geometry["coordinates"]))
            else:
                raise read.fail(where, f"{name}: {label} is {kind or 'no geometry'}; only "
                                "Polygon and MultiPolygon features are no-fly zones")
        if not polygons:
            raise read.fail(where, f"{name}: holds no polygons")
        out = []
        for n, (label, rings) in enumerate(polygons):
            ring = _outer_ring(read, rings, where, f"{name}: {label}")
            vertices = self._metres(ring, where)
            if not shapely.Polygon(vertices).is_valid or shapely.Polygon(vertices).area <= 0:
                raise read.fail(where, f"{name}: {label}: must be a simple polygon with "
                                "positive area (no self-intersection)")
            entry: dict[str, Any] = {"polygon": vertices}
            feature_name = _feature_name(features, label)
            ident = prefix if prefix and len(polygons) == 1 else (
                f"{prefix}-{n + 1}" if prefix else feature_name)
            if ident:
                entry["id"] = ident
            out.append(entry)
        return out


def _features(data: Any) -> list[tuple[int | None, Mapping[str, Any]]] | None:
    """(index, feature or geometry) pairs of a GeoJSON document, None if it is not one."""
    if not isinstance(data, Mapping):
        return None
    kind = data.get("type")
    if kind == "FeatureCollection" and isinstance(data.get("features"), list):
        return [(k, f if isinstance(f, Mapping) else {}) for k, f in enumerate(data["features"])]
    if kind == "Feature":
        return [(0, data)]
    if kind in ("Polygon", "MultiPolygon"):
        return [(None, data)]
    return None


def _feature_name(features: list[tuple[int | None, Mapping[str, Any]]], label: str
                  ) -> str | None:
    """A feature's ``properties.name`` (or ``properties.id``, or its ``id``), with the part
    number of a MultiPolygon part."""
    if not label.startswith("features["):
        return None
    k = int(label[len("features["):label.index("]")])
    feature = dict(features)[k]
    props = feature.get("properties")
    props = props if isinstance(props, Mapping) else {}
    base = next((v for v in (props.get("name"), props.get("id"), feature.get("id"))
                 if isinstance(v, str | int) and not isinstance(v, bool) and str(v).strip()),
                None)
    if base is None:
        return None
    part = label.partition(".coordinates[")[2].rstrip("]")
    return f"{base}-{int(part) + 1}" if part else str(base)


def _outer_ring(read: _Reader, rings: Any, field: str, label: str) -> list[tuple[float, float]]:
    """The (latitude, longitude) vertices of a GeoJSON polygon without holes, the closing
    vertex dropped. GeoJSON positions are [longitude, latitude(, altitude)]."""
    if not isinstance(rings, list) or not rings or not isinstance(rings[0], list):
        raise read.fail(field, f"{label}: coordinates must be an array of linear rings")
    if len(rings) > 1:
        raise read.fail(field, f"{label}: has {len(rings) - 1} holes; an obstacle is a polygon "
                        "without holes (split the zone into polygons)")
    points = []
    for n, position in enumerate(rings[0]):
        if not (isinstance(position, list) and len(position) in (2, 3)
                and all(isinstance(v, int | float) and not isinstance(v, bool)
                        and math.isfinite(v) for v in position)):
            raise read.fail(field, f"{label}: position {n} must be [longitude, latitude], got "
                            f"{json.dumps(position)[:40]}")
        lon, lat = float(position[0]), float(position[1])
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise read.fail(field, f"{label}: position {n} [{lon:g}, {lat:g}] is out of range "
                            "(longitude in [-180, 180], latitude in [-90, 90])")
        points.append((lat, lon))
    if len(points) > 1 and points[0] == points[-1]:
        points.pop()
    if len(points) < 3:
        raise read.fail(field, f"{label}: needs at least 3 distinct vertices, got {len(points)}")
    return points
