"""Where the waypoint files go: their names, checks before any work, and atomic writes.

Names per format; an existing output that is not a regular file is refused before any work;
each file is written to a temporary file in the same folder and renamed into place (missing
folders are made)."""

from __future__ import annotations

import json
import os
import re
import stat
from collections.abc import Callable, Sequence
from pathlib import Path

from ..scenario import write_atomic
from .mission import Mission

FORMATS = ("qgc", "mavlink", "kml", "geojson")
_PER_UAV = {"qgc": ".plan", "mavlink": ".waypoints"}
_ONE_FILE = {"kml": "mission.kml", "geojson": "mission.geojson"}


def safe_name(uav_id: str) -> str:
    """A file stem for a UAV id: letters, digits, '.', '_' and '-' kept, anything else (a
    path separator included) '_'; never hidden or empty."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", uav_id)
    return stem if stem and not stem.startswith(".") else f"_{stem}"


def planned_files(fmt: str, out: str | os.PathLike[str], uav_ids: Sequence[str]) -> list[Path]:
    """The files ``fmt`` writes into ``out`` for the UAVs with paths (in order); ValueError
    when two ids map to one file name or an existing path is not a regular file."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    folder = Path(out)
    if fmt in _ONE_FILE:
        paths = [folder / _ONE_FILE[fmt]]
    else:
        names: dict[str, str] = {}
        for uav in uav_ids:
            name = safe_name(uav) + _PER_UAV[fmt]
            if name.lower() in names:
                raise ValueError(f"{folder / name}: UAVs {names[name.lower()]!r} and {uav!r} "
                                 "would share this file name")
            names[name.lower()] = uav
        paths = [folder / (safe_name(uav) + _PER_UAV[fmt]) for uav in uav_ids]
    for path in [folder, *paths]:
        _refuse_special(path, folder=path == folder)
    return paths


def _refuse_special(path: Path, folder: bool) -> None:
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return  # made when written (a dangling link is replaced)
    except OSError as exc:
        raise ValueError(f"{path}: cannot use this output path ({exc.strerror or exc})"
                         ) from None
    if folder and not stat.S_ISDIR(mode):
        raise ValueError(f"{path}: exists and is not a folder")
    if not folder and not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "not a regular file"
        raise ValueError(f"{path}: exists and is {kind}; refusing to replace it")


def write_mission(mission: Mission, fmt: str, out: str | os.PathLike[str]) -> list[Path]:
    """Write ``mission`` in ``fmt`` into ``out``; returns the files written."""
    from .geojson import geojson_document
    from .kml import kml_text
    from .mavlink import waypoints_text
    from .qgc import plan_document

    paths = planned_files(fmt, out, [u.uav for u in mission.uavs])
    texts: list[Callable[[], str]]
    if fmt == "qgc":
        texts = [lambda u=u: json.dumps(plan_document(mission, u), indent=2) + "\n"
                 for u in mission.uavs]
    elif fmt == "mavlink":
        texts = [lambda u=u: waypoints_text(mission, u) for u in mission.uavs]
    elif fmt == "kml":
        texts = [lambda: kml_text(mission)]
    else:
        texts = [lambda: json.dumps(geojson_document(mission), indent=1) + "\n"]
    rendered = [text() for text in texts]  # everything rendered before the first write
    Path(out).mkdir(parents=True, exist_ok=True)
    for path, text in zip(paths, rendered, strict=True):
        write_atomic(path, text)
    return paths
