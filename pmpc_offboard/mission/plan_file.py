"""QGroundControl's ``.plan`` (JSON) format -> :class:`~pmpc_offboard.mission.items.Plan`.

The format (QGroundControl's plan file, version 1): ``mission`` (version 2) with ``items`` —
``SimpleItem`` (``command``, ``frame``, ``params`` [7, null = unset], ``autoContinue``) or
``ComplexItem``: a ``survey`` or ``CorridorScan`` carries the simple items QGroundControl generated
in ``TransectStyleComplexItem.Items``, which are taken as they are; other complex items
(``StructureScan``...) are refused, since their items only exist inside QGroundControl —,
``plannedHomePosition`` [lat, lon, alt]; ``geoFence`` (version 2) with ``polygons``
(``polygon`` [[lat, lon], ...], ``inclusion``) and ``circles`` (``circle`` {``center``,
``radius``}, ``inclusion``); ``rallyPoints`` (version 2) ``points`` [[lat, lon, alt], ...].
Anything else wrong raises :class:`~pmpc_offboard.errors.InputError` naming the JSON path of the
item (``mission.items[3]``) and what is wrong with it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pmpc_offboard.errors import InputError

from .items import GLOBAL_FRAMES, FenceZone, MissionItem, Plan

_TRANSECT_TYPES = ("survey", "CorridorScan")


def read_plan(path: str | Path) -> Plan:
    """Return the plan in file ``path``; InputError naming the file and the item if bad."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot read the plan ({exc.strerror or exc})") from exc
    return parse_plan(text, str(p))


def parse_plan(text: str, source: str = "plan") -> Plan:
    """Return the plan in JSON ``text`` (``source`` names it in errors)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{source}: not JSON (line {exc.lineno}, column {exc.colno}: "
                         f"{exc.msg})") from exc
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise InputError(f"{source}: not a QGroundControl plan (fileType must be \"Plan\")")
    _version(doc, "version", 1, source, "plan")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise InputError(f"{source}: mission: missing (a plan needs a mission object)")
    _version(mission, "version", 2, source, "mission")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list) or not raw_items:
        raise InputError(f"{source}: mission.items: must be a non-empty list")
    items: list[MissionItem] = []
    for i, raw in enumerate(raw_items):
        where = f"mission.items[{i}]"
        kind = raw.get("type") if isinstance(raw, dict) else None
        if kind == "SimpleItem":
            items.append(_simple(raw, len(items), f"{source}: {where}"))
        elif kind == "ComplexItem":
            for j, sub in enumerate(_complex(raw, f"{source}: {where}")):
                items.append(_simple(sub, len(items),
                                     f"{source}: {where}.TransectStyleComplexItem.Items[{j}]"))
        else:
            raise InputError(f"{source}: {where}: unknown item type {kind!r} "
                             f"(SimpleItem or ComplexItem)")
    home = mission.get("plannedHomePosition")
    planned = None
    if home is not None:
        planned = _lat_lon_alt(home, f"{source}: mission.plannedHomePosition")
    fence = _fence(doc.get("geoFence"), source)
    rally = _rally(doc.get("rallyPoints"), source)
    return Plan(tuple(items), fence, rally, planned, source)


def _version(obj: dict[str, Any], key: str, want: int, source: str, what: str) -> None:
    v = obj.get(key)
    if v != want:
        raise InputError(f"{source}: {what} version {v!r} is not supported (need {want})")


def _number(v: Any, where: str, allow_null: bool = True) -> float:
    if v is None and allow_null:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f"{where}: {v!r} is not a number")
    return float(v)


def _simple(raw: Any, seq: int, where: str) -> MissionItem:
    if not isinstance(raw, dict) or raw.get("type", "SimpleItem") != "SimpleItem":
        kind = raw.get("type") if isinstance(raw, dict) else raw
        raise InputError(f"{where}: unknown item type {kind!r} (SimpleItem expected)")
    for key in ("command", "frame", "params"):
        if key not in raw:
            raise InputError(f"{where}: {key} is missing")
    cmd, frame = raw["command"], raw["frame"]
    if isinstance(cmd, bool) or not isinstance(cmd, int) or not 0 <= cmd <= 65535:
        raise InputError(f"{where}: command {cmd!r} is not a MAV_CMD number")
    if isinstance(frame, bool) or not isinstance(frame, int) or not 0 <= frame <= 255:
        raise InputError(f"{where}: frame {frame!r} is not a MAV_FRAME number")
    params = raw["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise InputError(f"{where}: params must be a list of 7 numbers (null = unset)")
    vals = tuple(_number(v, f"{where}: params[{k}]") for k, v in enumerate(params))
    auto = raw.get("autoContinue", True)
    if not isinstance(auto, bool):
        raise InputError(f"{where}: autoContinue {auto!r} is not true/false")
    if frame in GLOBAL_FRAMES and not (math.isnan(vals[4]) and math.isnan(vals[5])):
        _check_lat_lon(vals[4], vals[5], where)
    p = (vals[0], vals[1], vals[2], vals[3], vals[4], vals[5], vals[6])
    return MissionItem(seq, cmd, frame, p, auto, where)


def _complex(raw: dict[str, Any], where: str) -> list[Any]:
    kind = raw.get("complexItemType")
    if kind not in _TRANSECT_TYPES:
        raise InputError(f"{where}: complex item {kind!r} is not supported (only "
                         f"{', '.join(_TRANSECT_TYPES)}, whose items the plan carries)")
    tsci = raw.get("TransectStyleComplexItem")
    sub = tsci.get("Items") if isinstance(tsci, dict) else None
    if not isinstance(sub, list) or not sub:
        raise InputError(f"{where}: {kind} has no TransectStyleComplexItem.Items")
    return sub


def _check_lat_lon(lat: float, lon: float, where: str) -> None:
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0
            and abs(lon) <= 180.0):
        raise InputError(f"{where}: latitude/longitude ({lat}, {lon}) are not a position")


def _lat_lon_alt(v: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise InputError(f"{where}: must be [latitude, longitude, altitude]")
    lat, lon, alt = (_number(x, where, allow_null=False) for x in v)
    _check_lat_lon(lat, lon, where)
    if not math.isfinite(alt):
        raise InputError(f"{where}: altitude {alt} is not finite")
    return lat, lon, alt


def _fence(raw: Any, source: str) -> tuple[FenceZone, ...]:
    if raw is None:
        return ()
    where = f"{source}: geoFence"
    if not isinstance(raw, dict):
        raise InputError(f"{where}: must be an object")
    _version(raw, "version", 2, source, "geoFence")
    zones: list[FenceZone] = []
    for i, poly in enumerate(raw.get("polygons", [])):
        w = f"{where}.polygons[{i}]"
        pts = poly.get("polygon") if isinstance(poly, dict) else None
        if not isinstance(pts, list) or len(pts) < 3:
            raise InputError(f"{w}: polygon needs at least 3 [latitude, longitude] vertices")
        verts = []
        for k, pt in enumerate(pts):
            if not isinstance(pt, list) or len(pt) < 2:
                raise InputError(f"{w}.polygon[{k}]: must be [latitude, longitude]")
            lat, lon = (_number(x, f"{w}.polygon[{k}]", allow_null=False) for x in pt[:2])
            _check_lat_lon(lat, lon, f"{w}.polygon[{k}]")
            verts.append((lat, lon))
        inclusion = poly.get("inclusion", True)
        if not isinstance(inclusion, bool):
            raise InputError(f"{w}: inclusion {inclusion!r} is not true/false")
        zones.append(FenceZone(inclusion, tuple(verts), origin=w))
    for i, circ in enumerate(raw.get("circles", [])):
        w = f"{where}.circles[{i}]"
        c = circ.get("circle") if isinstance(circ, dict) else None
        if not isinstance(c, dict) or "center" not in c or "radius" not in c:
            raise InputError(f"{w}: needs circle.center [latitude, longitude] and radius")
        center = c["center"]
        if not isinstance(center, list) or len(center) < 2:
            raise InputError(f"{w}: circle.center must be [latitude, longitude]")
        lat, lon = (_number(x, f"{w}.circle.center", allow_null=False) for x in center[:2])
        _check_lat_lon(lat, lon, f"{w}.circle.center")
        r = _number(c["radius"], f"{w}.circle.radius", allow_null=False)
        if not (math.isfinite(r) and r > 0.0):
            raise InputError(f"{w}: circle.radius {r} must be > 0 m")
        inclusion = circ.get("inclusion", True)
        if not isinstance(inclusion, bool):
            raise InputError(f"{w}: inclusion {inclusion!r} is not true/false")
        zones.append(FenceZone(inclusion, center=(lat, lon), radius_m=r, origin=w))
    return tuple(zones)


def _rally(raw: Any, source: str) -> tuple[tuple[float, float, float], ...]:
    if raw is None:
        return ()
    if not isinstance(raw, dict):
        raise InputError(f"{source}: rallyPoints: must be an object")
    _version(raw, "version", 2, source, "rallyPoints")
    pts = raw.get("points", [])
    if not isinstance(pts, list):
        raise InputError(f"{source}: rallyPoints.points: must be a list")
    return tuple(_lat_lon_alt(p, f"{source}: rallyPoints.points[{i}]") for i, p in enumerate(pts))


__all__ = ["parse_plan", "read_plan"]
