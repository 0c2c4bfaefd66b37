"""PX4's geofence, pure: zones from fence items, the inside test, GF_ACTION on a breach.

Follows ``navigator/geofence.cpp``: inclusion and exclusion polygons (consecutive vertex items,
param1 = vertex count) and circles (param1 = radius), all in the horizontal plane; a point is
inside the fence when it is inside every inclusion zone and outside every exclusion zone, within
GF_MAX_HOR_DIST of home and below GF_MAX_VER_DIST above home (0 disables either). A zone that
does not contain home is discarded (PX4: "Geofence invalid, doesn't contain Home position"), as
is, while flying with an action set, one that does not contain the vehicle. The breach monitor
checks the vehicle's current position every ``CHECK_PERIOD_S`` while armed and reports each new
breach once, with the action of GF_ACTION (0 none, 1 warning, 2 hold, 3 return, 4 terminate,
5 land).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Final

from pmpc_offboard.geodesy import LocalFrame, point_in_polygon
from sim_bridge.core.mission_store import Cmd, MissionItem

#: [s] how often the position is checked (PX4 navigator: GEOFENCE_CHECK_INTERVAL 200 ms).
CHECK_PERIOD_S: Final = 0.2


class GeofenceAction(IntEnum):
    """GF_ACTION values."""

    NONE = 0
    WARNING = 1
    HOLD = 2
    RETURN = 3
    TERMINATE = 4
    LAND = 5


@dataclass(frozen=True)
class Zone:
    """One fence zone in local NED (m): a polygon (north, east vertices) or a circle."""

    inclusion: bool
    vertices_ne: tuple[tuple[float, float], ...] = ()
    center_ne: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0

    @property
    def is_circle(self) -> bool:
        """Return True for a circle zone."""
        return not self.vertices_ne

    def contains(self, north_m: float, east_m: float) -> bool:
        """Return True if the horizontal point lies inside the zone's area."""
        if self.is_circle:
            dn, de = north_m - self.center_ne[0], east_m - self.center_ne[1]
            return dn * dn + de * de < self.radius_m * self.radius_m
        return point_in_polygon(north_m, east_m, self.vertices_ne)

    def passes(self, north_m: float, east_m: float) -> bool:
        """Return True if the point satisfies the zone (in an inclusion, out of an exclusion)."""
        return self.contains(north_m, east_m) == self.inclusion


def zones_from_items(
    items: Sequence[MissionItem], frame: LocalFrame
) -> tuple[list[Zone], list[str]]:
    """Return the zones of a fence list and the problems found (skipped items), PX4's way."""
    zones: list[Zone] = []
    problems: list[str] = []
    i = 0
    while i < len(items):
        it = items[i]
        cmd = it.command
        if cmd in (Cmd.NAV_FENCE_CIRCLE_INCLUSION, Cmd.NAV_FENCE_CIRCLE_EXCLUSION):
            n, e, _ = frame.ned_from_geodetic(it.x, it.y, frame.alt_m)
            r = it.params[0]
            if math.isfinite(r) and r > 0.0:
                zones.append(Zone(cmd == Cmd.NAV_FENCE_CIRCLE_INCLUSION, center_ne=(n, e),
                                  radius_m=float(r)))
            else:
                problems.append(f"fence item {i}: circle radius {r!r} is not > 0")
            i += 1
        elif cmd in (Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                     Cmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            count = round(it.params[0]) if math.isfinite(it.params[0]) else 0
            if count < 3 or i + count > len(items) or any(
                items[k].command != cmd for k in range(i, i + count)
            ):
                problems.append(f"fence item {i}: polygon of {count} vertices is incomplete")
                i += 1
                continue
            verts = []
            for k in range(i, i + count):
                n, e, _ = frame.ned_from_geodetic(items[k].x, items[k].y, frame.alt_m)
                verts.append((n, e))
            zones.append(Zone(cmd == Cmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION, tuple(verts)))
            i += count
        else:
            if cmd != Cmd.NAV_FENCE_RETURN_POINT:
                problems.append(f"fence item {i}: command {cmd} is not a fence command")
            i += 1
    return zones, problems


@dataclass(frozen=True)
class FenceLimits:
    """GF_MAX_HOR_DIST / GF_MAX_VER_DIST [m] (0 = off)."""

    max_hor_dist_m: float = 0.0
    max_ver_dist_m: float = 0.0


def inside_fence(
    pos_ned_m: Sequence[float],
    zones: Sequence[Zone],
    home_ned_m: Sequence[float] | None,
    limits: FenceLimits,
) -> bool:
    """Return True if ``pos_ned_m`` satisfies every zone and the distance limits from home."""
    n, e, d = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
    if home_ned_m is not None:
        if limits.max_hor_dist_m > 0.0 and math.hypot(
            n - home_ned_m[0], e - home_ned_m[1]
        ) >= limits.max_hor_dist_m:
            return False
        if limits.max_ver_dist_m > 0.0 and home_ned_m[2] - d >= limits.max_ver_dist_m:
            return False
    return all(z.passes(n, e) for z in zones)


class BreachMonitor:
    """Checks the vehicle against the fence and reports each new breach once (rising edge)."""

    def __init__(self) -> None:
        self.zones: list[Zone] = []
        self.breached = False
        self._t_next = -math.inf

    @property
    def present(self) -> bool:
        """Return True when a fence (zones) is loaded."""
        return bool(self.zones)

    def load(self, zones: Sequence[Zone], home_ned_m: Sequence[float] | None,
             pos_ned_m: Sequence[float] | None, flying_with_action: bool) -> list[str]:
        """Adopt ``zones``; return the messages for zones PX4 would discard."""
        kept: list[Zone] = []
        notes: list[str] = []
        for z in zones:
            if home_ned_m is not None and not z.passes(home_ned_m[0], home_ned_m[1]):
                notes.append("Geofence invalid, doesn't contain Home position")
                continue
            if flying_with_action and pos_ned_m is not None and not z.passes(
                pos_ned_m[0], pos_ned_m[1]
            ):
                notes.append("Geofence invalid, doesn't contain current vehicle position")
                continue
            kept.append(z)
        self.zones = kept
        self.breached = False
        return notes

    def check(self, t_s: float, pos_ned_m: Sequence[float], home_ned_m: Sequence[float] | None,
              limits: FenceLimits, armed: bool) -> bool:
        """Return True exactly when a new breach starts (checked every CHECK_PERIOD_S, armed)."""
        if not armed:
            self.breached = False
            return False
        if t_s < self._t_next:
            return False
        self._t_next = t_s + CHECK_PERIOD_S
        inside = inside_fence(pos_ned_m, self.zones, home_ned_m, limits)
        new = not inside and not self.breached
        self.breached = not inside
        return new


__all__ = [
    "CHECK_PERIOD_S",
    "BreachMonitor",
    "FenceLimits",
    "GeofenceAction",
    "Zone",
    "inside_fence",
    "point_in_polygon",
    "zones_from_items",
]
