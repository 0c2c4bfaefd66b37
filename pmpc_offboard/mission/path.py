"""A mission's items -> the path the daemon's reference flies (NED, relative to the vehicle's home).

The daemon takes off itself (AUTO.TAKEOFF), then tracks the path offboard, then lands: items are
read the way PX4 flies them, as positions to reach in order:

- NAV_TAKEOFF: a point at the item's height above the previous point (or at the item's position
  when it has one); NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_TO_ALT: a point, holding param1 s
  (waypoint, loiter time) and with the heading param4 when it is given;
- NAV_LOITER_UNLIM, NAV_LAND and NAV_RETURN_TO_LAUNCH end the path: at the item, at the item's
  position at the current height, above home at the current height (the daemon lands at the
  end); items after them are not flown (said in the log);
- NAV_DELAY / CONDITION_DELAY hold param1 s where the vehicle is; DO_CHANGE_SPEED sets the speed
  cap of the following legs (param2 > 0; else back to the default);
- camera, gimbal, ROI and marker commands do not move the vehicle and are passed over;
- anything else (DO_JUMP, VTOL, an unknown command, a position command in the mission frame, a
  non-finite position) is refused with :class:`~pmpc_offboard.errors.InputError` naming the item.

Latitude/longitude become NED through ``pmpc_offboard.geodesy`` about the home position; relative
altitudes are above home, absolute ones AMSL.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

from pmpc_offboard.algorithm.path_reference import PathPoint
from pmpc_offboard.errors import InputError
from pmpc_offboard.geodesy import LocalFrame

from . import items as it

log = logging.getLogger(__name__)

_POSITION = frozenset({it.NAV_WAYPOINT, it.NAV_LOITER_TIME, it.NAV_LOITER_TO_ALT,
                       it.NAV_LOITER_UNLIM, it.NAV_TAKEOFF, it.NAV_LAND})


@dataclass(frozen=True)
class Home:
    """The vehicle's home: geodetic (deg, deg, m AMSL) and its local NED position [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    local_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def frame(self) -> LocalFrame:
        """Return the NED frame centred at home."""
        return LocalFrame(self.lat_deg, self.lon_deg, self.alt_m)

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float,
                 relative: bool) -> tuple[float, float, float]:
        """Return [m] the vehicle's local NED of a geodetic point (``relative``: alt above home)."""
        amsl = self.alt_m + alt_m if relative else alt_m
        n, e, d = self.frame.ned_from_geodetic(lat_deg, lon_deg, amsl)
        h = self.local_ned_m
        return h[0] + n, h[1] + e, h[2] + d


def mission_path(items: Sequence[it.MissionItem], home: Home,
                 start_ned_m: Sequence[float]) -> list[PathPoint]:
    """Return the path of ``items`` flown from ``start_ned_m`` (module docstring)."""
    points: list[PathPoint] = []
    pos = (float(start_ned_m[0]), float(start_ned_m[1]), float(start_ned_m[2]))
    speed = math.inf
    for k, item in enumerate(items):
        cmd = item.command
        if cmd in it.PASSIVE_COMMANDS:
            continue
        if cmd == it.DO_CHANGE_SPEED:
            v = item.params[1]
            speed = float(v) if math.isfinite(v) and v > 0.0 else math.inf
            continue
        if cmd in (it.NAV_DELAY, it.CONDITION_DELAY):
            d = item.params[0]
            hold = float(d) if math.isfinite(d) and d > 0.0 else 0.0
            points.append(PathPoint(pos, hold, speed, None, item.name))
            continue
        if cmd == it.NAV_RETURN_TO_LAUNCH:
            h = home.local_ned_m
            points.append(PathPoint((h[0], h[1], pos[2]), 0.0, speed, None, item.name))
            _end(items, k)
            break
        if cmd not in _POSITION:
            raise InputError(f"{item.name}: command {cmd} is not supported by the daemon's "
                             f"mission reference (waypoints, loiter, take-off, land, return, "
                             f"delay, DO_CHANGE_SPEED; no DO_JUMP)")
        target = _position(item, home, pos)
        yaw = item.params[3]
        yaw_rad = math.radians(yaw) if math.isfinite(yaw) and cmd not in (
            it.NAV_LAND, it.NAV_LOITER_TO_ALT) else None
        hold = item.params[0] if cmd in (it.NAV_WAYPOINT, it.NAV_LOITER_TIME) else 0.0
        hold = float(hold) if math.isfinite(hold) and hold > 0.0 else 0.0
        if cmd == it.NAV_LAND:
            target = (target[0], target[1], pos[2])
        points.append(PathPoint(target, hold, speed, yaw_rad, item.name))
        pos = target
        if cmd in (it.NAV_LAND, it.NAV_LOITER_UNLIM):
            _end(items, k)
            break
    if not points:
        raise InputError("the mission has no item that moves the vehicle")
    return points


def _position(item: it.MissionItem, home: Home,
              pos: tuple[float, float, float]) -> tuple[float, float, float]:
    if item.frame not in it.GLOBAL_FRAMES:
        raise InputError(f"{item.name}: command {item.command} needs a global frame "
                         f"(0, 3, 5, 6), not frame {item.frame}")
    lat, lon, alt = item.lat_deg, item.lon_deg, item.alt_m
    relative = item.frame in it.RELATIVE_FRAMES
    if item.command == it.NAV_TAKEOFF and (math.isnan(lat) or math.isnan(lon) or
                                           (lat == 0.0 and lon == 0.0)):
        if not math.isfinite(alt):
            raise InputError(f"{item.name}: take-off altitude {alt} is not finite")
        z = home.to_local(home.lat_deg, home.lon_deg, alt, relative)[2]
        return pos[0], pos[1], z
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
        raise InputError(f"{item.name}: position ({lat}, {lon}, {alt}) is not finite")
    return home.to_local(lat, lon, alt, relative)


def _end(items: Sequence[it.MissionItem], k: int) -> None:
    rest = [i.name for i in items[k + 1:] if i.command not in it.PASSIVE_COMMANDS]
    if rest:
        log.warning("%s ends the path: %d item(s) after it are not flown (%s...)",
                    items[k].name, len(rest), rest[0])


def check_inside_box(points: Sequence[PathPoint], lo: Sequence[float], hi: Sequence[float],
                     what: str) -> None:
    """Raise InputError naming the first point outside the box [lo, hi] (m, NED)."""
    for p in points:
        for i, axis in enumerate(("north", "east", "down")):
            if not lo[i] <= p.pos_ned_m[i] <= hi[i]:
                raise InputError(
                    f"{p.origin}: at NED ({p.pos_ned_m[0]:.1f}, {p.pos_ned_m[1]:.1f}, "
                    f"{p.pos_ned_m[2]:.1f}) m it lies outside {what} ({axis} in "
                    f"[{lo[i]:.1f}, {hi[i]:.1f}] m); widen geofence_min_ned_m / "
                    f"geofence_max_ned_m in the [fly] table if the flight is meant to go there")


__all__ = ["Home", "check_inside_box", "mission_path"]
