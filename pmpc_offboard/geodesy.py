"""Geodetic (WGS-84 latitude, longitude, altitude AMSL) <-> local NED about a reference point.

The one place this conversion is done, for the simulator's telemetry and mission executor and for
the daemon's mission references. It is PX4's map projection (``lib/geo`` MapProjection): an
azimuthal equidistant projection on a sphere of radius 6 371 000 m tangent at the reference,
accurate to centimetres over the few kilometres a multicopter mission spans. Down is the
altitude difference: ``d = alt_ref − alt`` (no Earth curvature term, as PX4's local frame).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from pmpc_offboard.errors import InputError

#: [m] PX4's CONSTANTS_RADIUS_OF_EARTH.
EARTH_RADIUS_M: Final = 6_371_000.0


@dataclass(frozen=True)
class LocalFrame:
    """A local NED frame whose origin sits at ``lat_deg``, ``lon_deg``, ``alt_m`` (AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise InputError(f"lat_deg: {self.lat_deg!r} is not a latitude in (-90, 90)")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise InputError(f"lon_deg: {self.lon_deg!r} is not a longitude in [-180, 180]")
        if not math.isfinite(self.alt_m):
            raise InputError(f"alt_m: {self.alt_m!r} is not finite")

    def ned_from_geodetic(
        self, lat_deg: float, lon_deg: float, alt_m: float
    ) -> tuple[float, float, float]:
        """Return [m] (north, east, down) of a geodetic point (alt AMSL; NaN alt gives NaN down)."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            raise InputError(f"lat/lon ({lat_deg!r}, {lon_deg!r}) are not finite")
        lat0, lon0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sin0, cos0 = math.sin(lat0), math.cos(lat0)
        sin1, cos1 = math.sin(lat), math.cos(lat)
        cos_dlon = math.cos(lon - lon0)
        arg = max(-1.0, min(1.0, sin0 * sin1 + cos0 * cos1 * cos_dlon))
        c = math.acos(arg)
        k = c / math.sin(c) if abs(c) > 0.0 else 1.0
        north = k * (cos0 * sin1 - sin0 * cos1 * cos_dlon) * EARTH_RADIUS_M
        east = k * cos1 * math.sin(lon - lon0) * EARTH_RADIUS_M
        return north, east, self.alt_m - alt_m

    def geodetic_from_ned(
        self, north_m: float, east_m: float, down_m: float
    ) -> tuple[float, float, float]:
        """Return (lat_deg, lon_deg, alt_m AMSL) of a local NED point in m."""
        x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
        c = math.hypot(x, y)
        if c == 0.0:
            return self.lat_deg, self.lon_deg, self.alt_m - down_m
        lat0, lon0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sin0, cos0 = math.sin(lat0), math.cos(lat0)
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(max(-1.0, min(1.0, cos_c * sin0 + x * sin_c * cos0 / c)))
        lon = lon0 + math.atan2(y * sin_c, c * cos0 * cos_c - x * sin0 * sin_c)
        return math.degrees(lat), math.degrees(lon), self.alt_m - down_m


def point_in_polygon(n: float, e: float, vertices: Sequence[tuple[float, float]]) -> bool:
    """Return True if the local point (n, e) lies inside the simple polygon (even-odd rule).

    PX4's geofence test (PNPOLY); vertices are (north, east) in m, in order, not closed.
    """
    inside = False
    j = len(vertices) - 1
    for i in range(len(vertices)):
        ni, ei = vertices[i]
        nj, ej = vertices[j]
        if (ei >= e) != (ej >= e) and n <= (nj - ni) * (e - ei) / (ej - ei) + ni:
            inside = not inside
        j = i
    return inside


__all__ = ["EARTH_RADIUS_M", "LocalFrame", "point_in_polygon"]
