"""Telemetry stream scheduling per peer, in simulation time, with PX4-like default rates.

Each peer of a link has its own :class:`StreamScheduler` (PX4 keeps stream rates per MAVLink
instance; several clients on one UDP port here each get their own). ``MAV_CMD_SET_MESSAGE_INTERVAL``
changes a rate: interval -1 disables, 0 restores the default, > 0 is the interval in µs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Final

from pymavlink.dialects.v20 import common as mavlink

# MAVLink message ids of the streams the vehicle can send (pymavlink's common dialect).
HEARTBEAT: Final = int(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
SYS_STATUS: Final = int(mavlink.MAVLINK_MSG_ID_SYS_STATUS)
SYSTEM_TIME: Final = int(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME)
GPS_RAW_INT: Final = int(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT)
ATTITUDE: Final = int(mavlink.MAVLINK_MSG_ID_ATTITUDE)
ATTITUDE_QUATERNION: Final = int(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
LOCAL_POSITION_NED: Final = int(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
GLOBAL_POSITION_INT: Final = int(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
ATTITUDE_TARGET: Final = int(mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET)
POSITION_TARGET_LOCAL_NED: Final = int(mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)
HIGHRES_IMU: Final = int(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU)
BATTERY_STATUS: Final = int(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS)
AUTOPILOT_VERSION: Final = int(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
HOME_POSITION: Final = int(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
EXTENDED_SYS_STATE: Final = int(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
ODOMETRY: Final = int(mavlink.MAVLINK_MSG_ID_ODOMETRY)

#: Messages that can be streamed or requested once.
STREAMABLE: Final = frozenset(
    {
        HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE, ATTITUDE_QUATERNION,
        LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED,
        HIGHRES_IMU, BATTERY_STATUS, AUTOPILOT_VERSION, HOME_POSITION, EXTENDED_SYS_STATE, ODOMETRY,
    }
)

#: Default rates in Hz, modelled on PX4's "onboard" (offboard/API link) and "normal" (GCS) profiles.
PROFILES: Final[Mapping[str, Mapping[int, float]]] = {
    "onboard": {
        HEARTBEAT: 1.0, SYS_STATUS: 5.0, SYSTEM_TIME: 1.0, GPS_RAW_INT: 5.0, ATTITUDE: 50.0,
        ATTITUDE_QUATERNION: 50.0, LOCAL_POSITION_NED: 30.0, GLOBAL_POSITION_INT: 10.0,
        ATTITUDE_TARGET: 10.0, POSITION_TARGET_LOCAL_NED: 10.0, HIGHRES_IMU: 50.0,
        BATTERY_STATUS: 0.5, HOME_POSITION: 0.5, EXTENDED_SYS_STATE: 5.0, ODOMETRY: 30.0,
    },
    "normal": {
        HEARTBEAT: 1.0, SYS_STATUS: 1.0, SYSTEM_TIME: 1.0, GPS_RAW_INT: 1.0, ATTITUDE: 15.0,
        ATTITUDE_QUATERNION: 10.0, LOCAL_POSITION_NED: 10.0, GLOBAL_POSITION_INT: 5.0,
        ATTITUDE_TARGET: 2.0, POSITION_TARGET_LOCAL_NED: 1.5, HIGHRES_IMU: 0.0,
        BATTERY_STATUS: 0.5, HOME_POSITION: 0.5, EXTENDED_SYS_STATE: 1.0, ODOMETRY: 0.0,
    },
    "minimal": {HEARTBEAT: 1.0},
}

#: Fastest stream a client may ask for (Hz); faster requests are clamped, as PX4 clamps to its loop.
MAX_RATE_HZ: Final = 500.0


class StreamScheduler:
    """Which messages are due at a given simulation time, for one peer."""

    def __init__(self, defaults_hz: Mapping[int, float], t_s: float = 0.0) -> None:
        self._defaults = {m: float(r) for m, r in defaults_hz.items()}
        self._interval: dict[int, float] = {}
        self._next: dict[int, float] = {}
        for msg_id, rate in self._defaults.items():
            self._set_rate(msg_id, rate, t_s)

    def _set_rate(self, msg_id: int, rate_hz: float, t_s: float) -> None:
        if rate_hz <= 0.0:
            self._interval.pop(msg_id, None)
            self._next.pop(msg_id, None)
            return
        self._interval[msg_id] = 1.0 / min(rate_hz, MAX_RATE_HZ)
        self._next[msg_id] = t_s

    def rate_hz(self, msg_id: int) -> float:
        """Return the current rate of ``msg_id`` in Hz (0 = off)."""
        iv = self._interval.get(msg_id)
        return 0.0 if iv is None else 1.0 / iv

    def rates_hz(self) -> dict[int, float]:
        """Return every active stream's rate in Hz."""
        return {m: 1.0 / iv for m, iv in self._interval.items()}

    def set_interval_us(self, msg_id: int, interval_us: float, t_s: float) -> bool:
        """Apply SET_MESSAGE_INTERVAL; return False if ``msg_id`` cannot be streamed."""
        if msg_id not in STREAMABLE or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self._set_rate(msg_id, 0.0, t_s)
        elif interval_us == 0:
            self._set_rate(msg_id, self._defaults.get(msg_id, 0.0), t_s)
        else:
            self._set_rate(msg_id, 1e6 / interval_us, t_s)
        return True

    def due(self, t_s: float, lead_s: float = 0.0) -> list[int]:
        """Return the ids due at ``t_s`` and schedule their next send (one per call at most).

        ``lead_s`` > 0 also returns the ids due within ``lead_s`` after ``t_s`` and re-phases
        them to ``t_s`` (lockstep: samples taken at the step's end, when the next setpoint acts).
        """
        out = []
        for msg_id, nxt in self._next.items():
            if t_s + 1e-9 >= nxt:
                out.append(msg_id)
                nxt += self._interval[msg_id]
                # A stall (slow loop) skips the missed sends instead of bursting them.
                self._next[msg_id] = nxt if nxt > t_s else t_s + self._interval[msg_id]
            elif t_s + lead_s >= nxt:
                out.append(msg_id)
                self._next[msg_id] = t_s + self._interval[msg_id]
        return out

    def next_due_s(self) -> float:
        """Return the simulation time in s at which the next message is due (inf if none)."""
        return min(self._next.values(), default=math.inf)
