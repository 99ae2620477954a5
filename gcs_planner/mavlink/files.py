"""QGroundControl ``.plan`` and Mission Planner ``.waypoints`` (QGC WPL 110) writers and readers."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import MissionFormatError
from ..items import MissionItem

FIRMWARE = {"ardupilot": 3, "px4": 12}  # MAV_AUTOPILOT
MAV_TYPE_FIXED_WING = 1
HOVER_SPEED_MPS = 5.0


def _param(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def plan_document(items: list[MissionItem], home: tuple[float, float, float], *, cruise_speed: float,
                  firmware: str = "ardupilot", fence_polygons: list[list[tuple[float, float]]] | None = None,
                  fence_circles: list[tuple[float, float, float]] | None = None,
                  fence_inclusion: list[list[tuple[float, float]]] | None = None,
                  rally: list[tuple[float, float, float]] | None = None) -> dict:
    """A QGroundControl plan (dict). ``home`` is (lat, lon, alt AMSL); fences are (lat, lon) lists: exclusion
    polygons, exclusion circles (lat, lon, radius) and inclusion polygons."""
    out_items = []
    for k, it in enumerate(items):
        out_items.append({
            "autoContinue": bool(it.autocontinue),
            "command": int(it.command),
            "doJumpId": k + 1,
            "frame": int(it.frame),
            "params": [_param(p) for p in it.params],
            "type": "SimpleItem",
        })
    polygons = [{"inclusion": True, "polygon": [[float(a), float(b)] for a, b in poly], "version": 1}
                for poly in fence_inclusion or []]
    polygons += [{"inclusion": False, "polygon": [[float(a), float(b)] for a, b in poly], "version": 1}
                 for poly in fence_polygons or []]
    circles = [{"circle": {"center": [float(a), float(b)], "radius": float(r)}, "inclusion": False, "version": 1}
               for a, b, r in fence_circles or []]
    return {
        "fileType": "Plan",
        "geoFence": {"circles": circles, "polygons": polygons, "version": 2},
        "groundStation": "gcs-planner",
        "mission": {
            "cruiseSpeed": float(cruise_speed),
            "firmwareType": FIRMWARE[firmware],
            "hoverSpeed": HOVER_SPEED_MPS,
            "items": out_items,
            "plannedHomePosition": [float(home[0]), float(home[1]), float(home[2])],
            "vehicleType": MAV_TYPE_FIXED_WING,
            "version": 2,
        },
        "rallyPoints": {"points": [[float(a), float(b), float(c)] for a, b, c in rally or []], "version": 2},
        "version": 1,
    }


def write_plan(path: str | Path, items: list[MissionItem], home: tuple[float, float, float], **kwargs) -> None:
    Path(path).write_text(plan_text(plan_document(items, home, **kwargs)), encoding="utf-8")


_ITEMS_MARK = "\x00gcs-planner items\x00"


def plan_text(doc: dict) -> str:
    """``json.dumps(doc, indent=2, allow_nan=False) + "\\n"``, the same bytes, made faster: with an indent
    the json module encodes in Python, and a long mission's items were most of ``plan``'s export time
    (12 vehicles: 0.17 s). The items are written from a template of their fixed layout (scalars as the
    json module writes them: repr of floats and ints, true/false/null), the rest by json itself;
    ``tests/test_mavlink_files.py`` checks the two agree."""
    items = doc["mission"]["items"]
    if not items or any(list(it) != _ITEM_KEYS for it in items):
        return json.dumps(doc, indent=2, allow_nan=False) + "\n"
    shell = dict(doc, mission=dict(doc["mission"], items=_ITEMS_MARK))
    text = json.dumps(shell, indent=2, allow_nan=False)
    mark = json.dumps(_ITEMS_MARK)
    assert text.count(mark) == 1
    return text.replace(mark, "[\n" + ",\n".join(_item_text(it) for it in items) + "\n    ]") + "\n"


_ITEM_KEYS = ["autoContinue", "command", "doJumpId", "frame", "params", "type"]  # plan_document's order


def _scalar(v) -> str:
    if v is None:
        return "null"
    if v is True:
        return "true"
    if v is False:
        return "false"
    if type(v) is float:
        if v != v or v in (math.inf, -math.inf):
            raise ValueError(f"Out of range float values are not JSON compliant: {v!r}")
        return float.__repr__(v)
    if type(v) is int:
        return int.__repr__(v)
    return json.dumps(v, allow_nan=False)


def _item_text(it: dict) -> str:
    params = it["params"]
    if not params:
        body = "[]"
    else:
        try:  # the usual case, floats and None, at C speed
            vals = [_FLOAT_REPR(p) if p is not None else "null" for p in params]
        except TypeError:
            vals = [_scalar(p) for p in params]
        if any(v in _NON_FINITE for v in vals):
            raise ValueError(f"Out of range float values are not JSON compliant: {params!r}")
        body = "[\n          " + ",\n          ".join(vals) + "\n        ]"
    return ("      {\n"
            f'        "autoContinue": {_scalar(it["autoContinue"])},\n'
            f'        "command": {_scalar(it["command"])},\n'
            f'        "doJumpId": {_scalar(it["doJumpId"])},\n'
            f'        "frame": {_scalar(it["frame"])},\n'
            f'        "params": {body},\n'
            f'        "type": {json.dumps(it["type"])}\n'
            "      }")


_FLOAT_REPR = float.__repr__
_NON_FINITE = frozenset({"nan", "inf", "-inf"})


def read_plan(path: str | Path) -> tuple[tuple[float, float, float] | None, list[MissionItem], dict]:
    """Read a QGC plan: (home, items, document). Only SimpleItems are supported."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise MissionFormatError(f"{path}: cannot read: {e}") from None
    except ValueError as e:
        raise MissionFormatError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFormatError(f"{path}: not a QGroundControl plan (fileType must be \"Plan\")")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionFormatError(f"{path}: field 'mission.items' is missing")
    items = []
    for k, it in enumerate(mission["items"]):
        where = f"{path}: mission item {k}"
        if not isinstance(it, dict) or it.get("type") != "SimpleItem":
            got = it.get("type") if isinstance(it, dict) else it
            raise MissionFormatError(f"{where}: only SimpleItem is supported, got {got!r}")
        p = it.get("params")
        if not isinstance(p, list) or len(p) != 7:
            raise MissionFormatError(f"{where}: 'params' must be a list of 7 numbers or null")
        try:
            vals = [math.nan if v is None else float(v) for v in p]
            cmd, frame = int(it["command"]), int(it["frame"])
        except (KeyError, TypeError, ValueError) as e:
            raise MissionFormatError(f"{where}: bad field ({e})") from None
        items.append(MissionItem(command=cmd, frame=frame, param1=vals[0], param2=vals[1], param3=vals[2],
                                 param4=vals[3], x=vals[4], y=vals[5], z=vals[6],
                                 autocontinue=bool(it.get("autoContinue", True))))
    home = mission.get("plannedHomePosition")
    h = None
    if isinstance(home, list) and len(home) == 3:
        try:
            h = (float(home[0]), float(home[1]), float(home[2]))
        except (TypeError, ValueError):
            raise MissionFormatError(f"{path}: field 'mission.plannedHomePosition' must be [lat, lon, alt]") from None
    return h, items, doc


def _fmt(v: float, decimals: int = 8) -> str:
    if math.isnan(v):
        return "nan"
    return f"{v:.{decimals}f}"


def waypoints_text(items: list[MissionItem], home: tuple[float, float, float]) -> str:
    """QGC WPL 110 text: tab-separated, row 0 = home, 8 decimals, '.' separator (locale-independent)."""
    rows = ["QGC WPL 110"]
    rows.append("\t".join(["0", "1", "0", "16", _fmt(0, 6), _fmt(0, 6), _fmt(0, 6), _fmt(0, 6), _fmt(home[0]),
                           _fmt(home[1]), _fmt(home[2], 6), "1"]))
    for k, it in enumerate(items, start=1):
        rows.append("\t".join([str(k), "0", str(it.frame), str(it.command), _fmt(it.param1, 6), _fmt(it.param2, 6),
                               _fmt(it.param3, 6), _fmt(it.param4, 6), _fmt(it.x), _fmt(it.y), _fmt(it.z, 6),
                               "1" if it.autocontinue else "0"]))
    return "\n".join(rows) + "\n"


def write_waypoints(path: str | Path, items: list[MissionItem], home: tuple[float, float, float]) -> None:
    Path(path).write_text(waypoints_text(items, home), encoding="utf-8")


def read_waypoints(path: str | Path) -> tuple[tuple[float, float, float] | None, list[MissionItem]]:
    """Read QGC WPL 110: (home, items without the home row)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise MissionFormatError(f"{path}: cannot read: {e}") from None
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise MissionFormatError(f"{path}: line 1: not a QGC WPL 110 file")
    home = None
    items = []
    for n, ln in enumerate(lines[1:], start=2):
        if not ln.strip():
            continue
        c = ln.split("\t")
        if len(c) != 12:
            raise MissionFormatError(f"{path}: line {n}: {len(c)} tab-separated columns, 12 expected")
        try:
            idx, frame, cmd = int(c[0]), int(c[2]), int(c[3])
            v = [float(x) for x in c[4:11]]
            ac = bool(int(c[11]))
        except ValueError as e:
            raise MissionFormatError(f"{path}: line {n}: bad number ({e})") from None
        if idx == 0 and home is None and not items:
            home = (v[4], v[5], v[6])
            continue
        items.append(MissionItem(command=cmd, frame=frame, param1=v[0], param2=v[1], param3=v[2], param4=v[3],
                                 x=v[4], y=v[5], z=v[6], autocontinue=ac))
    return home, items


def read_mission_file(path: str | Path) -> tuple[tuple[float, float, float] | None, list[MissionItem]]:
    """Read a .plan or .waypoints file by its suffix."""
    path = Path(path)
    if path.suffix == ".plan":
        h, items, _ = read_plan(path)
        return h, items
    if path.suffix == ".waypoints":
        return read_waypoints(path)
    raise MissionFormatError(f"{path}: unknown mission file type (use .plan or .waypoints)")
