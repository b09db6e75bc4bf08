"""Reading a saved result (``missionopt solve --json``) back, for ``plot`` and ``follow``.

Only the parts those commands read are checked, so that a hand-edited or foreign JSON file
fails with one line naming the file, the field and the problem instead of deep in the drawing
or simulation code.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

from ..geometry import PHPath
from ..scenario import Scenario, ScenarioError, scenario_from_dict
from ..scenario.io import parse_document, read_input


def read_result(path: str | os.PathLike[str]) -> tuple[dict[str, Any], Scenario | None]:
    """The result document at ``path`` and its embedded scenario (None when it has none)."""
    source = os.fspath(path)
    doc = parse_document(read_input(source), source, "json")
    if not isinstance(doc, dict) or "coalitions" not in doc:
        raise ScenarioError(source, "", "not a missionopt result (no 'coalitions' key)")
    check_result(doc, source)
    scenario = None
    if doc.get("scenario") is not None:
        scenario = scenario_from_dict(doc["scenario"], f"{source}: scenario")
    return doc, scenario


def check_result(doc: Mapping[str, Any], source: str) -> None:
    """Raise :class:`ScenarioError` when a field ``plot`` or ``follow`` reads is malformed."""
    def fail(field: str, problem: str) -> ScenarioError:
        return ScenarioError(source, field, problem)

    for key in ("coalitions", "sequences"):
        if not _id_lists(doc.get(key)):
            raise fail(key, "must be a table of id arrays")
    for key, table in (("arrival_times", doc.get("arrival_times")),
                       ("planned", doc.get("planned")), ("paths", doc.get("paths")),
                       ("tracks", doc.get("tracks"))):
        if table is not None and not isinstance(table, Mapping):
            raise fail(key, "must be a table or null")
    planned_times = (doc.get("planned") or {}).get("arrival_times")
    if planned_times is not None and not isinstance(planned_times, Mapping):
        raise fail("planned.arrival_times", "must be a table or null")
    for key, times in (("arrival_times", doc.get("arrival_times")),
                       ("planned.arrival_times", planned_times)):
        for target, value in (times or {}).items():
            if value is not None and not _finite_number(value):
                raise fail(f"{key}.{target}", f"must be a number of seconds or null, got "
                           f"{json.dumps(value)[:40]}")
    for uav_id, entry in (doc.get("paths") or {}).items():
        legs = entry.get("legs") if isinstance(entry, Mapping) else None
        if not isinstance(legs, list):
            raise fail(f"paths.{uav_id}", "must be a table with an array 'legs'")
        for k, leg in enumerate(legs):
            where = f"paths.{uav_id}.legs[{k}]"
            if not isinstance(leg, Mapping) or not isinstance(leg.get("target"), str):
                raise fail(where, "must be a table with a string 'target'")
            try:
                PHPath.from_list(leg["segments"])
            except (KeyError, TypeError, ValueError) as exc:
                raise fail(f"{where}.segments", f"not PH control points ({exc})") from None
            if not _finite_number(leg.get("arrival_time")):
                raise fail(f"{where}.arrival_time", "must be a number of seconds")
    for uav_id, rows in (doc.get("tracks") or {}).items():
        if not (isinstance(rows, list) and all(
                isinstance(row, list) and len(row) == 5 and all(map(_finite_number, row))
                for row in rows)):
            raise fail(f"tracks.{uav_id}", "must be an array of [t, x, y, phi, omega] rows "
                       "of numbers")


def _finite_number(value: Any) -> bool:
    return (isinstance(value, int | float) and not isinstance(value, bool)
            and math.isfinite(value))


def _id_lists(value: Any) -> bool:
    return isinstance(value, Mapping) and all(
        isinstance(ids, list) and all(isinstance(i, str) for i in ids) for ids in value.values())


def check_matches(doc: Mapping[str, Any], scenario: Scenario, source: str) -> None:
    """Raise :class:`ScenarioError` when the result names UAVs or targets ``scenario`` lacks,
    or its paths do not start at the UAVs' positions and end at their targets' (a result drawn
    or flown against another mission's scenario)."""
    uavs = {u.id for u in scenario.uavs}
    targets = {t.id for t in scenario.targets}
    named_uavs = set(doc["sequences"]) | set(doc.get("paths") or {})
    named_uavs |= {i for ids in doc["coalitions"].values() for i in ids}
    named_targets = set(doc["coalitions"]) | {j for ids in doc["sequences"].values() for j in ids}
    named_targets |= {leg["target"] for entry in (doc.get("paths") or {}).values()
                      for leg in entry["legs"]}
    for kind, named, known in (("UAVs", named_uavs, uavs), ("targets", named_targets, targets)):
        missing = sorted(named - known)
        if missing:
            raise ScenarioError(source, "scenario", f"{kind} not in the scenario "
                                f"{scenario.name!r}: {', '.join(missing)}")
    starts = {u.id: u.position for u in scenario.uavs}
    places = {t.id: t.position for t in scenario.targets}
    for uav, entry in sorted((doc.get("paths") or {}).items()):
        here = ("UAV", uav, starts[uav])
        for k, leg in enumerate(entry["legs"]):
            field = f"paths.{uav}.legs[{k}].segments"
            there = ("target", leg["target"], places[leg["target"]])
            for end, (kind, name, point) in ((leg["segments"][0][0], here),
                                             (leg["segments"][-1][-1], there)):
                if not _same_point(end, point):
                    verb = "starts" if kind == "UAV" else "ends"
                    raise ScenarioError(source, field, f"{verb} at {tuple(end)}, but {kind} "
                                        f"{name} is at {tuple(point)} in the scenario "
                                        f"{scenario.name!r}")
            here = there


def _same_point(a: Any, b: Any) -> bool:
    """Equal up to the float noise of a planned path's end points (far below a metre)."""
    scale = max(1.0, *(abs(float(v)) for v in (*a, *b)))
    return math.dist(a, b) <= 1e-9 * scale + 1e-6
