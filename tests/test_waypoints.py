"""missionopt waypoints: QGroundControl, MAVLink, KML and GeoJSON files of the paper's 5.1 plan,
each read back by an independent reader; the sampling tolerance; the L1 check; bad input."""

from __future__ import annotations

import json
import math
import os
import xml.etree.ElementTree as ET
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pyproj
import pytest
import shapely
from pymavlink import mavwp

from missionopt.cli import EXIT_INFEASIBLE, EXIT_INPUT, EXIT_OK, main
from missionopt.follow.reference import PathTable
from missionopt.geometry import PHPath, PHQuintic
from missionopt.waypoints import sample_legs

GOLDEN = (Path(__file__).resolve().parent / "golden"
          / "model-paper_5_1-visgraph-negotiation-cpso.json")
ORIGIN = (47.3769, 8.5417)
GEO = {"origin": list(ORIGIN), "altitude": 120.0, "layer": 15.0}
KML = "{http://www.opengis.net/kml/2.2}"


def _result() -> dict[str, Any]:
    return json.loads(GOLDEN.read_text())


@pytest.fixture(scope="module")
def geo_result(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 5.1 plan with its scenario anchored at ORIGIN (a [geo] table, metre positions)."""
    doc = _result()
    doc["scenario"]["geo"] = GEO
    path = tmp_path_factory.mktemp("result") / "p51.json"
    path.write_text(json.dumps(doc))
    return path


def _proj() -> pyproj.Proj:
    return pyproj.Proj(f"+proj=tmerc +lat_0={ORIGIN[0]} +lon_0={ORIGIN[1]} +k=1 +x_0=0 "
                       "+y_0=0 +datum=WGS84")


def _legs(uav: str) -> list[PHPath]:
    return [PHPath.from_list(leg["segments"]) for leg in _result()["paths"][uav]["legs"]]


FLYING = ("U1", "U2", "U3", "U4", "U5")  # U6 stays at base
ALTITUDE = {u: 120.0 + 15.0 * k for k, u in enumerate(("U1", "U2", "U3", "U4", "U5", "U6"))}


def _run(geo_result: Path, fmt: str, out: Path, *extra: str) -> int:
    return main(["waypoints", str(geo_result), "--format", fmt, "--out", str(out), *extra])


# A structural schema of the QGroundControl plan: key -> type, nested; lists of one schema.
ITEM = {"autoContinue": bool, "command": int, "doJumpId": int, "frame": int,
        "params": [(int, float, type(None))], "type": str}
PLAN = {"fileType": str, "version": int, "groundStation": str,
        "mission": {"cruiseSpeed": (int, float), "firmwareType": int, "hoverSpeed": (int, float),
                    "items": [ITEM], "plannedHomePosition": [(int, float)], "vehicleType": int,
                    "version": int},
        "geoFence": {"circles": [{"circle": {"center": [(int, float)], "radius": (int, float)},
                                  "inclusion": bool, "version": int}],
                     "polygons": [{"inclusion": bool, "polygon": [[(int, float)]],
                                   "version": int}],
                     "version": int},
        "rallyPoints": {"points": list, "version": int}}


def conforms(value: Any, schema: Any, where: str = "plan") -> None:
    if isinstance(schema, dict):
        assert isinstance(value, dict), where
        for key, sub in schema.items():
            assert key in value, f"{where}.{key} missing"
            conforms(value[key], sub, f"{where}.{key}")
    elif isinstance(schema, list) and schema:
        assert isinstance(value, list), where
        for n, item in enumerate(value):
            conforms(item, schema[0], f"{where}[{n}]")
    else:
        kinds = schema if isinstance(schema, tuple) else (schema,)
        assert isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds
                                                 ), f"{where}: {value!r}"


def test_qgc_plans_conform_and_hold_the_mission(geo_result: Path, tmp_path: Path) -> None:
    assert _run(geo_result, "qgc", tmp_path) == EXIT_OK
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{u}.plan" for u in FLYING]
    result = _result()
    for uav in FLYING:
        plan = json.loads((tmp_path / f"{uav}.plan").read_text())
        conforms(plan, PLAN)
        mission = plan["mission"]
        assert (plan["fileType"], plan["version"], mission["vehicleType"]) == ("Plan", 1, 1)
        assert mission["cruiseSpeed"] == 50.0
        items = mission["items"]
        assert items[0]["command"] == 178 and items[0]["params"][1] == 50.0
        assert all(i["command"] == 16 and i["frame"] == 3 for i in items[1:])
        assert {i["params"][6] for i in items[1:]} == {ALTITUDE[uav]}
        assert [i["doJumpId"] for i in items] == list(range(1, len(items) + 1))
        fence = plan["geoFence"]
        assert len(fence["polygons"]) == 1 and len(fence["circles"]) == 1
        assert not any(f["inclusion"] for f in fence["polygons"] + fence["circles"])
        assert fence["circles"][0]["circle"]["radius"] == 200.0
        meta = mission["missionopt"]
        assert meta["tolerance_m"] == 2.0
        legs = result["paths"][uav]["legs"]
        assert [(a["target"], a["time_s"]) for a in meta["planned_arrivals"]] == [
            (leg["target"], leg["arrival_time"]) for leg in legs]
        for arrival in meta["planned_arrivals"]:  # the target's own waypoint
            lat, lon = items[arrival["item"] - 1]["params"][4:6]
            x, y = _proj()(lon, lat)
            target = next(t for t in result["scenario"]["targets"]
                          if t["id"] == arrival["target"])
            assert math.dist((x, y), target["position"]) < 0.02


def test_mavlink_files_load_in_pymavlink(geo_result: Path, tmp_path: Path) -> None:
    assert _run(geo_result, "mavlink", tmp_path) == EXIT_OK
    assert _run(geo_result, "qgc", tmp_path) == EXIT_OK
    for uav in FLYING:
        text = (tmp_path / f"{uav}.waypoints").read_text()
        assert text.startswith("QGC WPL 110\n") and "tolerance 2 m" in text
        loader = mavwp.MAVWPLoader()
        count = loader.load(str(tmp_path / f"{uav}.waypoints"))
        plan = json.loads((tmp_path / f"{uav}.plan").read_text())["mission"]["items"]
        assert count == len(plan) + 1  # home first
        home, speed = loader.wp(0), loader.wp(1)
        assert home.seq == 0 and home.current == 1
        assert (speed.command, speed.param2) == (178, 50.0)
        for k, item in enumerate(plan[1:], start=2):
            wp = loader.wp(k)
            assert (wp.seq, wp.frame, wp.command, wp.z) == (k, 3, 16, ALTITUDE[uav])
            assert (wp.x, wp.y) == pytest.approx(tuple(item["params"][4:6]), abs=1e-12)
        assert (home.x, home.y) == (loader.wp(2).x, loader.wp(2).y)


def test_kml_parses_with_paths_targets_and_obstacles(geo_result: Path, tmp_path: Path) -> None:
    assert _run(geo_result, "kml", tmp_path) == EXIT_OK
    root = ET.parse(tmp_path / "mission.kml").getroot()
    assert root.tag == f"{KML}kml"
    folders = {f.findtext(f"{KML}name"): f for f in root.iter(f"{KML}Folder")}
    assert set(folders) == {"paths", "targets", "obstacles"}
    lines = folders["paths"].findall(f".//{KML}Placemark")
    assert [p.findtext(f"{KML}name") for p in lines] == list(FLYING)
    for placemark in lines:
        uav = placemark.findtext(f"{KML}name")
        line = placemark.find(f".//{KML}LineString")
        assert line.findtext(f"{KML}altitudeMode") == "relativeToGround"
        coords = [tuple(map(float, c.split(","))) for c in
                  line.findtext(f"{KML}coordinates").split()]
        assert {c[2] for c in coords} == {ALTITUDE[uav]}
        data = {d.get("name"): d.findtext(f"{KML}value")
                for d in placemark.iter(f"{KML}Data")}
        assert data["tolerance_m"] == "2.0"
    targets = {p.findtext(f"{KML}name"): {d.get("name"): d.findtext(f"{KML}value")
                                           for d in p.iter(f"{KML}Data")}
               for p in folders["targets"].findall(f".//{KML}Placemark")}
    result = _result()
    for target, members in result["coalitions"].items():
        assert targets[target]["coalition"].split() == members
        assert float(targets[target]["arrival_time_s"]) == pytest.approx(
            result["planned"]["arrival_times"][target], abs=1e-3)
    assert len(folders["obstacles"].findall(f".//{KML}Polygon")) == 2


def test_geojson_reads_in_shapely(geo_result: Path, tmp_path: Path) -> None:
    assert _run(geo_result, "geojson", tmp_path) == EXIT_OK
    doc = json.loads((tmp_path / "mission.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and doc["missionopt"]["tolerance_m"] == 2.0
    kinds: dict[str, list[Any]] = {}
    for feature in doc["features"]:
        shape = shapely.geometry.shape(feature["geometry"])
        assert shape.is_valid
        kinds.setdefault(feature["properties"]["kind"], []).append((shape, feature))
    assert [f["properties"]["uav"] for _, f in kinds["path"]] == list(FLYING)
    assert all(s.geom_type == "LineString" and s.has_z for s, _ in kinds["path"])
    scenario = _result()["scenario"]
    for shape, feature in kinds["path"]:  # [longitude, latitude]: starts at the UAV
        start = next(u for u in scenario["uavs"] if u["id"] == feature["properties"]["uav"])
        assert math.dist(_proj()(shape.coords[0][0], shape.coords[0][1]),
                         start["position"]) < 0.02
    assert {f["properties"]["id"] for _, f in kinds["target"]} == {"T1", "T2"}
    obstacles = {f["properties"]["id"]: s for s, f in kinds["obstacle"]}
    assert set(obstacles) == {"east-block", "west-hill"}
    assert all(shapely.Polygon(s.exterior).exterior.is_ccw for s in obstacles.values())


def _written_xy(path: Path) -> np.ndarray:
    items = json.loads(path.read_text())["mission"]["items"][1:]
    lon = [i["params"][5] for i in items]
    lat = [i["params"][4] for i in items]
    return np.column_stack(_proj()(lon, lat))


@pytest.mark.parametrize("tolerance", [2.0, 0.5])
def test_written_waypoints_stay_within_tolerance_of_the_curve(geo_result: Path, tmp_path: Path,
                                                              tolerance: float) -> None:
    assert _run(geo_result, "qgc", tmp_path, "--tolerance", str(tolerance)) == EXIT_OK
    counts = []
    for uav in FLYING:
        xy = _written_xy(tmp_path / f"{uav}.plan")
        counts.append(len(xy))
        curve = PathTable.from_paths(_legs(uav), ds=0.5).xy  # chords within 0.7 mm
        polyline = shapely.LineString(xy)
        assert shapely.distance(shapely.points(curve), polyline).max() <= tolerance
        along = np.vstack([np.linspace(a, b, 12) for a, b in pairwise(xy)])
        assert shapely.distance(shapely.points(along),
                                shapely.LineString(curve)).max() <= tolerance + 1e-3
    # Curvature-adaptive: far fewer vertices than a uniform 10 m sampling of 11 km of paths.
    assert sum(counts) < (60 if tolerance == 2.0 else 120) * len(FLYING)


def test_sampling_gives_a_straight_leg_one_chord_and_bends_many() -> None:
    straight = PHPath([PHQuintic.from_control_points(
        [[0, 0], [100, 0], [200, 0], [300, 0], [400, 0], [500, 0]])])
    assert len(sample_legs([straight], 2.0).xy) == 2
    bend = _legs("U3")
    coarse, fine = sample_legs(bend, 2.0), sample_legs(bend, 0.5)
    assert len(fine.xy) > len(coarse.xy) > 2
    # Halving the tolerance four times needs about twice the chords (sagitta ~ chord^2).
    assert len(fine.xy) < 3 * len(coarse.xy)


def test_check_flies_the_5_1_waypoints_within_the_bound(geo_result: Path, tmp_path: Path,
                                                        capsys) -> None:
    assert _run(geo_result, "qgc", tmp_path, "--check") == EXIT_OK
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines()
            if line.split() and line.split()[0] in {"T1", "T2", *FLYING}}
    assert all(float(rows[t][1]) <= 1.0 for t in ("T1", "T2"))
    assert all(float(rows[u][2]) < 10.0 for u in FLYING)  # worst distance from the path
    assert "check: pass: max arrival spread" in out


def test_check_fails_when_a_member_flies_at_another_speed(tmp_path: Path, capsys) -> None:
    doc = _result()
    doc["scenario"]["geo"] = GEO
    doc["scenario"]["uavs"][1]["speed"] = 45.0  # U2 of T1's coalition, planned at 50 m/s
    path = tmp_path / "slow.json"
    path.write_text(json.dumps(doc))
    assert _run(path, "mavlink", tmp_path / "out", "--check") == EXIT_INFEASIBLE
    out = capsys.readouterr().out
    assert "check: FAIL" in out


def test_a_metre_result_needs_an_origin(tmp_path: Path, capsys) -> None:
    code = main(["waypoints", str(GOLDEN), "--format", "kml", "--out", str(tmp_path / "o")])
    assert code == EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "give --origin LAT,LON" in err[0]
    assert not (tmp_path / "o").exists()
    code = main(["waypoints", str(GOLDEN), "--format", "kml", "--out", str(tmp_path / "o"),
                 "--origin", "47.3769,8.5417"])
    assert code == EXIT_OK and (tmp_path / "o" / "mission.kml").is_file()


def test_origin_on_a_geographic_result_and_bad_flags_are_refused(geo_result: Path,
                                                                 tmp_path: Path,
                                                                 capsys) -> None:
    assert _run(geo_result, "qgc", tmp_path, "--origin", "1,2") == EXIT_INPUT
    assert "drop --origin" in capsys.readouterr().err
    for flags in (["--origin", "95,2"], ["--origin", "47"], ["--tolerance", "0.05"],
                  ["--tolerance", "nan"]):
        with pytest.raises(SystemExit) as exit_:
            _run(geo_result, "qgc", tmp_path, *flags)
        assert exit_.value.code == EXIT_INPUT
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_a_result_without_paths_is_refused(tmp_path: Path, capsys) -> None:
    doc = _result()
    doc["scenario"]["geo"] = GEO
    doc["paths"] = {}
    path = tmp_path / "nopaths.json"
    path.write_text(json.dumps(doc))
    assert main(["waypoints", str(path), "--format", "qgc", "--out", str(tmp_path / "o")]
                ) == EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no planned paths" in err[0]


def test_output_folders_are_made_and_files_replaced_atomically(geo_result: Path,
                                                               tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "c"
    assert _run(geo_result, "geojson", out) == EXIT_OK
    (out / "mission.geojson").write_text("old")
    assert _run(geo_result, "geojson", out) == EXIT_OK
    assert json.loads((out / "mission.geojson").read_text())["type"] == "FeatureCollection"
    assert sorted(os.listdir(out)) == ["mission.geojson"]  # no temporary file left


def test_special_output_paths_are_refused_before_any_work(geo_result: Path, tmp_path: Path,
                                                          capsys) -> None:
    (tmp_path / "U3.plan").mkdir()
    assert _run(geo_result, "qgc", tmp_path) == EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "U3.plan: exists and is a folder" in err[0]
    assert sorted(os.listdir(tmp_path)) == ["U3.plan"]  # not even U1.plan was written
    os.mkfifo(tmp_path / "mission.kml")
    assert _run(geo_result, "kml", tmp_path) == EXIT_INPUT
    assert "mission.kml: exists and is not a regular file" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(SystemExit) as exit_:
        _run(geo_result, "kml", afile)
    assert exit_.value.code == EXIT_INPUT


def test_uav_ids_cannot_leave_the_output_folder(tmp_path: Path) -> None:
    doc = _result()
    doc["scenario"]["geo"] = GEO
    renamed = json.loads(json.dumps(doc).replace('"U1"', '"../U1"'))
    path = tmp_path / "renamed.json"
    path.write_text(json.dumps(renamed))
    out = tmp_path / "out"
    assert main(["waypoints", str(path), "--format", "qgc", "--out", str(out)]) == EXIT_OK
    assert (out / "_.._U1.plan").is_file() and not (tmp_path / "U1.plan").exists()
