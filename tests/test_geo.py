"""Geographic scenarios: [geo], latlon, bearing, polygon_latlon, center_latlon, bounds_latlon,
GeoJSON no-fly zones and latlon events, converted through the stated transverse Mercator."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pyproj
import pytest

from missionopt.cli import EXIT_INPUT, EXIT_OK, main
from missionopt.geo import LocalFrame, axis_labels
from missionopt.pipeline import SolveOptions, plan
from missionopt.scenario import ScenarioError, load_scenario, save_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"
ORIGIN = (47.3769, 8.5417)


def _proj(origin: tuple[float, float]) -> pyproj.Proj:
    """The projection as the format states it, built here apart from missionopt.geo."""
    lat, lon = origin
    return pyproj.Proj(f"+proj=tmerc +lat_0={lat} +lon_0={lon} +k=1 +x_0=0 +y_0=0 "
                       "+datum=WGS84")


def geographic_copy(model: Path, origin: tuple[float, float] = ORIGIN) -> str:
    """The TOML of ``model`` with every point as latitude/longitude and every heading as a
    true bearing, converted through the stated projection."""
    doc = tomllib.loads(model.read_text())
    proj = _proj(origin)

    def latlon(p: list[float]) -> str:
        lon, lat = proj(p[0], p[1], inverse=True)
        return f"[{lat!r}, {lon!r}]"

    def bearing(p: list[float], heading: float) -> float:
        lon, lat = proj(p[0], p[1], inverse=True)
        x0, y0 = proj(lon, lat)
        x1, y1 = proj(lon, lat + 1e-5)  # true north, as the frame sees it here
        return math.degrees(math.atan2(y1 - y0, x1 - x0) - heading)

    lines = [f'name = "{doc["name"]}"', "[geo]", f"origin = {list(origin)}",
             "altitude = 120.0", "layer = 15.0", "[params]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in doc["params"].items()]
    lines += ["[defaults]"] + [f"{k} = {v!r}" for k, v in doc["defaults"].items()]
    xmin, ymin, xmax, ymax = doc["region"]["bounds"]
    (west, south), (east, north) = (proj(xmin, ymin, inverse=True),
                                    proj(xmax, ymax, inverse=True))
    lines += ["[region]", f"bounds_latlon = [{south!r}, {west!r}, {north!r}, {east!r}]"]
    for u in doc["uavs"]:
        lines += ["[[uavs]]", f'id = "{u["id"]}"', f"latlon = {latlon(u['position'])}",
                  f"bearing = {bearing(u['position'], u['heading'])!r}",
                  f"resources = {u['resources']}"]
    for t in doc["targets"]:
        lines += ["[[targets]]", f'id = "{t["id"]}"', f"latlon = {latlon(t['position'])}",
                  f"requirement = {t['requirement']}", f"value = {t['value']!r}"]
    for o in doc.get("obstacles", []):
        lines += ["[[obstacles]]", f'id = "{o["id"]}"']
        if "polygon" in o:
            lines.append("polygon_latlon = [" + ", ".join(map(latlon, o["polygon"])) + "]")
        else:
            c = o["circle"]
            lines.append(f"circle = {{ center_latlon = {latlon(c['center'])}, "
                         f"radius = {c['radius']!r} }}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def geo_5_1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("geo") / "paper_5_1_geo.toml"
    path.write_text(geographic_copy(MODELS / "paper_5_1.toml"))
    return path


def test_geographic_copy_of_5_1_places_every_point_as_the_metre_file(geo_5_1: Path) -> None:
    metre, geo = load_scenario(MODELS / "paper_5_1.toml"), load_scenario(geo_5_1)
    assert geo.geo is not None and geo.geo.origin == ORIGIN
    for a, b in zip(metre.uavs, geo.uavs, strict=True):
        assert math.dist(a.position, b.position) < 1e-6
        assert abs(math.remainder(a.heading - b.heading, 2 * math.pi)) < 1e-9
    for a, b in zip(metre.targets, geo.targets, strict=True):
        assert math.dist(a.position, b.position) < 1e-6
    assert math.dist(metre.obstacles[1].center, geo.obstacles[1].center) < 1e-6
    for p, q in zip(metre.obstacles[0].vertices, geo.obstacles[0].vertices, strict=True):
        assert math.dist(p, q) < 1e-6
    # The lat/lon box holds the metre box (its edges are curves in the frame).
    assert geo.region[0] <= 1e-6 and geo.region[1] <= 1e-6
    assert geo.region[2] >= 3200 - 1e-6 and geo.region[3] >= 3200 - 1e-6


def test_geographic_copy_of_5_1_solves_to_the_same_plan(geo_5_1: Path) -> None:
    options = SolveOptions(estimator="straight", planner="none")
    metre = plan(load_scenario(MODELS / "paper_5_1.toml"), options)
    geo = plan(load_scenario(geo_5_1), options)
    a, b = metre.to_json(), geo.to_json()
    assert a["coalitions"] == b["coalitions"] and a["sequences"] == b["sequences"]
    assert b["utility"] == pytest.approx(a["utility"], abs=1e-6)
    assert b["scenario"]["geo"] == {"origin": list(ORIGIN), "altitude": 120.0, "layer": 15.0}
    assert "geo" not in a["scenario"]  # metre results keep their exact keys


def test_bearing_is_clockwise_from_true_north() -> None:
    frame = LocalFrame(ORIGIN)
    assert frame.heading_from_bearing(*ORIGIN, 0.0) == pytest.approx(math.pi / 2, abs=1e-9)
    assert frame.heading_from_bearing(*ORIGIN, 90.0) == pytest.approx(0.0, abs=1e-9)
    assert frame.heading_from_bearing(*ORIGIN, 60.0) == pytest.approx(math.radians(30), abs=1e-9)
    # East of the origin's meridian true north leans west of the frame's y axis.
    assert frame.north_heading(ORIGIN[0], ORIGIN[1] + 0.1) > math.pi / 2


def test_save_and_reload_keep_the_geo_table(geo_5_1: Path, tmp_path: Path) -> None:
    scenario = load_scenario(geo_5_1)
    for suffix in (".toml", ".json"):
        out = tmp_path / f"again{suffix}"
        save_scenario(scenario, out)
        assert load_scenario(out) == scenario


def test_validate_prints_both_frames_and_the_distortion(geo_5_1: Path, capsys) -> None:
    assert main(["validate", str(geo_5_1)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "region in metres from the origin: x 0.0 to 3201.7 (east), y 0.0 to 3200.0" in out
    assert "region in degrees: south 47.376" in out and "east 8.584" in out
    error = LocalFrame(ORIGIN).scale_error(load_scenario(geo_5_1).region)
    assert 1e-8 < error < 1e-6  # 3.2 km from the meridian: about 1.3e-7
    assert f"scale factor error at most {error:.2e}" in out
    assert "altitudes: 120 m to 195 m above home, 15 m apart" in out


def test_figures_label_axes_in_metres_from_the_origin(geo_5_1: Path) -> None:
    x, y = axis_labels(load_scenario(geo_5_1))
    assert x == "x: metres east of 47.376900 N, 8.541700 E"
    assert y == "y: metres north of 47.376900 N, 8.541700 E"
    assert axis_labels(load_scenario(MODELS / "paper_5_1.toml")) == ("x (m)", "y (m)")


BASE = """name = "g"
[geo]
origin = [44.5, -0.45]
altitude = 100.0
[region]
bounds_latlon = [44.49, -0.46, 44.52, -0.42]
[[uavs]]
id = "U1"
latlon = [44.495, -0.455]
bearing = 45.0
resources = [1]
[[targets]]
id = "T1"
latlon = [44.51, -0.43]
requirement = [1]
value = 10.0
"""


def _zones(tmp_path: Path, doc: object, name: str = "zones.geojson") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def _square(lon: float, lat: float, d: float = 0.002) -> list[list[float]]:
    return [[lon, lat], [lon + d, lat], [lon + d, lat + d], [lon, lat + d], [lon, lat]]


def test_geojson_polygons_and_multipolygons_become_obstacles(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    _zones(tmp_path / "sub", {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "airfield"},
         "geometry": {"type": "Polygon", "coordinates": [_square(-0.45, 44.50)]}},
        {"type": "Feature", "properties": {},
         "geometry": {"type": "MultiPolygon", "coordinates": [[_square(-0.44, 44.50)],
                                                              [_square(-0.44, 44.51)]]}}]})
    path = tmp_path / "s.toml"
    path.write_text(BASE + '[[obstacles]]\ngeojson = "sub/zones.geojson"\n'
                    '[[obstacles]]\nid = "mast"\n'
                    'circle = { center_latlon = [44.515, -0.45], radius = 50.0 }\n')
    scenario = load_scenario(path)
    assert [o.id for o in scenario.obstacles] == ["airfield", None, None, "mast"]
    x, y = _proj((44.5, -0.45))(-0.45, 44.50)
    assert scenario.obstacles[0].vertices[0] == pytest.approx((x, y), abs=1e-6)
    assert len(scenario.obstacles[0].vertices) == 4  # the closing position dropped
    cx, cy = _proj((44.5, -0.45))(-0.45, 44.515)
    assert scenario.obstacles[3].center == pytest.approx((cx, cy), abs=1e-6)


def test_latlon_events(tmp_path: Path) -> None:
    path = tmp_path / "e.toml"
    path.write_text(BASE + """[[events]]
t = 5.0
kind = "target_moves"
target = "T1"
latlon = [44.511, -0.431]
[[events]]
t = 6.0
kind = "target_appears"
target = { id = "T2", latlon = [44.505, -0.44], requirement = [1], value = 5.0 }
[[events]]
t = 7.0
kind = "obstacle_appears"
obstacle = { polygon_latlon = [[44.492, -0.458], [44.493, -0.458], [44.493, -0.457]] }
""")
    scenario = load_scenario(path)
    proj = _proj((44.5, -0.45))
    assert scenario.events[0].position == pytest.approx(proj(-0.431, 44.511), abs=1e-6)
    assert scenario.events[1].new_target.position == pytest.approx(proj(-0.44, 44.505),
                                                                   abs=1e-6)
    assert scenario.events[2].obstacle.vertices[0] == pytest.approx(proj(-0.458, 44.492),
                                                                    abs=1e-6)


BAD = {
    "mixed": (BASE.replace('latlon = [44.51, -0.43]', 'position = [1000.0, 1000.0]'),
              "targets[0].position", "mixes latitude/longitude with metre positions"),
    "no geo": (BASE.replace("[geo]\norigin = [44.5, -0.45]\naltitude = 100.0\n", ""),
               "region.bounds_latlon", "needs a [geo] table"),
    "latitude": (BASE.replace("[44.51, -0.43]", "[95.0, -0.43]"), "targets[0].latlon[0]",
                 "latitude must lie in [-90, 90], got 95"),
    "longitude": (BASE.replace("[44.495, -0.455]", "[44.495, 200.0]"), "uavs[0].latlon[1]",
                  "longitude must lie in [-180, 180], got 200"),
    "origin": (BASE.replace("origin = [44.5, -0.45]", "origin = [44.5, -181.0]"),
               "geo.origin[1]", "longitude must lie in [-180, 180]"),
    "bounds": (BASE.replace("[44.49, -0.46, 44.52, -0.42]", "[44.52, -0.46, 44.49, -0.42]"),
               "region.bounds_latlon", "south < north"),
    "both": (BASE.replace("bearing = 45.0", "bearing = 45.0\nheading = 1.0"),
             "uavs[0].bearing", "give heading or bearing, not both"),
    "altitude": (BASE.replace("altitude = 100.0\n", ""), "geo.altitude", "missing"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_geo_input_is_one_line(case: str, tmp_path: Path, capsys) -> None:
    text, field, problem = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert err.value.field == field and problem in err.value.problem
    assert main(["validate", str(path)]) == EXIT_INPUT
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and problem in lines[0]


@pytest.mark.parametrize(("content", "problem"), [
    (None, "No such file"),
    ("{not json", "invalid JSON"),
    ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "LineString",
                                         "coordinates": [[-0.45, 44.5], [-0.44, 44.5]]}}]},
     "features[0] is LineString; only Polygon and MultiPolygon"),
    ({"type": "FeatureCollection", "features": []}, "holds no polygons"),
    ({"type": "Topology"}, "not GeoJSON"),
    ({"type": "Polygon", "coordinates": [_square(-0.45, 44.5), _square(-0.449, 44.5005, 0.0005)]},
     "holes"),
    ({"type": "Polygon", "coordinates": [[[-0.45, 44.5], [-0.44, 44.51], [-0.44, 44.5],
                                          [-0.45, 44.51], [-0.45, 44.5]]]},
     "simple polygon"),
    ({"type": "Polygon", "coordinates": [[[-0.45, 94.5], [-0.44, 44.5], [-0.44, 44.51]]]},
     "out of range"),
])
def test_bad_geojson_is_one_line(content: object, problem: str, tmp_path: Path,
                                 capsys) -> None:
    if isinstance(content, str):
        (tmp_path / "zones.geojson").write_text(content)
    elif content is not None:
        _zones(tmp_path, content)
    path = tmp_path / "bad.toml"
    path.write_text(BASE + '[[obstacles]]\ngeojson = "zones.geojson"\n')
    assert main(["validate", str(path)]) == EXIT_INPUT
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    assert "obstacles[0].geojson" in lines[0] and "zones.geojson" in lines[0]
    assert problem in lines[0]


def test_shipped_geographic_model_is_valid() -> None:
    scenario = load_scenario(MODELS / "forest_fire_geo.toml")
    metre = load_scenario(MODELS / "forest_fire.toml")
    assert scenario.geo is not None and len(scenario.obstacles) == len(metre.obstacles)
    assert [o.id for o in scenario.obstacles] == [o.id for o in metre.obstacles]
    for a, b in zip(metre.uavs, scenario.uavs, strict=True):
        assert math.dist(a.position, b.position) < 0.2  # rounded to 1e-6 degree
