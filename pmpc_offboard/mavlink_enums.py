"""MAVLink common-dialect enum values shared by the daemon, log replay and simulator, written once.

The numbers are MAVLink's (``common.xml``); the daemon's link, its supervisor and ground watch,
the tlog reader and the simulator's autopilot and MAVLink front end all take them from here.
Pure: no pymavlink, no I/O (the simulator's core imports it).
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
    """MAV_CMD ids the daemon sends (COMMAND_LONG), and RTL, which the restart campaign watches."""

    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512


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
    """MAV_FRAME values of the setpoint and odometry messages used here."""

    LOCAL_NED = 1
    BODY_FRD = 12


#: ATTITUDE_TARGET_TYPEMASK bit: the attitude quaternion is ignored (body rates + thrust).
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE: Final = 128
