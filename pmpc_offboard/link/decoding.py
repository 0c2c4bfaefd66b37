"""Received MAVLink messages -> typed telemetry and setpoints, checked field by field; never raises.

:func:`decode` returns a :class:`Decoded` whose ``value`` is a frozen dataclass, or ``None`` with
a ``reason`` (``non_finite``, ``out_of_range``, ``unsupported_frame``) when a message must be
dropped, or ``None`` with no reason for message types this module ignores. Physically impossible
values (beyond ``codec``'s limits) are wire corruption, not telemetry. Units and frames become
the product's here (SI, NED, FRD, quaternions [w, x, y, z]), as ``codec`` does for what is sent.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from pmpc_offboard.frames import rotation_from_quat
from pmpc_offboard.link.codec import (
    MAX_POSITION_M,
    MAX_RATE_RAD_S,
    MAX_SPEED_M_S,
    QUAT_NORM_TOL,
    Quat,
    TorqueScale,
    Vec3,
)
from pmpc_offboard.link.drops import DropReason
from pmpc_offboard.mavlink_enums import (
    AIRBORNE_LANDED_STATES,
    ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    MavFrame,
    MavLandedState,
)
from pmpc_offboard.px4_modes import MAV_MODE_FLAG_SAFETY_ARMED, px4_mode_name


# -- typed telemetry --------------------------------------------------------------------------
@dataclass(frozen=True)
class Heartbeat:
    """HEARTBEAT (0) of a vehicle, with PX4's mode decoded."""

    mav_type: int  #: MAV_TYPE (2 quadrotor, 18 onboard controller, ...)
    autopilot: int  #: MAV_AUTOPILOT (12 PX4)
    base_mode: int
    custom_mode: int
    system_status: int  #: MAV_STATE (3 standby, 4 active, ...)
    armed: bool  #: base_mode bit 128
    mode: str  #: PX4 mode name (``OFFBOARD``, ``AUTO_LOITER``, ...) or ``UNKNOWN``


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED (32)."""

    t_s: float  #: [s] vehicle time since boot
    pos_ned_m: Vec3  #: [m] NED position
    vel_ned_m_s: Vec3  #: [m/s] NED velocity


@dataclass(frozen=True)
class Attitude:
    """ATTITUDE (30)."""

    t_s: float  #: [s] vehicle time since boot
    euler_rad: Vec3  #: [rad] ZYX Euler [roll, pitch, yaw] of FRD w.r.t. NED
    rates_frd_rad_s: Vec3  #: [rad/s] FRD body rates [p, q, r]


@dataclass(frozen=True)
class AttitudeQuaternion:
    """ATTITUDE_QUATERNION (31)."""

    t_s: float  #: [s] vehicle time since boot
    q_wxyz: Quat  #: unit quaternion FRD -> NED (renormalised)
    rates_frd_rad_s: Vec3  #: [rad/s] FRD body rates


@dataclass(frozen=True)
class Odometry:
    """ODOMETRY (331) in the local NED frame; velocity rotated to NED if sent in body FRD."""

    t_s: float  #: [s] vehicle time (time_usec)
    pos_ned_m: Vec3
    q_wxyz: Quat
    vel_ned_m_s: Vec3
    rates_frd_rad_s: Vec3


@dataclass(frozen=True)
class ExtendedSysState:
    """EXTENDED_SYS_STATE (245)."""

    landed_state: int  #: MAV_LANDED_STATE (``mavlink_enums.MavLandedState``)
    vtol_state: int

    @property
    def in_air(self) -> bool:
        """Return True in air, taking off or landing."""
        return self.landed_state in AIRBORNE_LANDED_STATES


@dataclass(frozen=True)
class SysStatus:
    """SYS_STATUS (1); ``None`` where the vehicle reports "unknown"."""

    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    voltage_v: float | None  #: [V]
    current_a: float | None  #: [A]
    remaining_frac: float | None  #: 0..1
    drop_rate_frac: float  #: 0..1 of the vehicle's received packets


@dataclass(frozen=True)
class BatteryStatus:
    """BATTERY_STATUS (147); ``None`` where unknown."""

    battery_id: int
    voltage_v: float | None  #: [V] sum of the reported cells
    current_a: float | None  #: [A]
    remaining_frac: float | None  #: 0..1
    consumed_c: float | None  #: [C] charge drawn (mAh · 3.6)
    temperature_c: float | None  #: [°C]


@dataclass(frozen=True)
class CommandAck:
    """COMMAND_ACK (77)."""

    command: int
    result: int  #: MAV_RESULT
    progress: int
    result_param2: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class StatusText:
    """STATUSTEXT (253)."""

    severity: int  #: MAV_SEVERITY (0 emergency .. 7 debug)
    text: str


# -- typed setpoints (what the encoders send and the vehicle side decodes) ---------------------
@dataclass(frozen=True)
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET (82) decoded; ``None`` fields are ignored per ``type_mask``."""

    time_boot_ms: int
    target_system: int
    target_component: int
    type_mask: int
    q_wxyz: Quat | None  #: FRD -> NED; None with type_mask bit 128
    rates_frd_rad_s: tuple[float | None, float | None, float | None]  #: None = ignored axis
    thrust_norm: float | None  #: 0..1; None with type_mask bit 64


@dataclass(frozen=True)
class PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED (84) decoded, frame LOCAL_NED; ``None`` = ignored."""

    time_boot_ms: int
    target_system: int
    target_component: int
    type_mask: int
    pos_ned_m: Vec3 | None
    vel_ned_m_s: Vec3 | None
    acc_ned_m_s2: Vec3 | None
    yaw_rad: float | None
    yaw_rate_rad_s: float | None




@dataclass(frozen=True)
class TorqueSetpoint:
    """SET_ACTUATOR_CONTROL_TARGET (139) decoded to the paper's U = [U1_N, U2_N, U3_N, U4_N_m]."""

    t_s: float
    target_system: int
    target_component: int
    u_torque: tuple[float, float, float, float]


Telemetry = (
    Heartbeat | LocalPosition | Attitude | AttitudeQuaternion | Odometry | ExtendedSysState
    | SysStatus | BatteryStatus | CommandAck | StatusText | AttitudeSetpoint | PositionSetpoint
)


@dataclass(frozen=True)
class Decoded:
    """What :func:`decode` gives back: a value, or None with the drop reason and offending field.

    ``value is None and reason is None``: a message type this codec does not decode (ignored).
    """

    value: Telemetry | None
    reason: DropReason | None = None
    field: str = ""

    @property
    def dropped(self) -> bool:
        """Return True if the message was rejected (not merely ignored)."""
        return self.reason is not None


class _Reject(Exception):
    def __init__(self, reason: DropReason, field: str) -> None:
        super().__init__(f"{reason}: {field}")
        self.reason = reason
        self.field = field


def _f(value: Any, name: str, bound: float | None = None) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise _Reject(DropReason.NON_FINITE, name)
    if bound is not None and abs(v) > bound:
        raise _Reject(DropReason.OUT_OF_RANGE, name)
    return v


def _v3(values: Sequence[Any], name: str, bound: float) -> Vec3:
    a, b, c = (_f(v, f"{name}[{i}]", bound) for i, v in enumerate(values))
    return (a, b, c)


def _quat(values: Sequence[Any], name: str) -> Quat:
    w, x, y, z = (_f(v, f"{name}[{i}]", 2.0) for i, v in enumerate(values))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise _Reject(DropReason.OUT_OF_RANGE, f"{name} (norm {n:.3g})")
    return (w / n, x / n, y / n, z / n)


def _ms(t_ms: Any) -> float:
    return int(t_ms) * 1e-3


_UINT16_MAX: Final = 0xFFFF
_LANDED_STATES: Final = frozenset(int(v) for v in MavLandedState)


def _decode_heartbeat(m: Any) -> Heartbeat:
    return Heartbeat(
        mav_type=int(m.type), autopilot=int(m.autopilot), base_mode=int(m.base_mode),
        custom_mode=int(m.custom_mode), system_status=int(m.system_status),
        armed=bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
        mode=px4_mode_name(int(m.base_mode), int(m.custom_mode)),
    )


def _decode_local_position(m: Any) -> LocalPosition:
    return LocalPosition(
        t_s=_ms(m.time_boot_ms),
        pos_ned_m=_v3((m.x, m.y, m.z), "pos_ned_m", MAX_POSITION_M),
        vel_ned_m_s=_v3((m.vx, m.vy, m.vz), "vel_ned_m_s", MAX_SPEED_M_S),
    )


def _decode_attitude(m: Any) -> Attitude:
    roll = _f(m.roll, "roll", math.pi + 1e-3)
    pitch = _f(m.pitch, "pitch", math.pi / 2 + 1e-3)
    yaw = _f(m.yaw, "yaw", math.pi + 1e-3)
    return Attitude(
        t_s=_ms(m.time_boot_ms), euler_rad=(roll, pitch, yaw),
        rates_frd_rad_s=_v3((m.rollspeed, m.pitchspeed, m.yawspeed), "rates_frd_rad_s",
                            MAX_RATE_RAD_S),
    )


def _decode_attitude_quaternion(m: Any) -> AttitudeQuaternion:
    return AttitudeQuaternion(
        t_s=_ms(m.time_boot_ms), q_wxyz=_quat((m.q1, m.q2, m.q3, m.q4), "q_wxyz"),
        rates_frd_rad_s=_v3((m.rollspeed, m.pitchspeed, m.yawspeed), "rates_frd_rad_s",
                            MAX_RATE_RAD_S),
    )


def _decode_odometry(m: Any) -> Odometry:
    if int(m.frame_id) != MavFrame.LOCAL_NED:  # LOCAL_FRD etc. have no known heading: refuse
        raise _Reject(DropReason.UNSUPPORTED_FRAME, f"frame_id {int(m.frame_id)}")
    q = _quat(m.q, "q_wxyz")
    vel = _v3((m.vx, m.vy, m.vz), "vel", MAX_SPEED_M_S)
    child = int(m.child_frame_id)
    if child == MavFrame.BODY_FRD:  # PX4 sends body-frame velocity: rotate FRD -> NED
        r = rotation_from_quat(q)
        v = r @ np.asarray(vel)
        vel = (float(v[0]), float(v[1]), float(v[2]))
    elif child != MavFrame.LOCAL_NED:
        raise _Reject(DropReason.UNSUPPORTED_FRAME, f"child_frame_id {child}")
    return Odometry(
        t_s=int(m.time_usec) * 1e-6,
        pos_ned_m=_v3((m.x, m.y, m.z), "pos_ned_m", MAX_POSITION_M), q_wxyz=q, vel_ned_m_s=vel,
        rates_frd_rad_s=_v3((m.rollspeed, m.pitchspeed, m.yawspeed), "rates_frd_rad_s",
                            MAX_RATE_RAD_S),
    )


def _decode_ext_sys_state(m: Any) -> ExtendedSysState:
    landed = int(m.landed_state)
    if landed not in _LANDED_STATES:
        raise _Reject(DropReason.OUT_OF_RANGE, "landed_state")
    return ExtendedSysState(landed_state=landed, vtol_state=int(m.vtol_state))


def _pct(v: int) -> float | None:
    if v < 0:
        return None
    if v > 100:
        raise _Reject(DropReason.OUT_OF_RANGE, "battery_remaining")
    return v / 100.0


def _decode_sys_status(m: Any) -> SysStatus:
    volt = int(m.voltage_battery)
    cur = int(m.current_battery)
    return SysStatus(
        sensors_present=int(m.onboard_control_sensors_present),
        sensors_enabled=int(m.onboard_control_sensors_enabled),
        sensors_health=int(m.onboard_control_sensors_health),
        voltage_v=None if volt == _UINT16_MAX else volt * 1e-3,
        current_a=None if cur == -1 else cur * 1e-2,
        remaining_frac=_pct(int(m.battery_remaining)),
        drop_rate_frac=min(int(m.drop_rate_comm), 10000) * 1e-4,
    )


def _decode_battery_status(m: Any) -> BatteryStatus:
    cells = [int(c) for c in m.voltages if int(c) != _UINT16_MAX]
    cur = int(m.current_battery)
    consumed = int(m.current_consumed)
    temp = int(m.temperature)
    return BatteryStatus(
        battery_id=int(m.id),
        voltage_v=sum(cells) * 1e-3 if cells else None,
        current_a=None if cur == -1 else cur * 1e-2,
        remaining_frac=_pct(int(m.battery_remaining)),
        consumed_c=None if consumed == -1 else consumed * 3.6,
        temperature_c=None if temp == 0x7FFF else temp * 1e-2,
    )


def _decode_command_ack(m: Any) -> CommandAck:
    return CommandAck(
        command=int(m.command), result=int(m.result), progress=int(m.progress),
        result_param2=int(m.result_param2), target_system=int(m.target_system),
        target_component=int(m.target_component),
    )


def _decode_statustext(m: Any) -> StatusText:
    raw = m.text if isinstance(m.text, bytes) else str(m.text).encode("utf-8", "replace")
    return StatusText(severity=int(m.severity),
                      text=raw.rstrip(b"\x00").decode("utf-8", errors="replace"))


def _decode_attitude_target(m: Any) -> AttitudeSetpoint:
    mask = int(m.type_mask)
    q = None if mask & ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE else _quat(m.q, "q_wxyz")
    rates: list[float | None] = []
    for bit, name, v in ((1, "body_roll_rate", m.body_roll_rate),
                         (2, "body_pitch_rate", m.body_pitch_rate),
                         (4, "body_yaw_rate", m.body_yaw_rate)):
        rates.append(None if mask & bit else _f(v, name, MAX_RATE_RAD_S))
    thrust = None
    if not mask & 64:
        thrust = _f(m.thrust, "thrust")
        if not 0.0 <= thrust <= 1.0:
            raise _Reject(DropReason.OUT_OF_RANGE, "thrust")
    return AttitudeSetpoint(
        time_boot_ms=int(m.time_boot_ms), target_system=int(m.target_system),
        target_component=int(m.target_component), type_mask=mask, q_wxyz=q,
        rates_frd_rad_s=(rates[0], rates[1], rates[2]), thrust_norm=thrust,
    )


def _decode_position_target(m: Any) -> PositionSetpoint:
    if int(m.coordinate_frame) != MavFrame.LOCAL_NED:
        raise _Reject(DropReason.UNSUPPORTED_FRAME, f"coordinate_frame {int(m.coordinate_frame)}")
    mask = int(m.type_mask)
    pos = None if mask & 0x7 == 0x7 else _v3((m.x, m.y, m.z), "pos_ned_m", MAX_POSITION_M)
    vel = None if mask & 0x38 == 0x38 else _v3((m.vx, m.vy, m.vz), "vel_ned_m_s", MAX_SPEED_M_S)
    acc = None if mask & 0x1C0 == 0x1C0 else _v3((m.afx, m.afy, m.afz), "acc_ned_m_s2", 100.0)
    yaw = None if mask & 1024 else _f(m.yaw, "yaw_rad", 4 * math.pi)
    yaw_rate = None if mask & 2048 else _f(m.yaw_rate, "yaw_rate_rad_s", MAX_RATE_RAD_S)
    return PositionSetpoint(
        time_boot_ms=int(m.time_boot_ms), target_system=int(m.target_system),
        target_component=int(m.target_component), type_mask=mask, pos_ned_m=pos,
        vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate,
    )


_DECODERS: Final[dict[int, Callable[[Any], Telemetry]]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: _decode_heartbeat,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _decode_local_position,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: _decode_attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _decode_attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: _decode_odometry,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _decode_ext_sys_state,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: _decode_sys_status,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _decode_battery_status,
    mavlink.MAVLINK_MSG_ID_COMMAND_ACK: _decode_command_ack,
    mavlink.MAVLINK_MSG_ID_STATUSTEXT: _decode_statustext,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: _decode_attitude_target,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _decode_position_target,
}


def decode(msg: Any) -> Decoded:
    """Return the typed value of a pymavlink message, or the reason it is dropped; never raise.

    SET_ACTUATOR_CONTROL_TARGET needs a :class:`TorqueScale`: use :func:`decode_torque_target`.
    """
    try:
        fn = _DECODERS.get(int(msg.get_msgId()))
        if fn is None:
            return Decoded(None)
        return Decoded(fn(msg))
    except _Reject as rej:
        return Decoded(None, rej.reason, rej.field)
    except (TypeError, ValueError, AttributeError, OverflowError) as exc:
        return Decoded(None, DropReason.OUT_OF_RANGE, type(exc).__name__)


def decode_torque_target(msg: Any, scale: TorqueScale) -> TorqueSetpoint | Decoded:
    """Return the paper's U (eq. 1) of a SET_ACTUATOR_CONTROL_TARGET, or a :class:`Decoded` drop."""
    try:
        if int(msg.group_mlx) != 0:
            raise _Reject(DropReason.UNSUPPORTED_FRAME, f"group_mlx {int(msg.group_mlx)}")
        c = [_f(v, f"controls[{i}]", 1.0) for i, v in enumerate(msg.controls[:4])]
        if c[3] < 0.0:
            raise _Reject(DropReason.OUT_OF_RANGE, "controls[3] (thrust)")
        return TorqueSetpoint(
            t_s=int(msg.time_usec) * 1e-6, target_system=int(msg.target_system),
            target_component=int(msg.target_component),
            u_torque=(c[3] * scale.u1_max_n, c[0] * scale.u2_max_n, c[1] * scale.u3_max_n,
                      c[2] * scale.u4_max_n_m),
        )
    except _Reject as rej:
        return Decoded(None, rej.reason, rej.field)
