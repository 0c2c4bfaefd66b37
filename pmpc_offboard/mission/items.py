"""The daemon's mission model: items, fence zones, rally points and the plan grouping them.

Items are as MAVLink carries them, with latitude/longitude in degrees. Pure data: the plan-file
reader and the mission-download client fill it, ``mission.path`` turns it into a path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

from pmpc_offboard.mavlink_enums import MavCmd, MavFrame

# MAV_CMD values the reference builder knows
NAV_WAYPOINT: Final = MavCmd.NAV_WAYPOINT
NAV_LOITER_UNLIM: Final = MavCmd.NAV_LOITER_UNLIM
NAV_LOITER_TIME: Final = MavCmd.NAV_LOITER_TIME
NAV_RETURN_TO_LAUNCH: Final = MavCmd.NAV_RETURN_TO_LAUNCH
NAV_LAND: Final = MavCmd.NAV_LAND
NAV_TAKEOFF: Final = MavCmd.NAV_TAKEOFF
NAV_LOITER_TO_ALT: Final = MavCmd.NAV_LOITER_TO_ALT
NAV_DELAY: Final = MavCmd.NAV_DELAY
CONDITION_DELAY: Final = MavCmd.CONDITION_DELAY
DO_JUMP: Final = MavCmd.DO_JUMP
DO_CHANGE_SPEED: Final = MavCmd.DO_CHANGE_SPEED
FENCE_POLYGON_INCLUSION: Final = MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION
FENCE_POLYGON_EXCLUSION: Final = MavCmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION
FENCE_CIRCLE_INCLUSION: Final = MavCmd.NAV_FENCE_CIRCLE_INCLUSION
FENCE_CIRCLE_EXCLUSION: Final = MavCmd.NAV_FENCE_CIRCLE_EXCLUSION
RALLY_POINT: Final = MavCmd.NAV_RALLY_POINT

#: Commands that do not move the vehicle (camera, gimbal, ROI, markers...): passed over.
PASSIVE_COMMANDS: Final = frozenset({
    179, 189, 195, 196, 197, 200, 201, 203, 204, 205, 206, 214, 260, 530, 531, 532, 534,
    1000, 1001, 2000, 2001, 2003, 2500, 2501, 80,
})

# MAV_FRAME values
FRAME_GLOBAL: Final = MavFrame.GLOBAL
FRAME_MISSION: Final = MavFrame.MISSION
FRAME_GLOBAL_RELATIVE_ALT: Final = MavFrame.GLOBAL_RELATIVE_ALT
FRAME_GLOBAL_INT: Final = MavFrame.GLOBAL_INT
FRAME_GLOBAL_RELATIVE_ALT_INT: Final = MavFrame.GLOBAL_RELATIVE_ALT_INT
GLOBAL_FRAMES: Final = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT,
                                  FRAME_GLOBAL_RELATIVE_ALT_INT})
RELATIVE_FRAMES: Final = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass(frozen=True)
class MissionItem:
    """One mission item: MAV_CMD, MAV_FRAME, params 1–7 (5/6 = lat/lon deg, 7 = altitude m)."""

    seq: int
    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]
    autocontinue: bool = True
    #: where it came from, for error messages (``mission.items[3]``, ``downloaded item 3``)
    origin: str = ""

    @property
    def lat_deg(self) -> float:
        """Return the latitude (param 5) in degrees."""
        return self.params[4]

    @property
    def lon_deg(self) -> float:
        """Return the longitude (param 6) in degrees."""
        return self.params[5]

    @property
    def alt_m(self) -> float:
        """Return the altitude (param 7) in m (relative to home in the relative frames)."""
        return self.params[6]

    @property
    def name(self) -> str:
        """Return how to name this item in a message."""
        return self.origin or f"mission item {self.seq}"


@dataclass(frozen=True)
class FenceZone:
    """A geofence zone in degrees: a polygon [(lat, lon), ...] or a circle (centre, radius m)."""

    inclusion: bool
    polygon: tuple[tuple[float, float], ...] = ()
    center: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0
    origin: str = ""


@dataclass(frozen=True)
class Plan:
    """A mission with its fence and rally points (a .plan file, or downloaded from the vehicle)."""

    items: tuple[MissionItem, ...]
    fence: tuple[FenceZone, ...] = ()
    rally: tuple[tuple[float, float, float], ...] = ()
    #: (lat, lon, alt AMSL) the plan was made for (QGroundControl's plannedHomePosition)
    planned_home: tuple[float, float, float] | None = None
    source: str = ""
    extra: dict[str, object] = field(default_factory=dict)
