"""A plan's geofence (polygons, circles) -> the conservative NED box the safety filter enforces.

The safety filter (``service.safety``) bounds setpoints with an axis-aligned box. A fence is
enforced as a box that lies entirely inside every inclusion zone and outside every exclusion zone:
it starts as the bounding box of the points that must be reachable (the path and the take-off
column) plus ``margin_m``, must itself be valid (else the mission cannot be flown inside the fence
as a box: InputError), and then grows side by side in ``step_m`` steps while it stays valid,
never beyond the configured box. So the box is never larger than the fence, and may be smaller
(a concave polygon, a circle): the safety filter then acts earlier than the fence would.
Validity is checked on a grid of the box (``step_m``) and on the zones' vertices. Horizontal only:
QGroundControl's fence has no altitude, the configured box keeps its vertical limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pmpc_offboard.errors import InputError
from pmpc_offboard.geodesy import point_in_polygon

from .items import FenceZone
from .path import Home

Box = tuple[float, float, float, float]  # north min, east min, north max, east max


class _Zone:
    def __init__(self, zone: FenceZone, home: Home) -> None:
        self.inclusion = zone.inclusion
        self.origin = zone.origin
        frame = home.frame
        h = home.local_ned_m
        if zone.polygon:
            self.verts = [_ne(frame.ned_from_geodetic(lat, lon, home.alt_m), h)
                          for lat, lon in zone.polygon]
            self.center, self.radius = (0.0, 0.0), 0.0
        else:
            self.verts = []
            self.center = _ne(frame.ned_from_geodetic(zone.center[0], zone.center[1],
                                                      home.alt_m), h)
            self.radius = zone.radius_m

    def contains(self, n: float, e: float) -> bool:
        if self.verts:
            return point_in_polygon(n, e, self.verts)
        return math.hypot(n - self.center[0], e - self.center[1]) < self.radius

    def box_ok(self, box: Box, step_m: float) -> bool:
        return self.strip_ok(box, box, step_m)

    def strip_ok(self, box: Box, strip: Box, step_m: float) -> bool:
        """Return True if ``box`` is valid, knowing it is outside ``strip`` (a part of it)."""
        pts = _grid(strip, step_m)
        if self.inclusion:
            if not all(self.contains(n, e) for n, e in pts):
                return False
            # a vertex inside the box means a notch of the polygon cuts into it
            return not any(_in_box(v, box, strict=True) for v in self.verts)
        if any(self.contains(n, e) for n, e in pts):
            return False
        if self.verts:
            return not any(_in_box(v, box, strict=False) for v in self.verts)
        # circle outside the box: its centre is farther than r from the box
        cn = min(max(self.center[0], box[0]), box[2])
        ce = min(max(self.center[1], box[1]), box[3])
        return math.hypot(cn - self.center[0], ce - self.center[1]) >= self.radius


def _ne(ned: tuple[float, float, float], h: tuple[float, float, float]) -> tuple[float, float]:
    return ned[0] + h[0], ned[1] + h[1]


def _in_box(p: tuple[float, float], box: Box, strict: bool) -> bool:
    if strict:
        return box[0] < p[0] < box[2] and box[1] < p[1] < box[3]
    return box[0] <= p[0] <= box[2] and box[1] <= p[1] <= box[3]


def _grid(box: Box, step: float) -> list[tuple[float, float]]:
    nn = max(1, math.ceil((box[2] - box[0]) / step))
    ne = max(1, math.ceil((box[3] - box[1]) / step))
    return [(box[0] + (box[2] - box[0]) * i / nn, box[1] + (box[3] - box[1]) * j / ne)
            for i in range(nn + 1) for j in range(ne + 1)]


def fence_box(
    zones: Sequence[FenceZone],
    home: Home,
    required_ne: Sequence[tuple[float, float]],
    limit_lo_ne: tuple[float, float],
    limit_hi_ne: tuple[float, float],
    margin_m: float = 1.0,
    step_m: float = 0.5,
) -> Box:
    """Return the conservative box (n_min, e_min, n_max, e_max) [m] of ``zones`` (see module)."""
    lim: Box = (limit_lo_ne[0], limit_lo_ne[1], limit_hi_ne[0], limit_hi_ne[1])
    if not zones:
        return lim
    zs = [_Zone(z, home) for z in zones]
    ns = [p[0] for p in required_ne]
    es = [p[1] for p in required_ne]
    box: Box = (max(lim[0], min(ns) - margin_m), max(lim[1], min(es) - margin_m),
                min(lim[2], max(ns) + margin_m), min(lim[3], max(es) + margin_m))

    def ok(b: Box) -> bool:
        return all(z.box_ok(b, step_m) for z in zs)

    if not ok(box):
        bad = next(z for z in zs if not z.box_ok(box, step_m))
        raise InputError(
            f"{bad.origin or 'geofence'}: the path's box north [{box[0]:.1f}, {box[2]:.1f}] m, "
            f"east [{box[1]:.1f}, {box[3]:.1f}] m (with a {margin_m:g} m margin) is not inside "
            f"the plan's geofence, which the daemon enforces as a box; move the waypoints "
            f"inside it or change the fence")
    grew = True
    while grew:
        grew = False
        for side, sign in ((0, -1.0), (1, -1.0), (2, 1.0), (3, 1.0)):
            trial = list(box)
            trial[side] += sign * step_m
            if sign < 0:
                trial[side] = max(trial[side], lim[side])
            else:
                trial[side] = min(trial[side], lim[side])
            cand: Box = (trial[0], trial[1], trial[2], trial[3])
            # the box was valid: only the new strip (and the zones' vertices) need checking
            strip = list(cand)
            strip[side ^ 2] = box[side]
            if cand != box and all(z.strip_ok(cand, (strip[0], strip[1], strip[2], strip[3]),
                                              step_m) for z in zs):
                box = cand
                grew = True
    return box


__all__ = ["fence_box"]
