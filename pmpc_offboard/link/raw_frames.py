"""Unchecked MAVLink 2 frames for test traffic: any field value, any sender (fuzzers, benchmarks).

``link.codec``'s encoders refuse a non-finite or out-of-limit value, so no such setpoint leaves
the product. Tools that must put exactly such frames on the wire (the reliability fuzzer, the
simulator benchmarks) build them here instead: the constructors take every field as MAVLink's
common dialect defines it, in its order and wire units, and check nothing; a
:class:`FramePacker` packs them under a chosen sender's system/component ids and sequence
number, optionally signing with a :class:`~pmpc_offboard.link.signing.SigningState`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.link.signing import SigningState

#: First byte of a MAVLink 2 frame.
PROTOCOL_MARKER_V2: Final = int(mavlink.PROTOCOL_MARKER_V2)
#: MAV_FRAME_LOCAL_NED (coordinate frame of SET_POSITION_TARGET_LOCAL_NED).
MAV_FRAME_LOCAL_NED: Final = int(mavlink.MAV_FRAME_LOCAL_NED)
#: MAV_CMD ids used by test traffic.
MAV_CMD_COMPONENT_ARM_DISARM: Final = int(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
MAV_CMD_NAV_LAND: Final = int(mavlink.MAV_CMD_NAV_LAND)
MAV_CMD_SET_MESSAGE_INTERVAL: Final = int(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)


class FramePacker:
    """One sender's MAVLink 2 packer: its ids and sequence number (and, if attached, signing)."""

    def __init__(self, src_system: int, src_component: int) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)

    @property
    def seq(self) -> int:
        """Return the sequence number the next frame carries."""
        return int(self._mav.seq)

    def pack(self, msg: Any) -> bytes:
        """Return ``msg`` packed as this sender's next frame (the sequence number advances)."""
        data = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        return data

    def decode(self, frame: bytes) -> Any:
        """Return the message of one whole frame (raises on a bad CRC or length)."""
        return self._mav.decode(bytearray(frame))

    def sign_with(self, state: SigningState) -> None:
        """Sign every frame packed from now on with ``state`` (its key, link id and clock)."""
        state.attach(self._mav)


def heartbeat(mav_type: int, autopilot: int, base_mode: int, custom_mode: int,
              system_status: int, mavlink_version: int = 3) -> Any:
    """Return HEARTBEAT (0)."""
    return mavlink.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode,
                                             system_status, mavlink_version)


def param_request_read(target_system: int, target_component: int, param_id: bytes,
                       param_index: int) -> Any:
    """Return PARAM_REQUEST_READ (20)."""
    return mavlink.MAVLink_param_request_read_message(target_system, target_component,
                                                      param_id, param_index)


def timesync(tc1: int, ts1: int) -> Any:
    """Return TIMESYNC (111): ``tc1`` / ``ts1`` in ns."""
    return mavlink.MAVLink_timesync_message(tc1, ts1)


def local_position_ned(time_boot_ms: int, x: float, y: float, z: float, vx: float, vy: float,
                       vz: float) -> Any:
    """Return LOCAL_POSITION_NED (32): m and m/s, NED."""
    return mavlink.MAVLink_local_position_ned_message(time_boot_ms, x, y, z, vx, vy, vz)


def attitude_quaternion(time_boot_ms: int, q1: float, q2: float, q3: float, q4: float,
                        rollspeed: float, pitchspeed: float, yawspeed: float,
                        repr_offset_q: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> Any:
    """Return ATTITUDE_QUATERNION (31): q1..q4 = [w, x, y, z], rates in rad/s FRD."""
    return mavlink.MAVLink_attitude_quaternion_message(
        time_boot_ms, q1, q2, q3, q4, rollspeed, pitchspeed, yawspeed, list(repr_offset_q))


def set_attitude_target(time_boot_ms: int, target_system: int, target_component: int,
                        type_mask: int, q: Sequence[float], body_roll_rate: float,
                        body_pitch_rate: float, body_yaw_rate: float, thrust: float) -> Any:
    """Return SET_ATTITUDE_TARGET (82): q = [w, x, y, z], rates in rad/s FRD, thrust 0..1."""
    return mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms, target_system, target_component, type_mask, list(q), body_roll_rate,
        body_pitch_rate, body_yaw_rate, thrust)


def set_position_target_local_ned(
    time_boot_ms: int, target_system: int, target_component: int, coordinate_frame: int,
    type_mask: int, x: float, y: float, z: float, vx: float, vy: float, vz: float,
    afx: float, afy: float, afz: float, yaw: float, yaw_rate: float,
) -> Any:
    """Return SET_POSITION_TARGET_LOCAL_NED (84): m, m/s, m/s², rad, rad/s."""
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target_system, target_component, coordinate_frame, type_mask, x, y, z,
        vx, vy, vz, afx, afy, afz, yaw, yaw_rate)


def command_long(target_system: int, target_component: int, command: int, confirmation: int,
                 param1: float, param2: float, param3: float, param4: float, param5: float,
                 param6: float, param7: float) -> Any:
    """Return COMMAND_LONG (76)."""
    return mavlink.MAVLink_command_long_message(target_system, target_component, command,
                                                confirmation, param1, param2, param3, param4,
                                                param5, param6, param7)
