"""MAVLink common-dialect enum values shared by the daemon, log replay and simulator, written once.

The numbers are MAVLink's (``common.xml``); the daemon's link, its supervisor and ground watch,
its mission model, the tlog reader and the simulator's autopilot, mission store and MAVLink
front end all take them from here. Pure: no pymavlink, no I/O (the simulator's core imports it).
"""

from __future__ import annotations

from enum import IntEnum
from typing import Final

__all__ = [
    "AIRBORNE_LANDED_STATES",
    "ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE",
    "MavAutopilot",
    "MavCmd",
    "MavFrame",
    "MavLandedState",
    "MavMissionResult",
    "MavMissionType",
    "MavResult",
    "MavState",
    "MavType",
]


class MavResult(IntEnum):
    """MAV_RESULT of a COMMAND_ACK, plus ``NO_ACK`` (-1, not a wire value): none came in time."""

    NO_ACK = -1
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6

    @classmethod
    def of(cls, value: int) -> MavResult:
        """Return the member of ``value``, or FAILED for a value this dialect does not define."""
        try:
            return cls(value)
        except ValueError:
            return cls.FAILED


class MavLandedState(IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE ``landed_state``)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


#: Landed states of a vehicle off the ground: in the air, taking off or landing.
AIRBORNE_LANDED_STATES: Final = frozenset(
    {MavLandedState.IN_AIR, MavLandedState.TAKEOFF, MavLandedState.LANDING}
)


class MavCmd(IntEnum):
    """MAV_CMD ids used here: commands the daemon sends, and mission items it and the sim know."""

    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    NAV_LOITER_TO_ALT = 31
    NAV_ROI = 80
    NAV_VTOL_TAKEOFF = 84
    NAV_VTOL_LAND = 85
    NAV_DELAY = 93
    CONDITION_DELAY = 112
    DO_SET_MODE = 176
    DO_JUMP = 177
    DO_CHANGE_SPEED = 178
    DO_SET_ROI_LOCATION = 195
    DO_SET_ROI = 201
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    NAV_FENCE_RETURN_POINT = 5000
    NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
    NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
    NAV_FENCE_CIRCLE_INCLUSION = 5003
    NAV_FENCE_CIRCLE_EXCLUSION = 5004
    NAV_RALLY_POINT = 5100


class MavMissionType(IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class MavMissionResult(IntEnum):
    """MAV_MISSION_RESULT (MISSION_ACK ``type``)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MavState(IntEnum):
    """MAV_STATE (HEARTBEAT ``system_status``) values used here."""

    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5


class MavType(IntEnum):
    """MAV_TYPE (HEARTBEAT ``type``) values used here."""

    GCS = 6
    ONBOARD_CONTROLLER = 18


class MavAutopilot(IntEnum):
    """MAV_AUTOPILOT (HEARTBEAT ``autopilot``) values used here."""

    INVALID = 8
    PX4 = 12


class MavFrame(IntEnum):
    """MAV_FRAME values used here: of the setpoint and odometry messages, and of mission items."""

    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    BODY_FRD = 12


#: ATTITUDE_TARGET_TYPEMASK bit: the attitude quaternion is ignored (body rates + thrust).
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE: Final = 128
