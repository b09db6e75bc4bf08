"""Reading, validating and writing scenario files (TOML and JSON).

Every problem raises :class:`ScenarioError` with one line naming the file, the field
(zero-based, e.g. ``uavs[3].resources``) and the problem. The format is documented in
``docs/scenario-format.md``.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import stat
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import write_atomic
from .comms import CommsError, read_comms
from .geo_input import geo_to_dict, localise
from .model import (
    EVENT_KINDS,
    RULE_KINDS,
    UAV,
    Event,
    Geo,
    Obstacle,
    Params,
    Rule,
    Scenario,
    Target,
)


class ScenarioError(ValueError):
    """A scenario file or record is invalid. ``str(err)`` is one line: file: field: problem."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {problem}".replace("\n", " "))


_TOP_KEYS = {"name", "description", "params", "defaults", "region", "uavs", "targets",
             "obstacles", "meta", "comms", "events", "constraints", "geo"}
_PARAM_KEYS = {"beta", "w1", "w2", "length_unit", "smooth_weight", "serve_all", "safety_margin"}
_DEFAULT_KEYS = {"speed", "min_turn_radius", "max_range"}
_UAV_KEYS = {"id", "position", "heading", "resources"} | _DEFAULT_KEYS
_TARGET_KEYS = {"id", "position", "requirement", "value", "entry_sector", "earliest", "latest",
                "service"}
_OBSTACLE_KEYS = {"polygon", "circle", "id"}
# Per event kind, the fields it needs besides t and kind (docs/scenario-format.md, Events).
_EVENT_FIELDS = {"uav_lost": ("uav",), "target_appears": ("target",),
                 "target_removed": ("target",), "target_moves": ("target", "position"),
                 "target_value": ("target", "value"), "obstacle_appears": ("obstacle",),
                 "speed_change": ("uav", "speed"), "target_window": ("target",)}
# Per rule kind, the fields it needs and the ones it may have, besides kind.
_RULE_FIELDS = {"precedence": (("before", "after"), ("gap",)),
                "forbid": (("uav",), ("target",)),
                "require": (("uav", "target"), ()),
                "max_coalition": (("size",), ("target",)),
                "max_targets": (("count",), ("uav",))}


MAX_AMOUNT = 1_000_000_000  # largest resource amount or requirement of one record
MAX_FILE_BYTES = 256 * 2**20  # largest scenario or result file read (10^6 targets take ~85 MB)

# Magnitude limits (docs/scenario-format.md, "Magnitudes"): far beyond any real mission, yet
# small enough that no time, length or utility term can overflow a float64.
MAX_COORDINATE = 1e7  # m: region bounds, positions, obstacle vertices and centres
MAX_LENGTH = 1e7  # m: turning radius, obstacle radius, safety margin
MIN_TURN_RADIUS = 1.0  # m: tighter turns make holding loops of thousands of turns
MAX_RANGE = 1e12  # m
MAX_ANGLE = 1e6  # rad: headings and entry sectors
SPEED_RANGE = (1e-3, 1e5)  # m/s
MAX_VALUE = 1e12  # initial target value
MAX_WEIGHT = 1e6  # w1, w2
MAX_BETA = 1e3  # 1/s
MAX_TIME = 1e9  # s: time windows, service times and precedence gaps
LENGTH_UNIT_RANGE = (1e-6, 1e12)  # m


class _Reader:
    """Walks the raw document, converting fields and naming them in errors."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, problem: str) -> ScenarioError:
        return ScenarioError(self.source, field, problem)

    def table(self, value: Any, field: str, allowed: set[str]) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(field, f"must be a table, got {_kind(value)}")
        for key in value:
            if key not in allowed:
                raise self.fail(f"{field}.{key}" if field else key,
                                f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return value

    def number(self, value: Any, field: str, *, minimum: float | None = None,
               positive: bool = False, maximum: float | None = None) -> float:
        if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
            raise self.fail(field, f"must be a number, got {_kind(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer literal of hundreds of digits
            raise self.fail(field, "is too large (beyond 1e308)") from None
        if not math.isfinite(number):
            raise self.fail(field, f"must be finite, got {value}")
        if positive and number <= 0:
            raise self.fail(field, f"must be positive, got {value}")
        if minimum is not None and number < minimum:
            raise self.fail(field, f"must be >= {minimum:g}, got {value}")
        if maximum is not None and number > maximum:
            raise self.fail(field, f"must be <= {maximum:g}, got {value}")
        return number

    def magnitude(self, value: Any, field: str, limit: float) -> float:
        """A number of absolute value at most ``limit``."""
        number = self.number(value, field)
        if abs(number) > limit:
            raise self.fail(field, f"must lie in [-{limit:g}, {limit:g}], got {value}")
        return number

    def string(self, value: Any, field: str) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(field, f"must be a non-empty string, got {_kind(value)}")
        return _unicode(self, value, field)

    def text(self, value: Any, field: str) -> str:
        """A string, possibly empty."""
        if not isinstance(value, str):
            raise self.fail(field, f"must be a string, got {_kind(value)}")
        return _unicode(self, value, field)

    def boolean(self, value: Any, field: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(field, f"must be true or false, got {_kind(value)}")
        return value

    def array(self, value: Any, field: str, length: int | None = None) -> list[Any]:
        if not isinstance(value, list | tuple):
            raise self.fail(field, f"must be an array, got {_kind(value)}")
        if length is not None and len(value) != length:
            raise self.fail(field, f"must have {length} entries, got {len(value)}")
        return list(value)

    def point(self, value: Any, field: str) -> tuple[float, float]:
        x, y = self.array(value, field, 2)
        return (self.magnitude(x, f"{field}[0]", MAX_COORDINATE),
                self.magnitude(y, f"{field}[1]", MAX_COORDINATE))

    def counts(self, value: Any, field: str) -> tuple[int, ...]:
        # Amounts are stored as int64 downstream; the cap keeps sums of them exact.
        items = self.array(value, field)
        if not items:
            raise self.fail(field, "must list at least one resource type")
        out = []
        for k, item in enumerate(items):
            amount = self.number(item, f"{field}[{k}]", maximum=MAX_AMOUNT)
            if amount != int(amount):
                raise self.fail(f"{field}[{k}]", f"must be a whole number, got {item}")
            if amount < 0:
                raise self.fail(f"{field}[{k}]", f"must be >= 0, got {item}")
            out.append(int(amount))
        return tuple(out)


def _unicode(read: _Reader, value: str, field: str) -> str:
    """``value`` if it can be written as UTF-8 (JSON's ``\\ud800`` escapes give lone
    surrogates, which no output file can hold)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise read.fail(field, f"is not valid Unicode (lone surrogate at character {exc.start})"
                        ) from None
    return value


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value[:30]!r}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        return "an array"
    return f"{type(value).__name__} {value!r}"[:60]


def scenario_from_dict(data: Any, source: str = "<scenario>") -> Scenario:
    """Build and validate a :class:`Scenario` from a parsed document."""
    read = _Reader(source)
    doc = read.table(data, "", _TOP_KEYS)
    doc, geo = localise(read, doc)  # latitudes and longitudes as metres (geo_input.py)

    name = read.string(doc.get("name", Path(source).stem or "scenario"), "name")
    description = read.text(doc.get("description", ""), "description")

    params = _read_params(read, doc.get("params", {}))
    defaults = read.table(doc.get("defaults", {}), "defaults", _DEFAULT_KEYS)
    default_values = {key: _performance(read, key, defaults.get(key, fallback),
                                        f"defaults.{key}")
                      for key, fallback in (("speed", 50.0), ("min_turn_radius", 50.0),
                                            ("max_range", 1e9))}

    if "region" not in doc:
        raise read.fail("region", "missing (give region.bounds = [xmin, ymin, xmax, ymax])")
    region_table = read.table(doc["region"], "region", {"bounds"})
    if "bounds" not in region_table:
        raise read.fail("region.bounds", "missing")
    bounds = read.array(region_table["bounds"], "region.bounds", 4)
    region = tuple(read.magnitude(b, f"region.bounds[{k}]", MAX_COORDINATE)
                   for k, b in enumerate(bounds))
    if not (region[0] < region[2] and region[1] < region[3]):
        raise read.fail("region.bounds", "must satisfy xmin < xmax and ymin < ymax")

    uavs = tuple(_read_uav(read, raw, i, default_values)
                 for i, raw in enumerate(_records(read, doc, "uavs")))
    targets = _read_targets(read, _records(read, doc, "targets"))
    obstacles = tuple(_read_obstacle(read, raw, f"obstacles[{k}]")
                      for k, raw in enumerate(_records(read, doc, "obstacles", required=False)))
    meta_doc = doc.get("meta", {})
    meta_keys = set(meta_doc) if isinstance(meta_doc, Mapping) else set()
    meta_raw = read.table(meta_doc, "meta", meta_keys)
    meta = tuple(sorted((str(k), read.string(v, f"meta.{k}")) for k, v in meta_raw.items()))

    _check_ids(read, "uavs", [u.id for u in uavs])
    _check_ids(read, "targets", [t.id for t in targets])
    n_types = len(uavs[0].resources)
    for i, uav in enumerate(uavs):
        if len(uav.resources) != n_types:
            raise read.fail(f"uavs[{i}].resources", f"has {len(uav.resources)} resource types, "
                            f"uavs[0] has {n_types}")
    for j, target in enumerate(targets):
        if len(target.requirement) != n_types:
            raise read.fail(f"targets[{j}].requirement", f"has {len(target.requirement)} "
                            f"resource types, the UAVs carry {n_types}")

    comms = None
    if "comms" in doc:
        try:
            comms = read_comms(doc["comms"], [u.id for u in uavs])
        except CommsError as exc:
            raise read.fail(f"comms.{exc.field}" if exc.field else "comms", exc.problem) from None

    events = tuple(_read_event(read, raw, k)
                   for k, raw in enumerate(_records(read, doc, "events", required=False)))
    rules = tuple(_read_rule(read, raw, k)
                  for k, raw in enumerate(_records(read, doc, "constraints", required=False)))
    scenario = Scenario(name=name, params=params, region=region,  # type: ignore[arg-type]
                        uavs=uavs, targets=targets, obstacles=obstacles,
                        description=description, meta=meta, comms=comms, constraints=rules,
                        geo=geo)
    _check_rules(read, scenario)
    _check_placement(read, scenario)
    if events:
        order = sorted(range(len(events)), key=lambda k: (events[k].t,
                                                          events[k].kind != "target_appears", k))
        _check_events(read, scenario, [(k, events[k]) for k in order])
        from dataclasses import replace

        scenario = replace(scenario, events=tuple(events[k] for k in order))
    return scenario


def _records(read: _Reader, doc: Mapping[str, Any], key: str,
             required: bool = True) -> list[Any]:
    if key not in doc:
        if required:
            raise read.fail(key, f"missing: a scenario needs at least one entry in [[{key}]]")
        return []
    items = read.array(doc[key], key)
    if required and not items:
        raise read.fail(key, f"is empty: a scenario needs at least one entry in [[{key}]]")
    return items


def _read_params(read: _Reader, raw: Any) -> Params:
    table = read.table(raw, "params", _PARAM_KEYS)
    base = Params()
    return Params(
        beta=read.number(table.get("beta", base.beta), "params.beta", minimum=0.0,
                         maximum=MAX_BETA),
        w1=read.number(table.get("w1", base.w1), "params.w1", minimum=0.0, maximum=MAX_WEIGHT),
        w2=read.number(table.get("w2", base.w2), "params.w2", minimum=0.0, maximum=MAX_WEIGHT),
        length_unit=read.number(table.get("length_unit", base.length_unit),
                                "params.length_unit", minimum=LENGTH_UNIT_RANGE[0],
                                maximum=LENGTH_UNIT_RANGE[1]),
        smooth_weight=read.number(table.get("smooth_weight", base.smooth_weight),
                                  "params.smooth_weight", minimum=0.0, maximum=1.0),
        serve_all=read.boolean(table.get("serve_all", base.serve_all), "params.serve_all"),
        safety_margin=read.number(table.get("safety_margin", base.safety_margin),
                                  "params.safety_margin", minimum=0.0, maximum=MAX_LENGTH),
    )


def _performance(read: _Reader, key: str, value: Any, field: str) -> float:
    """A UAV's speed, turning radius or range, within its documented limits."""
    if key == "speed":
        return read.number(value, field, positive=True, minimum=SPEED_RANGE[0],
                           maximum=SPEED_RANGE[1])
    if key == "min_turn_radius":
        return read.number(value, field, positive=True, minimum=MIN_TURN_RADIUS,
                           maximum=MAX_LENGTH)
    return read.number(value, field, positive=True, maximum=MAX_RANGE)


def _read_uav(read: _Reader, raw: Any, i: int, defaults: Mapping[str, float]) -> UAV:
    field = f"uavs[{i}]"
    table = read.table(raw, field, _UAV_KEYS)
    for key in ("id", "position", "heading", "resources"):
        if key not in table:
            raise read.fail(f"{field}.{key}", "missing")
    return UAV(
        id=read.string(table["id"], f"{field}.id"),
        position=read.point(table["position"], f"{field}.position"),
        heading=read.magnitude(table["heading"], f"{field}.heading", MAX_ANGLE),
        resources=read.counts(table["resources"], f"{field}.resources"),
        **{key: _performance(read, key, table.get(key, defaults[key]), f"{field}.{key}")
           for key in ("speed", "min_turn_radius", "max_range")},
    )


def _read_target(read: _Reader, raw: Any, field: str) -> Target:
    table = read.table(raw, field, _TARGET_KEYS)
    for key in ("id", "position", "requirement", "value"):
        if key not in table:
            raise read.fail(f"{field}.{key}", "missing")
    sector = None
    if "entry_sector" in table:
        lo, hi = read.array(table["entry_sector"], f"{field}.entry_sector", 2)
        sector = (read.magnitude(lo, f"{field}.entry_sector[0]", MAX_ANGLE),
                  read.magnitude(hi, f"{field}.entry_sector[1]", MAX_ANGLE))
        if not sector[0] <= sector[1] <= sector[0] + 2 * math.pi:
            raise read.fail(f"{field}.entry_sector", "must satisfy lo <= hi <= lo + 2*pi")
    times = {key: _time(read, table[key], f"{field}.{key}")
             for key in ("earliest", "latest", "service") if key in table}
    if times.get("earliest", 0.0) > times.get("latest", math.inf):
        raise read.fail(f"{field}.earliest", f"{times['earliest']:g} s is after latest = "
                        f"{times['latest']:g} s")
    return Target(
        id=read.string(table["id"], f"{field}.id"),
        position=read.point(table["position"], f"{field}.position"),
        requirement=read.counts(table["requirement"], f"{field}.requirement"),
        value=read.number(table["value"], f"{field}.value", minimum=0.0, maximum=MAX_VALUE),
        entry_sector=sector,
        **times,
    )


def _time(read: _Reader, value: Any, field: str) -> float:
    """A time window bound, service time or gap: seconds in [0, MAX_TIME]."""
    return read.number(value, field, minimum=0.0, maximum=MAX_TIME)


def _record_kind(read: _Reader, raw: Any, field: str, kinds: tuple[str, ...]) -> str:
    """The ``kind`` of a table that must have one of ``kinds`` (events, constraints)."""
    if not isinstance(raw, Mapping):
        raise read.fail(field, f"must be a table, got {_kind(raw)}")
    if "kind" not in raw:
        raise read.fail(f"{field}.kind", f"missing (one of {', '.join(kinds)})")
    kind = read.string(raw["kind"], f"{field}.kind")
    if kind not in kinds:
        raise read.fail(f"{field}.kind", f"unknown kind {kind!r} (one of {', '.join(kinds)})")
    return kind


def _read_rule(read: _Reader, raw: Any, k: int) -> Rule:
    field = f"constraints[{k}]"
    kind = _record_kind(read, raw, field, RULE_KINDS)
    needed, optional = _RULE_FIELDS[kind]
    table = read.table(raw, field, {"kind", *needed, *optional})
    for key in needed:
        if key not in table:
            raise read.fail(f"{field}.{key}", f"missing (a {kind} constraint needs "
                            f"{', '.join(needed)})")
    values: dict[str, Any] = {"kind": kind}
    for key in ("before", "after", "uav", "target"):
        if key in table:
            values[key] = read.string(table[key], f"{field}.{key}")
    if "gap" in table:
        values["gap"] = _time(read, table["gap"], f"{field}.gap")
    for key in ("size", "count"):
        if key in table:
            number = read.number(table[key], f"{field}.{key}", maximum=MAX_AMOUNT)
            if number != int(number):
                raise read.fail(f"{field}.{key}", f"must be a whole number, got {table[key]}")
            if number < 1:
                raise read.fail(f"{field}.{key}", f"must be >= 1, got {table[key]}")
            values[key] = int(number)
    return Rule(**values)


def _check_rules(read: _Reader, scenario: Scenario) -> None:
    """Every rule names known ids; precedences form no cycle; no ``require`` is contradicted
    by a ``forbid``, ``max_coalition`` or ``max_targets`` rule."""
    uav_ids = {u.id for u in scenario.uavs}
    target_ids = {t.id for t in scenario.targets}
    rules = scenario.constraints
    for k, rule in enumerate(rules):
        for key, known, what in (("uav", uav_ids, "UAV"), ("target", target_ids, "target"),
                                 ("before", target_ids, "target"),
                                 ("after", target_ids, "target")):
            ident = getattr(rule, key)
            if ident is not None and ident not in known:
                raise read.fail(f"constraints[{k}].{key}", f"unknown {what} {ident!r}")
        if rule.kind == "precedence" and rule.before == rule.after:
            raise read.fail(f"constraints[{k}].after", f"target {rule.after!r} cannot follow "
                            "itself")
    cycle = _precedence_cycle(rules)
    if cycle is not None:
        k, path = cycle
        raise read.fail(f"constraints[{k}]", "precedences form a cycle: " + " -> ".join(path))
    required_of_uav: dict[str, list[int]] = {}
    required_at: dict[str, list[int]] = {}
    for k, rule in enumerate(rules):
        if rule.kind == "require":
            required_of_uav.setdefault(rule.uav or "", []).append(k)
            required_at.setdefault(rule.target or "", []).append(k)
    for k, rule in enumerate(rules):
        if rule.kind == "forbid":
            for r in required_of_uav.get(rule.uav or "", []):
                if rule.target is None or rules[r].target == rule.target:
                    raise read.fail(f"constraints[{r}]", f"requires {rule.uav} at "
                                    f"{rules[r].target}, which constraints[{k}] forbids")
        elif rule.kind == "max_coalition":
            for target, ks in required_at.items():
                members = {rules[r].uav for r in ks}
                if (rule.target is None or rule.target == target) and len(members) > (
                        rule.size or 0):
                    raise read.fail(f"constraints[{ks[-1]}]", f"requires {len(members)} "
                                    f"members at {target}, constraints[{k}] allows "
                                    f"{rule.size}")
        elif rule.kind == "max_targets":
            for uav, ks in required_of_uav.items():
                served = {rules[r].target for r in ks}
                if (rule.uav is None or rule.uav == uav) and len(served) > (rule.count or 0):
                    raise read.fail(f"constraints[{ks[-1]}]", f"requires {uav} at "
                                    f"{len(served)} targets, constraints[{k}] allows "
                                    f"{rule.count}")


def _precedence_cycle(rules: tuple[Rule, ...]) -> tuple[int, list[str]] | None:
    """A cycle of precedences (the index of its last rule, the targets around it), or None."""
    edges: dict[str, list[tuple[str, int]]] = {}
    for k, rule in enumerate(rules):
        if rule.kind == "precedence":
            edges.setdefault(rule.before or "", []).append((rule.after or "", k))
    state: dict[str, int] = {}  # 1 on the current path, 2 finished
    for root in sorted(edges):
        if state.get(root):
            continue
        path, stack = [root], [iter(edges.get(root, []))]
        state[root] = 1
        while stack:
            step = next(stack[-1], None)
            if step is None:
                state[path.pop()] = 2
                stack.pop()
                continue
            nxt, k = step
            if state.get(nxt) == 1:
                return k, [*path[path.index(nxt):], nxt]
            if not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(edges.get(nxt, [])))
    return None


def _read_targets(read: _Reader, records: list[Any]) -> tuple[Target, ...]:
    """All targets: checked in bulk when every record is plainly well formed (the common case,
    and the one that matters for very large files), else record by record, which also names
    the first bad field."""
    fast = _plain_targets(records)
    if fast is not None:
        return fast
    return tuple(_read_target(read, raw, f"targets[{j}]") for j, raw in enumerate(records))


_PLAIN_TARGET_KEYS = {"id", "position", "requirement", "value"}


def _plain_targets(records: list[Any]) -> tuple[Target, ...] | None:
    """The targets if every record has exactly the required keys with plain, valid values
    (the same rules as :func:`_read_target`), else None."""
    if not all(type(r) is dict and r.keys() == _PLAIN_TARGET_KEYS for r in records):
        return None
    ids = [r["id"] for r in records]
    positions = [r["position"] for r in records]
    needs = [r["requirement"] for r in records]
    values = [r["value"] for r in records]
    numeric = (int, float)  # bool is excluded: type(True) is bool
    if not (all(type(i) is str and i.strip() for i in ids)
            and all(type(p) is list and len(p) == 2 for p in positions)
            and all(type(x) in numeric for p in positions for x in p)
            and all(type(v) in numeric for v in values)
            and all(type(q) is list and len(q) == len(needs[0]) for q in needs)
            and needs[0]
            and all(type(a) is int for q in needs for a in q)):
        return None
    try:
        "".join(ids).encode("utf-8")  # lone surrogates: the per-record reader names the id
        xy = np.array(positions, dtype=float)
        value = np.array(values, dtype=float)
        amounts = np.array(needs, dtype=np.int64)
    except (OverflowError, UnicodeEncodeError):
        return None
    if not ((np.abs(xy) <= MAX_COORDINATE).all() and (value >= 0).all()
            and (value <= MAX_VALUE).all() and (amounts >= 0).all()
            and (amounts <= MAX_AMOUNT).all()):
        return None
    return tuple(Target(id=i, position=(x, y), requirement=tuple(q), value=v)
                 for i, (x, y), q, v in zip(ids, xy.tolist(), needs, value.tolist(),
                                            strict=True))


def _read_obstacle(read: _Reader, raw: Any, field: str) -> Obstacle:
    import shapely

    table = read.table(raw, field, _OBSTACLE_KEYS)
    ident = read.string(table["id"], f"{field}.id") if "id" in table else None
    if ("polygon" in table) == ("circle" in table):
        raise read.fail(field, "must give exactly one of polygon or circle")
    if "circle" in table:
        circle = read.table(table["circle"], f"{field}.circle", {"center", "radius"})
        for key in ("center", "radius"):
            if key not in circle:
                raise read.fail(f"{field}.circle.{key}", "missing")
        return Obstacle(center=read.point(circle["center"], f"{field}.circle.center"),
                        radius=read.number(circle["radius"], f"{field}.circle.radius",
                                           positive=True, maximum=MAX_LENGTH), id=ident)
    vertices = read.array(table["polygon"], f"{field}.polygon")
    if len(vertices) < 3:
        raise read.fail(f"{field}.polygon", f"needs at least 3 vertices, got {len(vertices)}")
    points = tuple(read.point(v, f"{field}.polygon[{n}]") for n, v in enumerate(vertices))
    polygon = shapely.Polygon(points)
    if polygon.area <= 0 or not polygon.is_valid:
        raise read.fail(f"{field}.polygon", "must be a simple polygon with positive area "
                        "(no self-intersection)")
    return Obstacle(vertices=points, id=ident)


def _read_event(read: _Reader, raw: Any, k: int) -> Event:
    field = f"events[{k}]"
    kind = _record_kind(read, raw, field, EVENT_KINDS)
    needed = _EVENT_FIELDS[kind]
    table = read.table(raw, field, {"t", "kind", *needed,
                                    *(("earliest", "latest") if kind == "target_window" else ())})
    for key in ("t", *needed):
        if key not in table:
            raise read.fail(f"{field}.{key}", f"missing (a {kind} event needs t, "
                            f"{', '.join(needed)})")
    values: dict[str, Any] = {"t": read.number(table["t"], f"{field}.t", minimum=0.0),
                              "kind": kind}
    if "uav" in needed:
        values["uav"] = read.string(table["uav"], f"{field}.uav")
    if kind == "target_appears":
        target = _read_target(read, table["target"], f"{field}.target")
        values["new_target"] = target
        values["target"] = target.id
    elif "target" in needed:
        values["target"] = read.string(table["target"], f"{field}.target")
    if "position" in needed:
        values["position"] = read.point(table["position"], f"{field}.position")
    if "value" in needed:
        # The bounds of [[targets]] and [[uavs]]: an event cannot make what a file could not.
        values["value"] = read.number(table["value"], f"{field}.value", minimum=0.0,
                                      maximum=MAX_VALUE)
    if "speed" in needed:
        values["speed"] = _performance(read, "speed", table["speed"], f"{field}.speed")
    if kind == "target_window":
        table = read.table(raw, field, {"t", "kind", "target", "earliest", "latest"})
        if "earliest" not in table and "latest" not in table:
            raise read.fail(field, "a target_window event needs earliest and/or latest")
        for key in ("earliest", "latest"):
            if key in table:
                values[key] = _time(read, table[key], f"{field}.{key}")
        if values.get("earliest", 0.0) > values.get("latest", math.inf):
            raise read.fail(f"{field}.earliest", f"{values['earliest']:g} s is after latest = "
                            f"{values['latest']:g} s")
    if "obstacle" in needed:
        values["obstacle"] = _read_obstacle(read, table["obstacle"], f"{field}.obstacle")
    return Event(**values)


def _check_events(read: _Reader, scenario: Scenario, events: list[tuple[int, Event]]) -> None:
    """Replay the events in the order they apply (``(file index, event)`` pairs) and refuse
    one that names a UAV or target not flying / not present at its time, reuses a target id,
    leaves a present target outside the region or inside an obstacle, or (events at one
    time applying together) leaves a present target where no UAV can reach it."""
    import shapely

    xmin, ymin, xmax, ymax = scenario.region
    n_types = len(scenario.uavs[0].resources)
    flying = {u.id for u in scenario.uavs}
    present = {t.id: t for t in scenario.targets}
    windows = {t.id: (t.earliest, t.latest) for t in scenario.targets}
    ever = set(present)
    obstacles = [o.shape() for o in scenario.obstacles]
    in_force = list(scenario.obstacles)
    placed: dict[str, str] = {}  # target id -> field of the event at this time that placed it
    grown: list[int] = []  # file indices of the obstacle_appears events at this time
    reach: dict[int, _Reach] = {}  # by the number of obstacles in force

    def check_point(field: str, point: tuple[float, float]) -> None:
        x, y = point
        if not (xmin <= x <= xmax and ymin <= y <= ymax):
            raise read.fail(field, f"{point} lies outside the region {scenario.region}")
        for n, shape in enumerate(obstacles):
            if shapely.contains_xy(shape, x, y):
                raise read.fail(field, f"{point} lies inside "
                                + (f"obstacles[{n}]" if n < len(scenario.obstacles)
                                   else "an obstacle that appeared earlier"))

    for n, (k, event) in enumerate(events):
        field = f"events[{k}]"
        if event.uav is not None and event.uav not in flying:
            known = {u.id for u in scenario.uavs}
            raise read.fail(f"{field}.uav", f"unknown UAV {event.uav!r}" if event.uav not in known
                            else f"UAV {event.uav!r} is lost before t = {event.t:g}")
        if event.kind == "target_appears":
            target = event.new_target
            assert target is not None
            where = f"{field}.target"
            if target.id in ever:
                raise read.fail(f"{where}.id", f"duplicate target id {target.id!r}")
            if len(target.requirement) != n_types:
                raise read.fail(f"{where}.requirement", f"has {len(target.requirement)} "
                                f"resource types, the UAVs carry {n_types}")
            check_point(f"{where}.position", target.position)
            present[target.id] = target
            placed[target.id] = f"{where}.position"
            windows[target.id] = (target.earliest, target.latest)
            ever.add(target.id)
        elif event.target is not None and event.target not in present:
            raise read.fail(f"{field}.target", f"unknown target {event.target!r}"
                            if event.target not in ever
                            else f"target {event.target!r} is removed before t = {event.t:g}")
        if event.kind == "uav_lost":
            flying.discard(event.uav or "")
        elif event.kind == "target_removed":
            del present[event.target or ""]
            placed.pop(event.target or "", None)
        elif event.kind == "target_moves":
            assert event.position is not None
            check_point(f"{field}.position", event.position)
            present[event.target or ""] = _moved(present[event.target or ""], event.position)
            placed[event.target or ""] = f"{field}.position"
        elif event.kind == "target_window":
            window = windows[event.target or ""]
            window = (window[0] if event.earliest is None else event.earliest,
                      window[1] if event.latest is None else event.latest)
            if window[0] > window[1]:
                raise read.fail(field, f"leaves {event.target}'s window empty: earliest "
                                f"{window[0]:g} s after latest {window[1]:g} s")
            windows[event.target or ""] = window
        elif event.kind == "obstacle_appears":
            assert event.obstacle is not None
            shape = event.obstacle.shape()
            for target_id, target in present.items():
                if shapely.contains_xy(shape, *target.position):
                    raise read.fail(f"{field}.obstacle", f"covers target {target_id!r} at "
                                    f"{target.position}")
            obstacles.append(shape)
            in_force.append(event.obstacle)
            grown.append(k)
        if n + 1 == len(events) or events[n + 1][1].t != event.t:
            _check_reach(read, scenario, event.t, present, placed, in_force, grown, reach)
            placed, grown = {}, []


def _moved(target: Target, position: tuple[float, float]) -> Target:
    from dataclasses import replace

    return replace(target, position=position)


def _check_reach(read: _Reader, scenario: Scenario, t: float, present: Mapping[str, Target],
                 placed: Mapping[str, str], obstacles: list[Obstacle], grown: list[int],
                 reach: dict[int, _Reach]) -> None:
    """After the events at time t: the targets they placed (or, if obstacles appeared, every
    present target) are reachable around the obstacles then in force, as the static check
    judges it, from the UAVs' starts (where a UAV is at t depends on the plan). The error
    names the event that placed the target, else the obstacle that closed it off."""
    from dataclasses import replace

    checked = list(present.values()) if grown else [present[i] for i in placed]
    if not checked:
        return

    def first(shapes: list[Obstacle], targets: list[Target]) -> tuple[int, str] | None:
        if len(shapes) not in reach:  # obstacles only ever add up: their count is the key
            reach[len(shapes)] = _Reach(replace(scenario, obstacles=tuple(shapes), events=()))
        xy = np.array([t.position for t in targets], dtype=float)
        return next(iter(reach[len(shapes)].unreachable(xy)), None) if shapes else None

    bad = first(obstacles, checked)
    if bad is None:
        return
    target = checked[bad[0]]
    when = f"(obstacles in force at t = {t:g} s)"
    if target.id in placed:
        raise read.fail(placed[target.id], f"{target.position} {bad[1]} {when}")
    before = len(obstacles) - len(grown)
    for m, k in enumerate(grown):
        closed = first(obstacles[:before + m + 1], [target])
        if closed is not None:
            raise read.fail(f"events[{k}].obstacle", f"with it, target {target.id!r} at "
                            f"{target.position} {closed[1]} {when}")


def _check_ids(read: _Reader, key: str, ids: list[str]) -> None:
    seen: dict[str, int] = {}
    for n, ident in enumerate(ids):
        if ident in seen:
            raise read.fail(f"{key}[{n}].id", f"duplicate id {ident!r} (also {key}[{seen[ident]}])")
        seen[ident] = n


def _check_placement(read: _Reader, scenario: Scenario) -> None:
    """Every UAV and target lies in the region, outside obstacles, and every target is
    reachable from some UAV through free space."""
    import shapely

    xmin, ymin, xmax, ymax = scenario.region
    groups = (("uavs", np.array([u.position for u in scenario.uavs])),
              ("targets", np.array([t.position for t in scenario.targets])))
    for key, xy in groups:
        outside = (xy[:, 0] < xmin) | (xy[:, 0] > xmax) | (xy[:, 1] < ymin) | (xy[:, 1] > ymax)
        if outside.any():
            n = int(np.argmax(outside))
            raise read.fail(f"{key}[{n}].position", f"{tuple(xy[n].tolist())} lies outside "
                            f"the region {scenario.region}")
    if not scenario.obstacles:
        return
    shapes = [o.shape() for o in scenario.obstacles]
    for key, xy in groups:
        for k, shape in enumerate(shapes):
            inside = shapely.contains_xy(shape, xy[:, 0], xy[:, 1])
            if inside.any():
                n = int(np.argmax(inside))
                raise read.fail(f"{key}[{n}].position", f"{tuple(xy[n].tolist())} lies inside "
                                f"obstacles[{k}]")
    for n, problem in unreachable_targets(scenario)[:1]:
        raise read.fail(f"targets[{n}].position",
                        f"{tuple(groups[1][1][n].tolist())} {problem}")


def unreachable_targets(scenario: Scenario) -> list[tuple[int, str]]:
    """``(index, problem)`` of every target of ``scenario`` that no UAV (from where it is in
    ``scenario``) can reach: walled off by the obstacles, or reachable only through gaps
    narrower than the safety margin allows. The enclosed ones come first. Shared by the
    placement check, the check of the events along the timeline and the replanning engine."""
    if not scenario.obstacles or not scenario.targets:
        return []
    return _Reach(scenario).unreachable(
        np.array([t.position for t in scenario.targets], dtype=float))


class _Reach:
    """The parts of the region the UAVs of a scenario reach around its obstacles, as they
    are and grown by the safety margin (``None``: all of it), built once to be asked about
    any points."""

    def __init__(self, scenario: Scenario) -> None:
        import shapely

        self.margin = margin = scenario.params.safety_margin
        uav_xy = np.array([u.position for u in scenario.uavs], dtype=float).reshape(-1, 2)
        self.plain = _reached(scenario.region, [o.shape() for o in scenario.obstacles], uav_xy)
        self.grown: Any = None
        self.wide: list[Any] | None = None
        if margin > 0 and scenario.obstacles:
            ordered = ([o for o in scenario.obstacles if not o.is_circle]
                       + [o for o in scenario.obstacles if o.is_circle])  # the World's order
            self.grown = shapely.union_all([o.planning_shape(margin) for o in ordered])
            free_uavs = uav_xy[~shapely.intersects_xy(self.grown, uav_xy[:, 0], uav_xy[:, 1])]
            if len(free_uavs):
                self.wide = _reached(scenario.region, [self.grown], free_uavs)

    def with_margin(self, xy: np.ndarray) -> np.ndarray:
        """Per point: reachable around the grown obstacles (points within the margin count
        as reachable: they are the solve's clearance check's)."""
        import shapely

        if self.wide is None:
            return np.ones(len(xy), dtype=bool)
        return shapely.intersects_xy(self.grown, xy[:, 0], xy[:, 1]) | _within(self.wide, xy)

    def unreachable(self, xy: np.ndarray) -> list[tuple[int, str]]:
        reachable = np.ones(len(xy), dtype=bool) if self.plain is None else _within(self.plain,
                                                                                    xy)
        out = [(int(n), "is enclosed by obstacles: no UAV can reach it")
               for n in np.flatnonzero(~reachable)]
        if self.margin > 0:
            wide = self.with_margin(xy)
            out += [(int(n), "can be reached only through gaps narrower than the safety margin "
                     f"({self.margin:g} m, params.safety_margin) allows: no UAV can fly to it")
                    for n in np.flatnonzero(reachable & ~wide)]
        return out


def _reached(region: tuple[float, float, float, float], shapes: list[Any],
             uav_xy: np.ndarray) -> list[Any] | None:
    """The parts of the region minus ``shapes`` that hold some UAV; None when that free space
    is in one piece (every point of it is reached)."""
    import shapely

    free = shapely.box(*region).difference(shapely.union_all(shapes))
    components = list(getattr(free, "geoms", [free]))
    if len(components) <= 1:
        return None
    return [c for c in components if shapely.intersects_xy(c, uav_xy[:, 0], uav_xy[:, 1]).any()]


def _within(parts: list[Any], xy: np.ndarray) -> np.ndarray:
    import shapely

    inside = np.zeros(len(xy), dtype=bool)
    for part in parts:
        inside |= shapely.intersects_xy(part, xy[:, 0], xy[:, 1])
    return inside


def reachable_with_margin(scenario: Scenario) -> np.ndarray:
    """Per target: some UAV reaches it around the obstacles grown by the safety margin, as the
    path planners see them (``Obstacle.planning_shape``). Shared by ``validate`` and ``solve``.
    UAVs and targets within the margin itself are left to the solve's clearance check (they
    are valid for straight-line methods) and count as reachable here."""
    return _Reach(scenario).with_margin(
        np.array([t.position for t in scenario.targets], dtype=float).reshape(-1, 2))


def read_input(path: str | os.PathLike[str]) -> bytes:
    """The bytes of an input file; refuses, in one line, what is not a regular file (a
    directory, FIFO or device, which could block or never end) and files beyond
    :data:`MAX_FILE_BYTES`."""
    source = os.fspath(path)
    try:
        info = os.stat(source)
        if stat.S_ISDIR(info.st_mode):
            raise ScenarioError(source, "", "cannot read file (is a directory)")
        if not stat.S_ISREG(info.st_mode):
            raise ScenarioError(source, "", "cannot read file (not a regular file: "
                                f"{_file_kind(info.st_mode)})")
        if info.st_size > MAX_FILE_BYTES:
            raise ScenarioError(source, "", f"file too large ({info.st_size:,} bytes; the "
                                f"limit is {MAX_FILE_BYTES:,})")
        with open(source, "rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)  # the file may have grown since stat
    except OSError as exc:
        raise ScenarioError(source, "", f"cannot read file ({exc.strerror or exc})") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(source, "", f"file too large (more than {MAX_FILE_BYTES:,} bytes)")
    return data


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((name for test, name in kinds if test(mode)), "a special file")


def parse_document(raw: bytes, source: str, fmt: str) -> Any:
    """Parse TOML or JSON bytes (``fmt`` is ``"toml"`` or ``"json"``); a leading UTF-8
    byte-order mark is skipped; duplicate JSON keys are refused as TOML refuses them."""
    if not raw.strip():
        raise ScenarioError(source, "", "the file is empty")
    name = fmt.upper()
    try:
        text = raw.decode("utf-8-sig")
        if fmt == "toml":
            return tomllib.loads(text)
        # NaN and Infinity parse to floats, so the field check later names the field.
        return json.loads(text, object_pairs_hook=_unique_keys)
    except UnicodeDecodeError:
        raise ScenarioError(source, "", "is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", f"invalid TOML: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ScenarioError(source, "", f"invalid JSON: {exc}") from None
    except RecursionError:
        raise ScenarioError(source, "", f"invalid {name}: nested too deeply") from None
    except ValueError as exc:  # an integer beyond Python's digit limit, a duplicate JSON key
        raise ScenarioError(source, "", f"invalid {name}: {exc}") from None


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    table = dict(pairs)
    if len(table) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise ValueError(f"duplicate key {key!r} in one object")
            seen.add(key)
    return table


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read a ``.toml`` or ``.json`` scenario file, validating every field."""
    source = os.fspath(path)
    suffix = Path(source).suffix.lower()
    raw_bytes = read_input(source)
    if suffix not in (".toml", ".json"):
        raise ScenarioError(source, "", f"unknown file type {suffix!r} (use .toml or .json)")
    data = parse_document(raw_bytes, source, suffix[1:])
    del raw_bytes  # large files: the parsed document is all that is needed from here on
    try:
        return scenario_from_dict(data, source)
    except RecursionError:  # a document nested too deeply to walk (API-built)
        raise ScenarioError(source, "", "nested too deeply") from None


def _listed(value: Any) -> Any:
    """A sequence as a list (for writing); anything else as it is, for the reader to name."""
    return list(value) if isinstance(value, list | tuple | np.ndarray) else value


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as a plain document; every UAV carries its own speed, radius and range."""
    p = scenario.params
    doc: dict[str, Any] = {"name": scenario.name}
    if scenario.description:
        doc["description"] = scenario.description
    doc["params"] = {"beta": p.beta, "w1": p.w1, "w2": p.w2, "length_unit": p.length_unit,
                     "smooth_weight": p.smooth_weight, "serve_all": p.serve_all,
                     "safety_margin": p.safety_margin}
    doc["region"] = {"bounds": _listed(scenario.region)}
    if scenario.geo is not None:
        doc["geo"] = geo_to_dict(scenario.geo)
    doc["uavs"] = [{"id": u.id, "position": _listed(u.position), "heading": u.heading,
                    "resources": _listed(u.resources), "speed": u.speed,
                    "min_turn_radius": u.min_turn_radius, "max_range": u.max_range}
                   for u in scenario.uavs]
    doc["targets"] = [_target_dict(t) for t in scenario.targets]
    obstacles = [_obstacle_dict(o) for o in scenario.obstacles]
    if obstacles:
        doc["obstacles"] = obstacles
    if scenario.meta:
        doc["meta"] = dict(scenario.meta)
    if scenario.comms is not None:
        doc["comms"] = scenario.comms.to_dict()
    if scenario.events:
        doc["events"] = [event_to_dict(e) for e in scenario.events]
    if scenario.constraints:
        doc["constraints"] = [rule_to_dict(r) for r in scenario.constraints]
    return doc


def rule_to_dict(rule: Rule) -> dict[str, Any]:
    """One rule in the file format of ``[[constraints]]``."""
    needed, optional = _RULE_FIELDS[rule.kind]
    doc: dict[str, Any] = {"kind": rule.kind}
    for key in (*needed, *optional):
        value = getattr(rule, key)
        if value is not None and not (key == "gap" and value == 0.0):
            doc[key] = value
    return doc


def _target_dict(t: Target) -> dict[str, Any]:
    entry: dict[str, Any] = {"id": t.id, "position": _listed(t.position),
                             "requirement": _listed(t.requirement), "value": t.value}
    if t.entry_sector is not None:
        entry["entry_sector"] = _listed(t.entry_sector)
    if t.earliest > 0.0:
        entry["earliest"] = t.earliest
    if t.latest < math.inf:
        entry["latest"] = t.latest
    if t.service > 0.0:
        entry["service"] = t.service
    return entry


def _obstacle_dict(o: Obstacle) -> dict[str, Any]:
    entry: dict[str, Any] = {"id": o.id} if o.id is not None else {}
    if o.is_circle:
        entry["circle"] = {"center": _listed(o.center), "radius": o.radius}
    else:
        entry["polygon"] = [_listed(v) for v in o.vertices or ()]
    return entry


def event_to_dict(event: Event) -> dict[str, Any]:
    """One event in the file format of ``[[events]]``."""
    doc: dict[str, Any] = {"t": event.t, "kind": event.kind}
    if event.uav is not None:
        doc["uav"] = event.uav
    if event.new_target is not None:
        doc["target"] = _target_dict(event.new_target)
    elif event.target is not None:
        doc["target"] = event.target
    if event.position is not None:
        doc["position"] = _listed(event.position)
    if event.value is not None:
        doc["value"] = event.value
    if event.obstacle is not None:
        doc["obstacle"] = _obstacle_dict(event.obstacle)
    if event.speed is not None:
        doc["speed"] = event.speed
    if event.earliest is not None:
        doc["earliest"] = event.earliest
    if event.latest is not None:
        doc["latest"] = event.latest
    return doc


def event_index(path: str | os.PathLike[str], event: Event) -> int | None:
    """The zero-based index of ``event`` in the ``[[events]]`` of the scenario file ``path``
    as written (the loaded scenario holds them in time order); None if the file no longer
    holds it."""
    source = os.fspath(path)
    read = _Reader(source)
    try:
        doc = parse_document(read_input(source), source, Path(source).suffix.lower()[1:])
        raw = doc.get("events", []) if isinstance(doc, Mapping) else []
        for k, item in enumerate(raw if isinstance(raw, list) else []):
            if _read_event(read, item, k) == event:
                return k
    except ScenarioError:
        pass
    return None


def check_scenario(scenario: Any, source: str = "<scenario>") -> None:
    """Validate a :class:`Scenario` built in Python exactly as :func:`load_scenario` validates
    a file: ``TypeError`` for records of the wrong class, :class:`ScenarioError` (naming the
    field) for any value a file could not hold."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"expected a missionopt Scenario (see load_scenario), got "
                        f"{type(scenario).__name__}")
    if not isinstance(scenario.params, Params):
        raise TypeError(f"Scenario.params must be a Params, got {type(scenario.params).__name__}")
    for key, kind in (("uavs", UAV), ("targets", Target), ("obstacles", Obstacle)):
        records = getattr(scenario, key)
        if not isinstance(records, tuple | list):
            raise TypeError(f"Scenario.{key} must be a tuple of {kind.__name__}, got "
                            f"{type(records).__name__}")
        for n, record in enumerate(records):
            if not isinstance(record, kind):
                raise TypeError(f"Scenario.{key}[{n}] must be a {kind.__name__}, got "
                                f"{type(record).__name__}")
    if scenario.geo is not None and not isinstance(scenario.geo, Geo):
        raise TypeError(f"Scenario.geo must be a Geo or None, got {type(scenario.geo).__name__}")
    if not isinstance(scenario.meta, tuple | list) or not all(
            isinstance(m, tuple | list) and len(m) == 2 for m in scenario.meta):
        raise TypeError("Scenario.meta must be a tuple of (key, value) string pairs")
    try:
        scenario_from_dict(scenario_to_dict(scenario), source)
    except RecursionError:
        raise ScenarioError(source, "", "nested too deeply") from None


def save_scenario(scenario: Scenario, path: str | os.PathLike[str]) -> None:
    """Write ``scenario`` as ``.toml`` or ``.json`` (by suffix), atomically."""
    path = Path(path)
    check_scenario(scenario, str(path))
    doc = scenario_to_dict(scenario)
    suffix = path.suffix.lower()
    if suffix == ".json":
        text = json.dumps(doc, indent=2) + "\n"
    elif suffix == ".toml":
        text = _to_toml(doc)
    else:
        raise ScenarioError(str(path), "", f"unknown file type {suffix!r} (use .toml or .json)")
    write_atomic(path, text)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        # JSON escapes are TOML escapes, except that TOML has no surrogate pairs (so keep
        # non-ASCII text as it is) and also wants DEL escaped.
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, Iterable):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _to_toml(doc: Mapping[str, Any]) -> str:
    lines = []
    for key, value in doc.items():
        if not isinstance(value, Mapping | list):
            lines.append(f"{key} = {_toml_value(value)}")
    for key, value in doc.items():
        if isinstance(value, Mapping):
            lines.append(f"\n[{key}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in value.items())
    for key, value in doc.items():
        if isinstance(value, list):
            for item in value:
                lines.append(f"\n[[{key}]]")
                lines.extend(f"{k} = {_toml_value(v)}" for k, v in item.items())
    return "\n".join(lines) + "\n"
